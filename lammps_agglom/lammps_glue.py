"""The one module that talks to LAMMPS: it moves arrays in and out and decides nothing.

Used from inputs/agglom.in (see inputs/README.md):
    python agglom_setup ...      setup(ptr): read and validate -var values, define agglom_* variables
    python agglom_scene ...      create_scene(ptr): the atoms of the paper's scene
    fix ... python/move lammps_agglom.lammps_glue.AgglomFix      free flight, x written back
    fix ... python/invoke 1 post_force agglom_post_force         contacts, impacts, merges, splits
    variable ... python agglom_*                                 thermo columns and the stop test
    python agglom_finish ...     finish(ptr): per-atom state written back, summary JSON
Physics lives in lammps_agglom.engine (compiled kernels) and lammps_agglom.impact/aggregates.
"""
from __future__ import annotations

import json
import math
import os
import sys
import time
import zlib

import numpy as np

from .engine import params as kparams
from .engine import state as kstate
from .engine.contacts import NearPairs, candidate_pairs, near_pairs, touching
from .engine.exchange import apply_image_changes, fly, write_atoms
from .engine.flight import kinetic_totals, totals
from .engine.state import ADHESIONS, BONDS_BROKEN, IMPACTS, REBOUNDS
from .engine.step import ERR_BONDS_FULL, contact_step
from .scene import Scene, SceneError, generate
from .stats import aggregate_fractions, aggregate_stats

FIX_PROPERTY = "agglom"          # fix property/atom ID holding the durable per-atom state
PAIRS_COMPUTE = "agglom_pairs"   # compute property/local natom1 natom2 (the neighbor list)
DUMP_COLUMNS = "id i_agg x y z vx vy vz radius ix iy iz"
RESTART_FILE = "restart.agglom"  # restart files restart.agglom.<step>, sidecars <file>.json
SIDECAR_FORMAT = "lammps-agglom restart sidecar 1"
RESTARTS_KEPT = 2                # committed restarts a run keeps (older ones it wrote go)
HISTORY_COLUMNS = ["step", "T", "Q_a", "Q_b", "ke_ratio", "aggregates", "impacts",
                   "adhesions", "rebounds", "bonds_broken"]

_RUN = {}  # the one live run of this process: config, tables, counters


class AgglomError(RuntimeError):
    """A user-facing error: printed as one ERROR line, then LAMMPS stops every rank."""


def _lmp(ptr):
    from lammps import lammps
    return lammps(ptr=ptr)


def _comm(lmp):
    try:
        from mpi4py import MPI
        comm = lmp.get_mpi_comm()
        return comm if comm is not None else MPI.COMM_WORLD
    except Exception:  # mpi4py missing: serial only
        return None


def _quiet_hook(exc_type, exc, tb):
    # LAMMPS prints Python errors through sys.excepthook: ours are already one ERROR line.
    if isinstance(exc, AgglomError):
        return
    sys.__excepthook__(exc_type, exc, tb)


sys.excepthook = _quiet_hook


def _fail_setup(lmp, message):
    """Outside a run: one ERROR line on screen and in the log, then every rank quits."""
    text = message.replace('"', "'")
    # through a string variable: LAMMPS 2025's print refuses text with an odd number of '
    lmp.command("variable agglom_error string none")
    setter = getattr(lmp, "set_string_variable", None) or lmp.set_variable  # 2025 | 2021
    setter("agglom_error", f"ERROR: {text}")
    lmp.command('print "${agglom_error}"')
    lmp.command("quit 1")


# ---------------------------------------------------------------------------- set-up
_VARS = {  # -var name -> (Scene field or config key, type)
    "Qo": ("Q_o", float), "Qh": ("Q_h", float), "Ns": ("N_s", float), "Qv": ("Q_v", float),
    "L": ("L", float), "mu": ("mu", float), "seed": ("seed", float), "Qk": ("Q_k", float),
    "dt_factor": ("dt_factor", float), "radius_ratio": ("radius_ratio", float),
    "Tmax": ("Tmax", float), "steps": ("steps", float), "dump_every": ("dump_every", float),
    "thermo_every": ("thermo_every", float), "contact_skin": ("contact_skin", float),
    "max_bonds": ("max_bonds", float), "summary": ("summary", str),
    "history": ("history", str), "dump_file": ("dump_file", str),
    "stress_factor": ("stress_factor", float), "bonds_tested": ("bonds_tested", str),
    "friction_cap": ("friction_cap", float), "restitution": ("restitution", str),
    "scene": ("scene", str), "N": ("N", float), "V": ("V", float), "M": ("M", float),
    "b": ("b", float),
    "H": ("H", float), "zeta": ("zeta", float), "Ao": ("A_o", float), "Af": ("A_f", float),
    "rho": ("rho", float), "check_energy": ("check_energy", float), "restart_every": ("restart_every", float), "resume": ("resume", str),
    # docs/model.md section 9 readings (engine/readings.py) and the fixed-point tolerance
    "restructure": ("restructure", str), "stress_dt": ("stress_dt", str),
    "stress_area": ("stress_area", str), "contacts": ("contacts", str),
    "tol_e": ("tol_e", float),
}
# what defines a scene: a resumed run must repeat these (-var name, Scene field or cfg key)
SCENE_KEYS = [("Qo", "Q_o"), ("Qh", "Q_h"), ("Ns", "N_s"), ("Qv", "Q_v"), ("L", "L"),
              ("mu", "mu"), ("seed", "seed"), ("dt_factor", "dt_factor"), ("H", "H"),
              ("Ao", "A_o"), ("Af", "A_f"), ("zeta", "zeta"), ("rho", "rho"),
              ("radius_ratio", "radius_ratio"), ("max_bonds", "max_bonds"),
              ("stress_factor", "stress_factor"), ("bonds_tested", "bonds_tested"),
              ("friction_cap", "friction_cap"), ("restitution", "restitution"), ("scene", "kind")]


