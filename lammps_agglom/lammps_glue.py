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

import numpy as np

from .engine import params as kparams
from .engine import state as kstate
from .engine.contacts import candidate_pairs, max_displacement, touching
from .engine.exchange import apply_image_changes, write_atoms, write_positions
from .engine.flight import advance, totals
from .engine.state import ADHESIONS, BONDS_BROKEN, IMPACTS, REBOUNDS
from .engine.step import ERR_BONDS_FULL, resolve_contacts
from .scene import Scene, SceneError, generate
from .stats import aggregate_stats

FIX_PROPERTY = "agglom"          # fix property/atom ID holding the durable per-atom state
PAIRS_COMPUTE = "agglom_pairs"   # compute property/local patom1 patom2
DUMP_COLUMNS = "id i_agg x y z vx vy vz radius ix iy iz"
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
    lmp.command(f'print "ERROR: {text}"')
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
    "scene": ("scene", str), "N": ("N", float), "V": ("V", float),
    # MODEL.md section 9 readings (engine/readings.py) and the fixed-point tolerance
    "restructure": ("restructure", str), "stress_dt": ("stress_dt", str),
    "stress_area": ("stress_area", str), "contacts": ("contacts", str),
    "tol_e": ("tol_e", float),
}


def _string_variable(lmp, name):
    """Text of an index/string-style variable, or None. The 2021 Python wrapper only reads
    equal- and atom-style variables, while its C call returns the text for other styles."""
    import ctypes
    from lammps import constants
    if hasattr(constants, "LMP_VAR_STRING"):  # newer LAMMPS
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
               contact_skin=values.get("contact_skin", 0.5), max_bonds=values.get("max_bonds", 12.0),
               summary=values.get("summary", "summary.json"), history=values.get("history", "history.csv"),
               dump_file=values.get("dump_file", "dump.agglom"),
               stress_factor=values.get("stress_factor", 2.0),
               bonds_tested=values.get("bonds_tested", "pre-existing"),
               friction_cap=values.get("friction_cap", 1.0),
               restitution=values.get("restitution", "exact"), kind=kind,
               tol_e=values.get("tol_e", 0.1),
               readings={k: values.get(k, c[0]) for k, c in kparams.READING_CHOICES.items()})
    for name, ok, why in [
        ("Tmax", cfg["Tmax"] > 0, "must be > 0 (dimensionless time T = t V_o / d_o)"),
        ("steps", cfg["steps"] >= 1 and cfg["steps"] == int(cfg["steps"]), "must be an integer >= 1"),
        ("dump_every", cfg["dump_every"] >= 0 and cfg["dump_every"] == int(cfg["dump_every"]),
         "must be an integer >= 0 (0 = no dump)"),
        ("thermo_every", cfg["thermo_every"] >= 1, "must be an integer >= 1"),
        ("contact_skin", 0 < cfg["contact_skin"] <= 4, "must be in (0, 4] (in largest radii)"),
        ("max_bonds", 1 <= cfg["max_bonds"] <= 64, "must be an integer in [1, 64]"),
        ("stress_factor", cfg["stress_factor"] > 0, "must be > 0"),
        ("bonds_tested", cfg["bonds_tested"] in ("pre-existing", "all"), "must be pre-existing or all"),
        ("restitution", cfg["restitution"] in ("exact", "fixed-point"), "must be exact or fixed-point"),
        ("tol_e", 0 < cfg["tol_e"] < 1, "must be in (0, 1) (used by -var restitution fixed-point)"),
    ]:
        if not ok:
            raise SceneError(f"-var {name} {cfg[name]!r} is invalid: it {why}")
    for name, choices in kparams.READING_CHOICES.items():
        if cfg["readings"][name] not in choices:
            raise SceneError(f"-var {name} {cfg['readings'][name]!r} is invalid: it must be "
                             f"{' or '.join(choices)} (MODEL.md section 9; inputs/README.md)")
    for k in ("steps", "dump_every", "thermo_every", "max_bonds"):
        cfg[k] = int(cfg[k])
    d = scene.derived
    cfg["nsteps"] = int(min(cfg["steps"], math.ceil(cfg["Tmax"] / d["T_per_step"])))
    return scene, cfg


CHAIN_RADIUS = 7.255663357195624e-05  # m, the paper scene's radius


def chain_values(values):
    """MODEL.md section 7's experiment as scene values: a sphere (tag 1) meets a straight
    chain of N touching, bonded spheres (tags 2..N+1) head-on along its axis, both at V."""
    N, V = values.get("N", 4.0), values.get("V", 5.0)
    if not (N >= 1 and N == int(N)):
        raise SceneError(f"-var N {N!r} is invalid: it must be an integer >= 1")
    if not V > 0:
        raise SceneError(f"-var V {V!r} is invalid: it must be > 0 (m/s)")
    r = CHAIN_RADIUS
    L = 4.0 * (N + 3) * 2 * r
    zeta, H, A_f, rho = (values.get(k, d) for k, d in
                         (("zeta", 4e-4), ("H", 400e6), ("A_f", 0.6), ("rho", 6000.0)))
    v_min_wall = math.sqrt(3 * zeta * H * A_f / (2 * rho))
    return dict(N_s=N + 1, L=L, Q_v=4 / 3 * math.pi * r ** 3 * (N + 1) / L ** 3,
                Q_o=V / v_min_wall, Tmax=values.get("Tmax", 1e9),
                steps=values.get("steps", 60.0))