def _string_variable(lmp, name):
    """Text of an index/string-style variable, or None. The 2021 Python wrapper only reads
    equal- and atom-style variables, while its C call returns the text for other styles."""
    import ctypes
    from lammps import constants
    if hasattr(constants, "LMP_VAR_STRING"):  # newer LAMMPS
        if not lmp.has_id("variable", name):
            return None  # undefined: LAMMPS 2025 raises on it instead of returning NULL
        val = lmp.extract_variable(name, None, constants.LMP_VAR_STRING)
        return None if val is None else str(val)
    f = lmp.lib.lammps_extract_variable
    f.restype = ctypes.c_void_p
    f.argtypes = [ctypes.c_void_p, ctypes.c_char_p, ctypes.c_char_p]
    ptr = f(lmp.lmp, name.encode(), None)
    return None if not ptr else ctypes.string_at(ptr).decode()


def _read_vars(lmp):
    out = {}
    for name, (key, kind) in _VARS.items():
        raw = _string_variable(lmp, name)
        if raw is None:
            continue
        raw = raw.strip()
        if kind is float:
            try:
                val = float(raw)
            except ValueError:
                raise SceneError(f"-var {name} {raw!r} is not a number; give e.g. -var {name} 4")
            out[key] = val
        else:
            out[key] = raw
    return out


def configure(values):
    """Scene and run options from -var values; raises SceneError naming the bad one."""
    values = dict(values)
    kind = values.get("scene", "volume")
    if kind == "chain":
        values.update(chain_values(values))
    elif kind != "volume":
        raise SceneError(f"-var scene {kind!r} is invalid: it must be volume or chain")
    scene = Scene(**{k: values[k] for k in Scene.__dataclass_fields__ if k in values})
    scene.derive()
    cfg = dict(Tmax=values.get("Tmax", 50.0), steps=values.get("steps", 1e8),
               dump_every=values.get("dump_every", 0.0), thermo_every=values.get("thermo_every", 100.0),
               contact_skin=values.get("contact_skin", 0.6), max_bonds=values.get("max_bonds", 12.0),
               summary=values.get("summary", "summary.json"), history=values.get("history", "history.csv"),
               dump_file=values.get("dump_file", "dump.agglom"),
               stress_factor=values.get("stress_factor", 2.0),
               bonds_tested=values.get("bonds_tested", "pre-existing"),
               friction_cap=values.get("friction_cap", 1.0),
               restitution=values.get("restitution", "exact"), kind=kind,
               restart_every=values.get("restart_every", 0.0), resume=values.get("resume", "none"),
               check_energy=values.get("check_energy", 0.0),
               tol_e=values.get("tol_e", 0.1), chain_M=int(values.get("M", 1)),
               chain_b=values.get("b", 0.0),
               readings={k: values.get(k, c[0]) for k, c in kparams.READING_CHOICES.items()})
    for name, ok, why in [
        ("Tmax", 0 < cfg["Tmax"] < math.inf, "must be finite and > 0 (T = t V_o / d_o)"),
        ("steps", 1 <= cfg["steps"] < math.inf and cfg["steps"] == int(cfg["steps"]),
         "must be an integer >= 1"),
        ("dump_every", cfg["dump_every"] >= 0 and cfg["dump_every"] == int(cfg["dump_every"]),
         "must be an integer >= 0 (0 = no dump)"),
        ("thermo_every", cfg["thermo_every"] >= 1, "must be an integer >= 1"),
        ("contact_skin", 0 < cfg["contact_skin"] <= 4, "must be in (0, 4] (in largest radii)"),
        ("max_bonds", 1 <= cfg["max_bonds"] <= 64, "must be an integer in [1, 64]"),
        ("stress_factor", cfg["stress_factor"] > 0, "must be > 0"),
        ("bonds_tested", cfg["bonds_tested"] in ("pre-existing", "all"), "must be pre-existing or all"),
        ("restitution", cfg["restitution"] in ("exact", "fixed-point"), "must be exact or fixed-point"),
        ("restart_every", cfg["restart_every"] >= 0 and cfg["restart_every"] == int(cfg["restart_every"]),
         "must be an integer >= 0 (0 = no restart files)"),
        ("check_energy", cfg["check_energy"] in (0, 1), "must be 0 or 1"),
        ("tol_e", 0 < cfg["tol_e"] < 1, "must be in (0, 1) (used by -var restitution fixed-point)"),
    ]:
        if not ok:
            raise SceneError(f"-var {name} {cfg[name]!r} is invalid: it {why}")
    for name, choices in kparams.READING_CHOICES.items():
        if cfg["readings"][name] not in choices:
            raise SceneError(f"-var {name} {cfg['readings'][name]!r} is invalid: it must be "
                             f"{' or '.join(choices)} (docs/model.md section 9; inputs/README.md)")
    if cfg["check_energy"] and not all(cfg["readings"][n] == c[0]
                                       for n, c in kparams.READING_CHOICES.items()):
        raise SceneError("-var check_energy 1 checks the literal (default) readings only: "
                         "leave restructure, stress_dt, stress_area and contacts at their defaults")
    for k in ("steps", "dump_every", "thermo_every", "max_bonds", "restart_every", "check_energy"):
        cfg[k] = int(cfg[k])
    d = scene.derived
    cfg["nsteps"] = int(min(cfg["steps"], math.ceil(cfg["Tmax"] / d["T_per_step"])))
    return scene, cfg


CHAIN_RADIUS = 7.255663357195624e-05  # m, the paper scene's radius