def chain_scene(scene):
    """Positions, radii, velocities of the chain experiment (tag order), SI units."""
    n = scene.N_s
    r = scene.derived["r"]
    V = scene.derived["V_o"]
    c = 0.5 * scene.L
    pos = np.full((n, 3), c)
    pos[1:, 0] = c + 2 * r * np.arange(n - 1)
    pos[0, 0] = c - 2 * r - 0.2 * r
    vel = np.zeros((n, 3))
    vel[0, 0] = V
    vel[1:, 0] = -V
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
    except (SceneError, ValueError) as exc:
        _fail_setup(lmp, str(exc))
        return
    d = scene.derived
    rmax = d["r"] * (scene.radius_ratio ** (2 / 3) if scene.radius_ratio != 1 else 1.0)
    cfg["rmax"] = rmax
    cfg["cut"] = 2 * rmax * (1 + 0.5 * cfg["contact_skin"])
    _RUN.clear()
    _RUN.update(scene=scene, cfg=cfg)
    for name, value in [("agglom_dt", d["dt"]), ("agglom_cut", cfg["cut"]),
                        ("agglom_skin", 0.3 * 2 * rmax), ("agglom_nsteps", cfg["nsteps"]),
                        ("agglom_dump_every", cfg["dump_every"]), ("agglom_Vo", d["V_o"]),
                        ("agglom_r", d["r"]), ("agglom_thermo", cfg["thermo_every"]),
                        ("agglom_L", scene.L), ("agglom_cut_plain", 2 * rmax)]:
        lmp.command(f"variable {name} equal {value!r}")
    lmp.command(f"variable agglom_dump_file string {cfg['dump_file']}")
    if lmp.extract_setting("world_rank") == 0:
        print(f"agglom: Ns={scene.N_s} r={d['r']:.6g} m V_o={d['V_o']:.6g} m/s dt={d['dt']:.6g} s "
              f"d_o={d['d_o']:.6g} m, {cfg['nsteps']} steps at most (T <= {cfg['Tmax']})", flush=True)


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
    arr["body"] = npy.extract_atom("d2_body", LAMMPS_DOUBLE_2D, nlocal, kstate.BODY_FIELDS)
    if any(arr[k] is None for k in ("agg", "off", "bonds", "body")):
        raise AgglomError(
            f"fix property/atom is missing: add 'fix {FIX_PROPERTY} all property/atom i_agg "
            f"d2_off 3 i2_bond {max_bonds} d2_body {kstate.BODY_FIELDS}' before the atoms exist")
    return arr


def create_scene(ptr):
    """`python agglom_scene invoke`: create the scene's atoms and their durable state."""
    lmp = _lmp(ptr)
    scene, cfg = _RUN["scene"], _RUN["cfg"]
    try:
        pos, rad, vel = chain_scene(scene) if cfg["kind"] == "chain" else generate(scene)
    except SceneError as exc:
        _fail_setup(lmp, str(exc))
        return
    n = scene.N_s
    if lmp.extract_atom("radius") is None:
        _fail_setup(lmp, "atom_style has no radius: use atom_style sphere")
        return
    lmp.create_atoms(n, list(range(1, n + 1)), [1] * n, pos.ravel().tolist(),
                     vel.ravel().tolist())
    if lmp.get_natoms() != n:
        _fail_setup(lmp, f"created {lmp.get_natoms()} of {n} atoms: box and scene disagree")
        return
    box = [scene.L] * 3
    t = kstate.free_spheres(pos, rad, vel, np.zeros((n, 3)), scene.rho, box, cfg["max_bonds"])
    if cfg["kind"] == "chain" and n > 2:
        kstate.bond_chain(t, np.arange(1, n))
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
    write_atoms(t, arr["tag"][:nlocal], nlocal, arr["v"], arr["omega"], arr["agg"],
                arr["off"], arr["bonds"], arr["body"])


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
        t = r["tables"]
        advance(t, r["dt"])
        lmp = self.lmp
        nlocal = lmp.extract_global("nlocal")
        npy = lmp.numpy
        write_positions(t, npy.extract_atom("x"), npy.extract_atom("id"),
                        npy.extract_atom("image"), nlocal)

    def final_integrate(self):
        pass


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
    if not kparams.literal_reading(r["params"]):
        from .engine.readings import Workspace
        r.setdefault("ws", Workspace(n))
    r["cand"] = None
    r["skin_c"] = cfg["cut"] - 2 * cfg["rmax"]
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
    r["pos0"] = r["tables"].pos.copy()
    r["rebuilds"] = r.get("rebuilds", 0) + 1