def chain_values(values):
    """docs/model.md section 7's experiment as scene values: a striker (tags 1..M; M = 1, the
    section's sphere, by default) meets a straight chain of N touching, bonded spheres (tags
    M+1..M+N) along its axis, both at V; the striker's axis is offset sideways by b radii
    (b = 0: head-on). M > 1 or b > 0 make it an aggregate-aggregate impact with rotation."""
    N, V = values.get("N", 4.0), values.get("V", 5.0)
    M, b = values.get("M", 1.0), values.get("b", 0.0)
    if not (N >= 1 and N == int(N)):
        raise SceneError(f"-var N {N!r} is invalid: it must be an integer >= 1")
    if not (M >= 1 and M == int(M)):
        raise SceneError(f"-var M {M!r} is invalid: it must be an integer >= 1 (spheres in the striker)")
    if not 0 <= b < 2:
        raise SceneError(f"-var b {b!r} is invalid: it must be in [0, 2) radii (the striker's "
                         "sideways offset; 2 or more would miss the chain)")
    if not V > 0:
        raise SceneError(f"-var V {V!r} is invalid: it must be > 0 (m/s)")
    r = CHAIN_RADIUS
    L = 4.0 * (N + 3) * 2 * r
    zeta, H, A_f, rho = (values.get(k, d) for k, d in
                         (("zeta", 4e-4), ("H", 400e6), ("A_f", 0.6), ("rho", 6000.0)))
    v_min_wall = math.sqrt(3 * zeta * H * A_f / (2 * rho))
    if M > 1:
        L = 4.0 * (N + M + 2) * 2 * r
    return dict(N_s=N + M, L=L, Q_v=4 / 3 * math.pi * r ** 3 * (N + M) / L ** 3,
                Q_o=V / v_min_wall, Tmax=values.get("Tmax", 1e9),
                steps=values.get("steps", 60.0))


def chain_scene(scene, M=1, b=0.0):
    """Positions, radii, velocities of the chain experiment (tag order), SI units: the
    striker's M spheres, its front one (tag M) 0.2 r short of touching the chain's first."""
    n = scene.N_s
    r = scene.derived["r"]
    V = scene.derived["V_o"]
    c = 0.5 * scene.L
    pos = np.full((n, 3), c)
    pos[M:, 0] = c + 2 * r * np.arange(n - M)
    pos[:M, 0] = c - 2 * r - 0.2 * r - 2 * r * np.arange(M - 1, -1, -1)
    pos[:M, 1] = c + b * r
    vel = np.zeros((n, 3))
    vel[:M, 0] = V
    vel[M:, 0] = -V
    return pos, np.full(n, r), vel


def material_of(scene, cfg):
    from .impact import Material
    return Material(H=scene.H, A_o=scene.A_o, A_f=scene.A_f, zeta=scene.zeta, mu=scene.mu,
                    sigma_u=scene.Q_h * scene.H if math.isfinite(scene.Q_h) else math.inf,
                    rho=scene.rho, restitution=cfg["restitution"],
                    friction_cap=bool(cfg["friction_cap"]), tol_e=cfg.get("tol_e", 0.1))


def setup(ptr):
    """`python agglom_setup invoke`: validate every -var and define the agglom_* variables."""
    lmp = _lmp(ptr)
    try:
        scene, cfg = configure(_read_vars(lmp))
        resume = read_sidecar(cfg["resume"], scene_id(scene, cfg)) if cfg["resume"] != "none" else None
    except (SceneError, ValueError, OverflowError) as exc:
        _fail_setup(lmp, str(exc))
        return
    if resume is not None:
        cfg["nsteps"] = max(cfg["nsteps"], resume["step"])
    d = scene.derived
    rmax = d["r"] * (scene.radius_ratio ** (2 / 3) if scene.radius_ratio != 1 else 1.0)
    cfg["rmax"] = rmax
    cfg["cut"] = 2 * rmax  # contacts only: d < a_i + a_j <= 2 a_max
    _RUN.clear()
    _RUN.update(scene=scene, cfg=cfg, resume=resume)
    for name, value in [("agglom_dt", d["dt"]), ("agglom_cut", cfg["cut"]),
                        ("agglom_skin", cfg["contact_skin"] * rmax), ("agglom_nsteps", cfg["nsteps"]),
                        ("agglom_dump_every", cfg["dump_every"]), ("agglom_Vo", d["V_o"]),
                        ("agglom_r", d["r"]), ("agglom_thermo", cfg["thermo_every"]),
                        ("agglom_L", scene.L)]:
        lmp.command(f"variable {name} equal {value!r}")
    lmp.command(f"variable agglom_dump_file string {cfg['dump_file']}")
    lmp.command(f"variable agglom_restart_every equal {cfg['restart_every']}")
    lmp.command(f"variable agglom_restart_file string {RESTART_FILE}")
    lmp.command(f"variable agglom_resume equal {0 if resume is None else 1}")
    lmp.command(f"variable agglom_resume_file string {cfg['resume']}")
    lmp.command(f"variable agglom_dump_append string {'no' if resume is None else 'yes'}")
    if lmp.extract_setting("world_rank") == 0:
        print(f"agglom: Ns={scene.N_s} r={d['r']:.6g} m V_o={d['V_o']:.6g} m/s dt={d['dt']:.6g} s "
              f"d_o={d['d_o']:.6g} m, {cfg['nsteps']} steps at most (T <= {cfg['Tmax']})", flush=True)


# ---------------------------------------------------------------------------- restarts
def scene_id(scene, cfg):
    """The values that define a scene, by -var name: a resume must repeat them exactly."""
    out = {}
    for name, key in SCENE_KEYS:
        v = getattr(scene, key) if hasattr(scene, key) else cfg[key]
        out[name] = v if isinstance(v, str) else float(v)
    return out


def _crc(path):
    crc = 0
    with open(path, "rb") as fh:
        while True:
            chunk = fh.read(1 << 22)
            if not chunk:
                return crc
            crc = zlib.crc32(chunk, crc)


def read_sidecar(path, here):
    """Validate `-var resume FILE` before anything is opened: FILE and its sidecar FILE.json
    exist, FILE is the complete file the sidecar describes (size, CRC-32), and the scene is
    this one. Returns the sidecar dict; raises SceneError naming the problem and the fix."""
    if not os.path.isfile(path):
        raise SceneError(f"-var resume {path}: no such file; give a restart file written by "
                         f"-var restart_every ({RESTART_FILE}.<step>)")
    side_path = path + ".json"
    if not os.path.isfile(side_path):
        raise SceneError(f"-var resume {path} has no sidecar {side_path}: it was not written "
                         "by -var restart_every, or its run was killed while writing it; "
                         "resume from an earlier restart")
    try:
        with open(side_path) as fh:
            side = json.load(fh)
        assert side.get("format") == SIDECAR_FORMAT
    except Exception:
        raise SceneError(f"-var resume {path}: sidecar {side_path} is unreadable or not a "
                         "lammps-agglom sidecar; resume from an earlier restart")
    if os.path.getsize(path) != side["bytes"] or _crc(path) != side["crc32"]:
        raise SceneError(f"-var resume {path} is corrupt: its size or checksum differs from "
                         f"{side_path}; resume from an earlier restart")
    for name, value in here.items():
        there = side["scene"].get(name)
        if there != value:
            raise SceneError(f"-var resume {path} is from another scene: {name} is {there!r} "
                             f"there and {value!r} here; resume with that run's -var values")
    return side