def post_force(ptr, vflag=0):
    """fix python/invoke post_force: this step's contacts, resolved in global tag order."""
    r = _RUN
    lmp = r["fix"].lmp
    err = None
    try:
        _post_force(lmp, r)
    except AgglomError as exc:
        err = str(exc)
    except Exception as exc:  # a bug: still stop every rank cleanly, with its type and text
        err = f"internal error {type(exc).__name__}: {exc}"
    if r["nranks"] > 1:
        errs = r["comm"].allgather(err)
        err = next((e for e in errs if e), None)
    if err:
        if r["rank"] == 0:
            print(f"ERROR: {err}", flush=True)
        raise AgglomError(err)


def _post_force(lmp, r):
    t = r["tables"]
    # candidates hold every pair within 2 a_max + skin_c: valid while no sphere moved skin_c/2
    if r["cand"] is None or max_displacement(t, r["pos0"]) > 0.45 * r["skin_c"]:
        _rebuild_candidates(lmp, r)
    step = lmp.extract_global("ntimestep")
    m = touching(t, r["cand"], r["buf"]) if len(r["cand"]) else 0
    if m:
        if "ws" in r:  # a MODEL.md section 9 reading (engine/readings.py)
            from .engine.readings import resolve_contacts_readings
            ws = r["ws"]
            code, nimp, nfall = resolve_contacts_readings(
                t, r["buf"], m, r["params"], r["owner"], r["broken"], ws.v0, ws.dur,
                ws.touched, ws.tlist, ws.slot_mark, ws.body0)
            r["fallbacks"] = r.get("fallbacks", 0) + nfall
        else:
            code, nimp, _ = resolve_contacts(t, r["buf"], m, r["params"], r["owner"],
                                             r["broken"], r["log"], 0)
        if code == ERR_BONDS_FULL:
            raise AgglomError(f"a sphere reached -var max_bonds {r['cfg']['max_bonds']} bonds; "
                              "raise -var max_bonds (polydisperse scenes need more)")
        if nimp:
            nlocal = lmp.extract_global("nlocal")
            if t.imgdelta.any():
                apply_image_changes(t, lmp.numpy.extract_atom("id"), lmp.numpy.extract_atom("image"), nlocal)
                t.imgdelta[:] = 0
            P, Lt, ke, mt, _ = totals(t)
            r["ke"] = ke - 0.5 * np.dot(P, P) / mt
    cfg = r["cfg"]
    if cfg["dump_every"] and step % cfg["dump_every"] == 0:
        sync_atoms(lmp)
    if (step - r["step0"]) % r["hist_every"] == 0:
        _history_row(lmp, step)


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
    st = aggregate_stats(t.agg)
    c = t.count
    d = r["scene"].derived
    obs = dict(step=step, T=step * r.get("dt", d["dt"]) * d["V_o"] / d["d_o"], Q_a=st.Q_a,
               Q_b=st.Q_b, aggregates=st.n_aggregates,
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
        fh.write(",".join(repr(o[k]) if isinstance(o[k], float) else str(o[k])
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
    return 1.0 if r.get("ke0") and r["ke"] <= r["scene"].Q_k * r["ke0"] else 0.0


def finish(ptr):
    """`python agglom_finish invoke` after the run: per-atom state back, summary JSON."""
    lmp = _lmp(ptr)
    r = _RUN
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
    t = r["tables"]
    P, Lt, ke, mt, _ = totals(t)
    o = observables(step)
    mom = float(np.linalg.norm(P - r["P0"]) / r["pscale"]) if r["pscale"] else 0.0
    ang = float(np.linalg.norm(Lt - t.dL_img - r["L0"]) / r["lscale"]) if r["lscale"] else 0.0
    summary = dict(steps=int(step - r["step0"]), T=o["T"], impacts=o["impacts"],
                   adhesions=o["adhesions"], rebounds=o["rebounds"],
                   bonds_broken=o["bonds_broken"], aggregates=o["aggregates"], Q_a=o["Q_a"],
                   Q_b=o["Q_b"], ke_ratio=o["ke_ratio"], momentum_drift=mom,
                   angular_momentum_drift=ang, wall_seconds=time.time() - r["wall0"],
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
    with open(r["cfg"]["summary"], "w") as fh:
        json.dump(summary, fh, indent=1)
    print(f"agglom: done in {summary['steps']} steps, T = {o['T']:.4g}, KE/KE0 = {o['ke_ratio']:.3g}, "
          f"{o['impacts']} impacts, Q_a = {o['Q_a']:.4g}, Q_b = {o['Q_b']:.4g}; summary in "
          f"{r['cfg']['summary']}", flush=True)