def _atomic_write(path, text):
    tmp = f"{path}.tmp{os.getpid()}"
    with open(tmp, "w") as fh:
        fh.write(text)
        fh.flush()
        os.fsync(fh.fileno())
    os.replace(tmp, path)


def _snapshot(r, step):
    """The run state that is not per-atom, at the end of `step` (rank 0), for the sidecar."""
    t = r["tables"]
    with open(r["cfg"]["history"]) as fh:
        history = fh.read()
    return dict(format=SIDECAR_FORMAT, step=int(step), natoms=int(len(t.rad)),
                scene=scene_id(r["scene"], r["cfg"]), count=[int(c) for c in t.count],
                dL_img=[float(x) for x in t.dL_img], P0=[float(x) for x in r["P0"]],
                L0=[float(x) for x in r["L0"]], ke0=float(r["ke0"]), mtot=float(r["mtot"]),
                pscale=float(r["pscale"]), lscale=float(r["lscale"]), ke=float(r["ke"]),
                step0=int(r["step0"]), hist_every=int(r["hist_every"]),
                last_hist=r.get("last_hist"), rebuilds=int(r.get("rebuilds", 0)),
                energy=[float(x) for x in r["energy"]],
                wall_seconds=r["wall_prev"] + time.time() - r["wall0"], history=history)


def _commit_restart(r):
    """Rank 0, once LAMMPS has closed restart.agglom.<step>: write its sidecar (atomically),
    with the file's size and CRC, so that only complete restart files are ever resumed."""
    side = r.pop("pending", None)
    if side is None:
        return
    path = f"{RESTART_FILE}.{side['step']}"
    if not os.path.isfile(path):
        return
    side.update(file=path, bytes=os.path.getsize(path), crc32=_crc(path))
    _atomic_write(path + ".json", json.dumps(side, indent=1))
    kept = r.setdefault("committed", [])
    kept.append(path)
    while len(kept) > RESTARTS_KEPT:
        old = kept.pop(0)
        for f in (old + ".json", old):  # sidecar first: a restart without one is never used
            if os.path.exists(f):
                os.remove(f)


def _truncate_dump(path, step, every):
    """Drop the frames a killed run wrote after the restart `step` (and the frame at `step`
    when the resumed run writes it again), so that the dump continues without duplicates."""
    if not os.path.isfile(path):
        return
    last = step - 1 if step % every == 0 else step
    with open(path, "rb+") as fh:
        pos = 0
        cut = None
        expect = False
        for line in fh:
            if expect:
                if int(line) > last:
                    cut = frame
                    break
                expect = False
            if line.startswith(b"ITEM: TIMESTEP"):
                frame = pos
                expect = True
            pos += len(line)
        if cut is not None:
            fh.truncate(cut)


def tables_from_lammps(lmp, max_bonds, box, data_file=False):
    """Per-atom durable state of all ranks -> rebuilt replicated tables (tables_from_atoms).
    A restart (-var resume) continues bit for bit from d2_body. After read_data
    (data_file=True) the bodies are rebuilt from x, image, v and omega, to round-off, since
    write_data keeps the custom doubles to 6 digits; topology (i_agg, i2_bond, i_nxt) is exact."""
    from .engine.exchange import decode_image
    nlocal = lmp.extract_global("nlocal")
    arr = _atom_arrays(lmp, nlocal, max_bonds)
    img = np.array([decode_image(i) for i in arr["image"][:nlocal]]).reshape(-1, 3)
    arr["unwrapped"] = arr["x"][:nlocal] + img * np.asarray(box)
    arr["body"] = np.concatenate([arr["body"][:nlocal], arr["axes"][:nlocal]], axis=1)
    keys = ("tag", "radius", "rmass", "agg", "off", "bonds", "body", "nxt", "unwrapped",
            "v", "omega")
    local = [np.array(arr[k][:nlocal]) for k in keys]
    if lmp.extract_setting("world_size") > 1:
        parts = _comm(lmp).allgather(local)
        local = [np.concatenate([p[k] for p in parts]) for k in range(len(local))]
    tag, rad, mass, agg, off, bonds, body, nxt, pos, vel, omega = local
    if data_file:
        return kstate.tables_from_atoms(tag, pos, rad, mass, agg, off, bonds, None, box,
                                        max_bonds, nxt=nxt, vel=vel, omega=omega)
    return kstate.tables_from_atoms(tag, None, rad, mass, agg, off, bonds, body, box,
                                    max_bonds, nxt=nxt)


def _resume(lmp):
    """Tables from the restart's per-atom data, run state from its sidecar; the history is
    rewritten to the rows up to the restart step (a killed run may have written more)."""
    r, cfg, side = _RUN, _RUN["cfg"], _RUN["resume"]
    if lmp.get_natoms() != side["natoms"]:
        raise AgglomError(f"-var resume {cfg['resume']} holds {lmp.get_natoms()} atoms, its "
                          f"sidecar {side['natoms']}; resume from an earlier restart")
    if lmp.extract_global("ntimestep") != side["step"]:
        raise AgglomError(f"-var resume {cfg['resume']} is at step "
                          f"{lmp.extract_global('ntimestep')}, its sidecar at {side['step']}")
    try:
        t = tables_from_lammps(lmp, cfg["max_bonds"], [_RUN["scene"].L] * 3)
    except ValueError as exc:
        raise AgglomError(f"-var resume {cfg['resume']}: {exc}; resume from an earlier restart")
    t.count[:] = side["count"]
    t.dL_img[:] = side["dL_img"]
    r["tables"] = t
    r.update(P0=np.array(side["P0"]), L0=np.array(side["L0"]), ke0=side["ke0"],
             mtot=side["mtot"], pscale=side["pscale"], lscale=side["lscale"], ke=side["ke"],
             step0=side["step0"], hist_every=side["hist_every"], rebuilds=side["rebuilds"],
             energy=np.array(side["energy"]), wall0=time.time(), wall_prev=side["wall_seconds"])
    if side["last_hist"] is not None:
        r["last_hist"] = side["last_hist"]
    if lmp.extract_setting("world_rank") == 0:
        _atomic_write(cfg["history"], side["history"])
        if cfg["dump_every"]:
            _truncate_dump(cfg["dump_file"], side["step"], cfg["dump_every"])


def _atom_arrays(lmp, nlocal, max_bonds):
    from lammps import LAMMPS_DOUBLE_2D, LAMMPS_INT_2D
    npy = lmp.numpy
    arr = dict(tag=npy.extract_atom("id"), x=npy.extract_atom("x"), v=npy.extract_atom("v"),
               omega=npy.extract_atom("omega"), radius=npy.extract_atom("radius"),
               rmass=npy.extract_atom("rmass"), image=npy.extract_atom("image"))
    for name in ("radius", "rmass", "omega"):
        if arr[name] is None:
            raise AgglomError(f"atom_style has no '{name}': use atom_style sphere")
    arr["agg"] = npy.extract_atom("i_agg")
    arr["off"] = npy.extract_atom("d2_off", LAMMPS_DOUBLE_2D, nlocal, 3)
    arr["bonds"] = npy.extract_atom("i2_bond", LAMMPS_INT_2D, nlocal, max_bonds)
    # the rigid state (kstate.BODY_FIELDS = 24) in two 12-column halves: X V W L and Q Ib, so
    # that write_data lines stay under the 256 characters read_data of LAMMPS 2021 accepts
    arr["body"] = npy.extract_atom("d2_body", LAMMPS_DOUBLE_2D, nlocal, 12)
    arr["axes"] = npy.extract_atom("d2_axes", LAMMPS_DOUBLE_2D, nlocal, 12)
    arr["nxt"] = npy.extract_atom("i_nxt")
    if any(arr[k] is None for k in ("agg", "off", "bonds", "body", "axes", "nxt")):
        raise AgglomError(f"fix property/atom is missing or incomplete: {fix_hint(max_bonds)}")
    return arr


def fix_hint(max_bonds):
    return (f"define 'fix agglom all property/atom i_agg d2_off 3 i2_bond {max_bonds} i_nxt', "
            "'fix agglom_body all property/atom d2_body 12' and 'fix agglom_axes all "
            "property/atom d2_axes 12' before agglom_scene, as inputs/agglom.in does")


def check_input(lmp):
    """The parts of a user's own input the glue relies on: atom style and durable storage."""
    for flag in ("radius_flag", "rmass_flag", "omega_flag"):
        if not lmp.extract_setting(flag):
            raise AgglomError("the atom style has no per-atom radius, mass and spin: use "
                              "'atom_style sphere' (inputs/agglom.in)")
    if not lmp.has_id("fix", FIX_PROPERTY):
        raise AgglomError(f"fix {FIX_PROPERTY} (property/atom) is missing: "
                          f"{fix_hint(_RUN['cfg']['max_bonds'])}")


def create_scene(ptr):
    """`python agglom_scene invoke`: create the scene's atoms and their durable state, or
    with -var resume rebuild them from the restart file and its sidecar."""
    lmp = _lmp(ptr)
    if "scene" not in _RUN:
        _fail_setup(lmp, "agglom_setup was not run before agglom_scene: use inputs/agglom.in "
                         "as the template")
        return
    scene, cfg = _RUN["scene"], _RUN["cfg"]
    try:
        check_input(lmp)
        if _RUN["resume"] is not None:
            _resume(lmp)
            _write_meta(lmp, scene, cfg)
            return
    except AgglomError as exc:
        _fail_setup(lmp, str(exc))
        return
    try:
        pos, rad, vel = (chain_scene(scene, cfg["chain_M"], cfg["chain_b"])
                         if cfg["kind"] == "chain" else generate(scene))
    except SceneError as exc:
        _fail_setup(lmp, str(exc))
        return
    n = scene.N_s
    lmp.create_atoms(n, list(range(1, n + 1)), [1] * n, pos.ravel().tolist(),
                     vel.ravel().tolist())
    if lmp.get_natoms() != n:
        _fail_setup(lmp, f"created {lmp.get_natoms()} of {n} atoms: box and scene disagree")
        return
    box = [scene.L] * 3
    t = kstate.free_spheres(pos, rad, vel, np.zeros((n, 3)), scene.rho, box, cfg["max_bonds"])
    if cfg["kind"] == "chain":
        M = cfg["chain_M"]
        if M > 1:
            kstate.bond_chain(t, np.arange(0, M))
        if n - M > 1:
            kstate.bond_chain(t, np.arange(M, n))
    _RUN["tables"] = t
    nlocal = lmp.extract_global("nlocal")
    try:
        arr = _atom_arrays(lmp, nlocal, cfg["max_bonds"])
    except AgglomError as exc:
        _fail_setup(lmp, str(exc))
        return
    tag = arr["tag"][:nlocal]
    arr["radius"][:nlocal] = t.rad[tag - 1]
    arr["rmass"][:nlocal] = t.mass[tag - 1]
    _write_back(t, arr, nlocal)
    _write_meta(lmp, scene, cfg)


def _write_back(t, arr, nlocal):
    tag = arr["tag"][:nlocal]
    body = np.empty((nlocal, kstate.BODY_FIELDS))
    write_atoms(t, tag, nlocal, arr["v"], arr["omega"], arr["agg"],
                arr["off"], arr["bonds"], body)
    arr["body"][:nlocal] = body[:, :12]
    arr["axes"][:nlocal] = body[:, 12:]
    arr["nxt"][:nlocal] = t.nxt[tag - 1] + 1  # member-list order, for a bit-exact rebuild


def _write_meta(lmp, scene, cfg):
    if lmp.extract_setting("world_rank") != 0 or cfg["dump_every"] <= 0:
        return
    d = scene.derived
    meta = dict(dt=d["dt"], V_o=d["V_o"], d_o=d["d_o"], r=d["r"], L=scene.L, N_s=scene.N_s,
                Q_o=scene.Q_o, Q_h=scene.Q_h, Q_v=scene.Q_v, mu=scene.mu, seed=scene.seed,
                dump_every=cfg["dump_every"])
    with open(cfg["dump_file"] + ".json", "w") as fh:
        json.dump(meta, fh, indent=1)


# ---------------------------------------------------------------------------- the run
class AgglomFix:
    """fix python/move: free flight of the aggregates and x written back (initial_integrate)."""

    def __init__(self, ptr):
        self.lmp = _lmp(ptr)
        _RUN["fix"] = self

    def init(self):
        try:
            _init_run(self.lmp)
        except AgglomError as exc:
            _report(self.lmp, exc)
            raise

    def initial_integrate(self, vflag):
        r = _RUN
        if r.get("failed"):
            return
        try:
            _fault_point("move", r, self.lmp)
            if r["atoms"] is None:
                r["atoms"] = _atom_views(self.lmp)
            r["near"].moved(fly(r["tables"], r["dt"], *r["atoms"]))
        except Exception as exc:
            # raising here would stop this rank alone (LAMMPS's error->all in fix python/move
            # waits for the others, which wait in post_force's gather): hand it to post_force
            r["pending_error"] = _error_text(exc)

    def final_integrate(self):
        pass


def _atom_views(lmp):
    """(x, tag, image, nlocal) of the local atoms as numpy views of LAMMPS's arrays. Atoms
    migrate, are sorted and are reallocated only when LAMMPS rebuilds its neighbor lists, so
    the views are kept until then (post_force drops them): fetching image alone costs 30 us."""
    npy = lmp.numpy
    return (npy.extract_atom("x"), npy.extract_atom("id"), npy.extract_atom("image"),
            lmp.extract_global("nlocal"))


def _report(lmp, exc):
    if lmp.extract_setting("world_rank") == 0:
        print(f"ERROR: {exc}", flush=True)


def _init_run(lmp):
    r = _RUN
    if "scene" not in r:
        raise AgglomError("agglom_setup was not run: use inputs/agglom.in as the template")
    scene, cfg = r["scene"], r["cfg"]
    if "tables" not in r:
        raise AgglomError("no scene: run agglom_scene before the first run")
    t = r["tables"]
    mat = material_of(scene, cfg)
    r["dt"] = lmp.extract_global("dt")
    r["params"] = kparams.pack_params(mat, cfg["stress_factor"], cfg["bonds_tested"],
                                      cfg["readings"], r["dt"])
    r["comm"] = _comm(lmp)
    r["rank"] = lmp.extract_setting("world_rank")
    r["nranks"] = lmp.extract_setting("world_size")
    n = len(t.rad)
    r.setdefault("owner", np.zeros(n, dtype=np.int64))
    r.setdefault("broken", np.zeros(n, dtype=np.bool_))
    r.setdefault("log", np.zeros((1, 6)))
    # check_energy: impacts checked, rises beyond round-off, largest relative change
    r.setdefault("energy", np.array([0.0, 0.0, -np.inf]))
    r.setdefault("wall_prev", 0.0)       # wall seconds of the runs this one resumes
    if not kparams.literal_reading(r["params"]):
        from .engine.readings import Workspace
        r.setdefault("ws", Workspace(n))
    r["cand"] = None
    r["near"] = NearPairs(NEAR_MARGIN * cfg["rmax"])
    r["atoms"] = None  # set up may have moved the atoms in LAMMPS's arrays
    r["adhesions_seen"] = t.count[ADHESIONS]
    if "P0" not in r:
        P0, L0, ke0, mt, pscale = totals(t)
        c = 0.5 * t.box
        lscale = float(np.sum(t.M * np.linalg.norm(t.X - c, axis=1) * np.linalg.norm(t.V, axis=1)))
        r.update(P0=P0, L0=L0, ke0=ke0 - 0.5 * np.dot(P0, P0) / mt, mtot=mt, pscale=pscale,
                 lscale=lscale, ke=ke0 - 0.5 * np.dot(P0, P0) / mt, wall0=time.time(),
                 step0=lmp.extract_global("ntimestep"), hist_rows=0)
        r["hist_every"] = max(1, cfg["nsteps"] // 100)  # at least every 1 % of the run
        if r["rank"] == 0:
            with open(cfg["history"], "w") as fh:
                fh.write(",".join(HISTORY_COLUMNS) + "\n")
        _history_row(lmp, r["step0"])
    r["buf"] = np.zeros((0, 2), dtype=np.int64)
    _load_kernels(lmp, r)


def _load_kernels(lmp, r):
    """Call the per-step kernels once on a two-sphere dummy before the run: numba loads their
    machine code from its cache at the first call (0.1-0.3 s together, measured), which would
    otherwise land in the first step, inside LAMMPS's loop time. The run's tables are not
    touched."""
    t = r["tables"]
    d = kstate.empty_tables(2, t.bonds.shape[1], t.box)
    d.M[:], d.mass[:], d.rad[:], d.Ib[:] = 1.0, 1.0, 1e-9, 1.0
    npy = lmp.numpy
    x, tag, image = npy.extract_atom("x"), npy.extract_atom("id"), npy.extract_atom("image")
    if x is not None and tag is not None and image is not None:
        fly(d, 0.0, x, tag, image, 0)
        apply_image_changes(d, tag, image, 0)
    none = np.zeros((0, 2), dtype=np.int64)
    contact_step(d, none, none.copy(), r["params"],
                 np.zeros(2, dtype=np.int64), np.zeros(2, dtype=np.bool_), r["log"], 0)
    near_pairs(d, none, 0.0, none.copy())
    candidate_pairs(np.array([[1.0, 2.0]]), 2)


def _rebuild_candidates(lmp, r):
    from lammps import LMP_SIZE_ROWS, LMP_STYLE_LOCAL, LMP_TYPE_ARRAY
    nrows = lmp.extract_compute(PAIRS_COMPUTE, LMP_STYLE_LOCAL, LMP_SIZE_ROWS)
    if nrows:
        local = np.array(lmp.numpy.extract_compute(PAIRS_COMPUTE, LMP_STYLE_LOCAL, LMP_TYPE_ARRAY))
    else:
        local = np.zeros((0, 2))
    if r["nranks"] > 1:
        local = np.concatenate(r["comm"].allgather(local))
    cand = candidate_pairs(local, len(r["tables"].rad))
    r["cand"] = cand
    if r["buf"].shape[0] < len(cand):
        r["buf"] = np.zeros((len(cand), 2), dtype=np.int64)
    r["near"].new_candidates(len(cand))
    r["rebuilds"] = r.get("rebuilds", 0) + 1


def _error_text(exc):
    if isinstance(exc, AgglomError):
        return str(exc)
    return f"internal error {type(exc).__name__}: {exc}"  # a bug: still one line, every rank


def _fault_point(where, r, lmp):
    """Test hook: AGGLOM_FAULT=<where>:<rank>:<step> raises on that rank at that step, so that
    tests can check that a Python exception on one rank ends every rank cleanly."""
    spec = os.environ.get("AGGLOM_FAULT")
    if spec:
        w, rank, step = spec.split(":")
        if w == where and int(rank) == r["rank"] and int(step) == lmp.extract_global("ntimestep"):
            raise RuntimeError(f"fault injected by AGGLOM_FAULT={spec}")


def post_force(ptr, vflag=0):
    """fix python/invoke post_force: this step's contacts, resolved in global tag order.

    An error on any rank is gathered here, so that all ranks agree on it; rank 0 prints it
    as the one ERROR line, v_done then halts the run (fix halt) and agglom_finish quits
    with status 1. LAMMPS's own error path is the fallback for inputs without fix halt."""
    r = _RUN
    lmp = r["fix"].lmp
    if r.get("failed"):
        raise AgglomError(r["failed"])  # the input has no fix halt on v_done: stop the hard way
    err = r.pop("pending_error", None)
    if err is None:
        try:
            _fault_point("post_force", r, lmp)
            _post_force(lmp, r)
        except Exception as exc:
            err = _error_text(exc)
    if r["nranks"] > 1:
        errs = r["comm"].allgather(err)
        err = next((e for e in errs if e), None)
    if err:
        if r["rank"] == 0:
            print(f"ERROR: {err}", flush=True)
        r["failed"] = err


NEAR_MARGIN = 0.2  # near-pair margin, largest radii (contacts.NearPairs; docs/engine.md)


def _post_force(lmp, r):
    t = r["tables"]
    if "pending" in r and r["rank"] == 0:
        _commit_restart(r)  # LAMMPS wrote and closed the previous step's restart file
    # LAMMPS's neighbor list holds every pair within 2 a_max + skin as of its last build and
    # is rebuilt before any sphere has moved skin/2: read it again after each build
    nbuild = lmp.get_thermo("nbuild")
    if r["cand"] is None or nbuild != r["nbuild"]:
        _rebuild_candidates(lmp, r)
        r["nbuild"] = nbuild
        r["atoms"] = None  # the atoms may have moved in LAMMPS's arrays: views fetched again
    pairs = r["near"].pairs(t, r["cand"])
    step = lmp.extract_global("ntimestep")
    if r["cfg"]["check_energy"] or "ws" in r:
        m = touching(t, pairs, r["buf"]) if len(pairs) else 0
        code, nimp, P = 0, 0, None
        if m and "ws" in r:  # a docs/model.md section 9 reading (engine/readings.py)
            from .engine.readings import resolve_contacts_readings
            ws = r["ws"]
            code, nimp, nfall = resolve_contacts_readings(
                t, r["buf"], m, r["params"], r["owner"], r["broken"], ws.v0, ws.dur,
                ws.touched, ws.tlist, ws.slot_mark, ws.body0)
            r["fallbacks"] = r.get("fallbacks", 0) + nfall
        elif m:
            code, nimp = _resolve_checked(t, r, m)
        if nimp:
            P, ke, mt = kinetic_totals(t)
    else:
        code, nimp, m, P, ke, mt = contact_step(t, pairs, r["buf"], r["params"], r["owner"],
                                                r["broken"], r["log"], 0)
    if code == ERR_BONDS_FULL:
        raise AgglomError(f"a sphere reached -var max_bonds {r['cfg']['max_bonds']} bonds; "
                          "raise -var max_bonds (polydisperse scenes need more)")
    if nimp:
        # only a merge re-images spheres: look for image changes after adhesions only (the
        # scan of every sphere's change costs 24 us at 10^4)
        if t.count[ADHESIONS] != r["adhesions_seen"] and t.imgdelta.any():
            apply_image_changes(t, lmp.numpy.extract_atom("id"), lmp.numpy.extract_atom("image"),
                                lmp.extract_global("nlocal"))
            t.imgdelta[:] = 0
        r["adhesions_seen"] = t.count[ADHESIONS]
        r["ke"] = ke - 0.5 * np.dot(P, P) / mt
    cfg = r["cfg"]
    if cfg["dump_every"] and step % cfg["dump_every"] == 0:
        sync_atoms(lmp)
    if (step - r["step0"]) % r["hist_every"] == 0:
        _history_row(lmp, step)
    every = cfg["restart_every"]
    if every and step % every == 0:
        # LAMMPS writes restart.agglom.<step> at the end of this step: per-atom state first
        if not (cfg["dump_every"] and step % cfg["dump_every"] == 0):
            sync_atoms(lmp)
        if r["rank"] == 0:
            r["pending"] = _snapshot(r, step)


def _resolve_checked(t, r, m):
    """-var check_energy 1: the same resolution, one contact at a time, with every impact's
    energy balance in r["energy"] (engine/checks.py)."""
    from .engine.checks import resolve_checked
    if "mark" not in r:
        r["mark"] = np.zeros(len(t.rad), dtype=np.bool_)
        r["members"] = np.empty(len(t.rad), dtype=np.int64)
    return resolve_checked(t, r["buf"], m, r["params"], r["owner"], r["broken"], r["log"],
                           r["members"], r["mark"], r["energy"], ENERGY_ROUNDOFF)


ENERGY_ROUNDOFF = 1e-12  # relative KE rise of one impact that counts as a rise, not round-off


def sync_atoms(lmp):
    """Write the durable per-atom state of the local atoms (dump, restart, end of run)."""
    r = _RUN
    nlocal = lmp.extract_global("nlocal")
    _write_back(r["tables"], _atom_arrays(lmp, nlocal, r["cfg"]["max_bonds"]), nlocal)
    r["tables"].dirty[:] = False


def observables(step=None):
    """Live observables of the run, cached per step: T, Q_a, Q_b, aggregates, KE ratio..."""
    r = _RUN
    fix = r.get("fix")
    if step is None:
        step = fix.lmp.extract_global("ntimestep") if fix else 0
    cache = r.get("obs")
    if cache and cache["step"] == step and cache["impacts"] == r["tables"].count[IMPACTS]:
        return cache
    t = r["tables"]
    Q_a, Q_b, n_agg = aggregate_fractions(sizes=t.size)  # the engine keeps the sizes
    c = t.count
    d = r["scene"].derived
    obs = dict(step=step, T=step * r.get("dt", d["dt"]) * d["V_o"] / d["d_o"], Q_a=Q_a,
               Q_b=Q_b, aggregates=n_agg,
               ke_ratio=r["ke"] / r["ke0"] if r.get("ke0") else 1.0, impacts=int(c[IMPACTS]),
               adhesions=int(c[ADHESIONS]), rebounds=int(c[REBOUNDS]),
               bonds_broken=int(c[BONDS_BROKEN]))
    r["obs"] = obs
    return obs


def _history_row(lmp, step):
    r = _RUN
    if r["rank"] != 0:
        return
    o = observables(step)
    if r.get("last_hist") == step:
        return
    r["last_hist"] = step
    with open(r["cfg"]["history"], "a") as fh:
        # float(): numpy 2 writes repr(np.float64(x)) as "np.float64(x)"
        fh.write(",".join(repr(float(o[k])) if isinstance(o[k], float) else str(o[k])
                          for k in HISTORY_COLUMNS) + "\n")


# thermo columns (python-style variables) and the stop test (fix halt)
def v_T():
    return float(observables()["T"])


def v_Qa():
    return float(observables()["Q_a"])


def v_Qb():
    return float(observables()["Q_b"])


def v_aggregates():
    return float(observables()["aggregates"])


def v_ke_ratio():
    return float(observables()["ke_ratio"])


def v_impacts():
    return float(observables()["impacts"])


def v_done():
    r = _RUN
    if r.get("failed"):
        return 1.0
    return 1.0 if r.get("ke0") and r["ke"] <= r["scene"].Q_k * r["ke0"] else 0.0


def nonfinite(t):
    """Number of NaN or infinite values in the live rigid state (a stress-run check)."""
    live = t.size > 0
    return int(sum(np.count_nonzero(~np.isfinite(a[live])) for a in (t.X, t.V, t.W, t.L, t.Q)))


def finish(ptr):
    """`python agglom_finish invoke` after the run: per-atom state back, summary JSON."""
    lmp = _lmp(ptr)
    r = _RUN
    if r.get("failed"):
        # the ERROR line is printed; what was written (history rows, dump frames) stays
        lmp.command("quit 1")
        return
    sync_atoms(lmp)
    step = lmp.extract_global("ntimestep")
    _history_row(lmp, step)
    every = r["cfg"]["dump_every"]
    if every and step % every:
        # a run stopped by the energy test: its final state still ends the dump
        lmp.command(f"write_dump all custom {r['cfg']['dump_file']} {DUMP_COLUMNS} "
                    "modify sort id append yes")
    if r["rank"] != 0:
        return
    _commit_restart(r)
    t = r["tables"]
    P, Lt, ke, mt, _ = totals(t)
    o = observables(step)
    mom = float(np.linalg.norm(P - r["P0"]) / r["pscale"]) if r["pscale"] else 0.0
    ang = float(np.linalg.norm(Lt - t.dL_img - r["L0"]) / r["lscale"]) if r["lscale"] else 0.0
    summary = dict(steps=int(step - r["step0"]), T=o["T"], impacts=o["impacts"],
                   adhesions=o["adhesions"], rebounds=o["rebounds"],
                   bonds_broken=o["bonds_broken"], aggregates=o["aggregates"], Q_a=o["Q_a"],
                   Q_b=o["Q_b"], ke_ratio=o["ke_ratio"], momentum_drift=mom,
                   angular_momentum_drift=ang, wall_seconds=r["wall_prev"] + time.time() - r["wall0"],
                   nonfinite=nonfinite(t),
                   ranks=r["nranks"], largest_aggregates=[int(s) for s in aggregate_stats(t.agg).sizes[:10]],
                   candidate_rebuilds=r.get("rebuilds", 0),
                   readings=dict(r["cfg"]["readings"], stress_factor=r["cfg"]["stress_factor"],
                                 bonds_tested=r["cfg"]["bonds_tested"],
                                 restitution=r["cfg"]["restitution"], tol_e=r["cfg"]["tol_e"],
                                 dt_factor=r["scene"].dt_factor,
                                 contact_skin=r["cfg"]["contact_skin"]),
                   prestep_fallbacks=r.get("fallbacks", 0),
                   scene=dict(Q_o=r["scene"].Q_o, Q_h=r["scene"].Q_h, N_s=r["scene"].N_s,
                              Q_v=r["scene"].Q_v, L=r["scene"].L, mu=r["scene"].mu,
                              seed=r["scene"].seed, **r["scene"].derived))
    if r["cfg"]["check_energy"]:
        summary.update(energy_checked_impacts=int(r["energy"][0]), energy_rises=int(r["energy"][1]),
                       max_energy_change=float(r["energy"][2]))
    with open(r["cfg"]["summary"], "w") as fh:
        json.dump(summary, fh, indent=1)
    print(f"agglom: done in {summary['steps']} steps, T = {o['T']:.4g}, KE/KE0 = {o['ke_ratio']:.3g}, "
          f"{o['impacts']} impacts, Q_a = {o['Q_a']:.4g}, Q_b = {o['Q_b']:.4g}; summary in "
          f"{r['cfg']['summary']}", flush=True)
