"""Helpers shared by the tests (importable as ``helpers``: pyproject's pytest ``pythonpath``
puts tests/ on sys.path). Running lmp (through lammps_agglom.launch, as bench/ does), bisection
of thresholds, chain builders, a busy engine scene, synthetic dumps and loading the scripts of
analysis/ and bench/. Dumps are read with the package's own reader,
lammps_agglom.analysis.dump_frames."""
import importlib.util
import json
import math
import os
import shutil
import subprocess
from pathlib import Path

import numpy as np

from lammps_agglom import launch

ROOT = Path(__file__).resolve().parents[1]
INPUTS = ROOT / "inputs"
HAVE_LMP = shutil.which("lmp") is not None
HAVE_MPI = shutil.which("mpirun") is not None

A = 72.6e-6  # the paper's sphere radius [m]
ROUNDOFF = 1e-12  # an impact's relative energy change that would count as a rise


# --------------------------------------------------------------------------------------------
# Running LAMMPS
# --------------------------------------------------------------------------------------------

def lmp_env(**extra):
    """This process's environment (as it is now) with what lmp needs here (launch.env), plus
    `extra`."""
    return launch.env(**extra)


def lmp_command(input_name, variables=None, np=1):
    """lmp -in inputs/<input_name> -var ... (under mpirun -np np when np > 1); variables: a
    dict, or (name, value) pairs (a name may repeat)."""
    return launch.lmp(INPUTS / input_name, variables, np)


def restart_files(restart):
    """The files of restart `restart` (restart.agglom.<step>) that a resume reads: LAMMPS's
    restart file, its sidecar and its bodies file (lammps/restart.py)."""
    from lammps_agglom.formats import RESTART_BODIES
    return restart, restart + ".json", restart + RESTART_BODIES


def run_lmp(workdir, input_name, variables=None, np=1, timeout=600, check=True):
    """Run lmp -in inputs/<input_name> in workdir; returns (CompletedProcess, summary or None).
    variables: a dict, or (name, value) pairs (a name may repeat)."""
    cmd = lmp_command(input_name, variables, np)
    proc = subprocess.run(cmd, cwd=workdir, capture_output=True, text=True, timeout=timeout,
                          env=lmp_env())
    if check and proc.returncode != 0:
        raise AssertionError(f"{' '.join(cmd)} failed ({proc.returncode}):\n"
                             f"{proc.stdout[-3000:]}\n{proc.stderr[-2000:]}")
    summary = Path(workdir, dict(variables or {}).get("summary", "summary.json"))
    if not summary.is_file():  # none, or a device (-var summary /dev/full reads without end)
        return proc, None
    try:
        return proc, json.loads(summary.read_text())
    except ValueError:  # not a summary (a refused -var summary log.lammps)
        return proc, None


def signal_mid_run(cmd, workdir, sig, rows=10, timeout=300, env=None, target=None):
    """Start `cmd` in workdir, send `sig` once its history.csv has `rows` rows (the run is
    in its time loop), to the process itself or, target=k, to its k-th child (an MPI rank);
    wait for it. Returns (return code, screen text)."""
    import time
    screen = Path(workdir) / "screen.txt"
    with open(screen, "w") as out:
        proc = subprocess.Popen(cmd, cwd=workdir, stdout=out, stderr=subprocess.STDOUT,
                                env=env or lmp_env(), stdin=subprocess.DEVNULL)
        history = Path(workdir) / "history.csv"
        deadline = time.time() + timeout
        while not (history.exists() and history.read_text().count("\n") > rows):
            assert proc.poll() is None, "the run ended before it could be signalled: " + \
                screen.read_text()[-2000:]
            assert time.time() < deadline, "the run did not start in time"
            time.sleep(0.02)
        os.kill(proc.pid if target is None else child_pids(proc.pid)[target], sig)
        try:
            rc = proc.wait(timeout=timeout)
        except subprocess.TimeoutExpired:
            proc.kill()
            raise AssertionError("the signalled run hangs: " + screen.read_text()[-2000:])
    return rc, screen.read_text()


def child_pids(pid):
    """The children of process pid, in pid order (from /proc)."""
    kids = []
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            fields = stat.read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue
        if int(fields[1]) == pid:
            kids.append(int(stat.parent.name))
    return sorted(kids)


# --------------------------------------------------------------------------------------------
# Thresholds and chains
# --------------------------------------------------------------------------------------------

def bisect_threshold(pred, lo, hi):
    """Smallest x at which pred(x) holds, bracketed by lo (False) and hi (True), to the last
    double."""
    assert not pred(lo) and pred(hi)
    while True:
        mid = 0.5 * (lo + hi)
        if not lo < mid < hi:
            return hi
        if pred(mid):
            hi = mid
        else:
            lo = mid


def chain_centres(n, start, spacing=2 * A, axis=0):
    """Centres [m] of n spheres in a straight line along ``axis``, the first at ``start``,
    ``spacing`` apart (2 A: touching spheres of the paper's radius)."""
    c = np.zeros((n, 3))
    c[:, axis] = np.arange(n) * spacing
    return c + np.asarray(start, float)


def chain_body(N, x0, velocity, mat, radius=A):
    """The rigid body of a straight chain of N touching spheres along x, the first at x0."""
    from lammps_agglom.aggregates import body_from_spheres
    return body_from_spheres(chain_centres(N, [x0, 0.0, 0.0], 2 * radius), np.full(N, radius),
                             mat.rho, velocity)


def chain_aggregate(N, first_id, x0, v, mat, radius=A):
    """A straight bonded chain of N touching spheres along x (ids first_id.., the first at
    x0), moving at v along x."""
    from lammps_agglom.aggregates import Aggregate
    ids = np.arange(first_id, first_id + N)
    return Aggregate.from_spheres(ids, chain_centres(N, [x0, 0, 0], 2 * radius),
                                  np.full(N, radius), mat.rho, [(i, i + 1) for i in ids[:-1]],
                                  [v, 0, 0])


def busy_tables(max_bonds=12, Qh=2.0):
    """Engine tables of a dense, sticky, breakable scene (300 spheres, every pair a candidate,
    max_bonds bond slots a sphere; Qh 6: aggregates grow past dimers), its packed parameters,
    the candidate pairs and the time step: (t, p, cand, dt)."""
    from lammps_agglom.engine import params, state
    from lammps_agglom.engine.contacts import candidate_pairs
    from lammps_agglom.material import material_of
    from lammps_agglom.options import RunOptions
    from lammps_agglom.scene import generate, scene_of
    opts = RunOptions(Ns=300, Qv=0.3, Qo=10.0, Qh=Qh)
    scene = scene_of(opts)
    pos, rad, vel = generate(scene)
    t = state.free_spheres(pos, rad, vel, np.zeros_like(pos), scene.rho, [scene.L] * 3,
                           max_bonds)
    n = len(rad)
    allpairs = np.array([(i, j) for i in range(n) for j in range(i + 1, n)], dtype=np.int64)
    return t, params.pack_params(material_of(opts)), candidate_pairs(allpairs + 1, n), \
        scene.derived["dt"]


# --------------------------------------------------------------------------------------------
# Synthetic dumps for the analysis
# --------------------------------------------------------------------------------------------

DUMP_RADIUS = 1.0e-4  # sphere radius of the synthetic dumps [m]
DUMP_BOX = 4.0e-3     # their box side [m]
DUMP_COLS = "id i_agg x y z vx vy vz radius ix iy iz"
_D = 2 * DUMP_RADIUS   # touching distance of equal spheres
META = {"dt": 1e-6, "V_o": 20.0, "d_o": 4e-4, "r": DUMP_RADIUS, "L": DUMP_BOX, "N_s": 18,
        "Q_o": 4.0, "Q_h": 0.5, "Q_v": 0.2, "mu": 0.3, "seed": 1, "dump_every": 10}
HISTORY_HEADER = ("step,T,Q_a,Q_b,ke_ratio,aggregates,impacts,adhesions,rebounds,"
                  "bonds_broken\n")


def frame_text(step, ids, agg, xu, radius, L=DUMP_BOX, lo=-DUMP_BOX / 2, cols=DUMP_COLS,
               fmt="%.17g"):
    """One dump frame from unwrapped positions xu (n, 3): wrapped into [lo, lo+L) with image
    flags, as LAMMPS writes them."""
    xu = np.asarray(xu, float)
    img = np.floor((xu - lo) / L).astype(int)
    x = xu - img * L
    radius = np.broadcast_to(radius, (len(ids),))
    lines = ["ITEM: TIMESTEP", str(step), "ITEM: NUMBER OF ATOMS", str(len(ids)),
             "ITEM: BOX BOUNDS pp pp pp"] + [f"{lo:.17g} {lo + L:.17g}"] * 3
    lines.append("ITEM: ATOMS " + cols)
    names = cols.split()
    for k in np.argsort(ids):
        vals = {"id": str(ids[k]), "i_agg": str(agg[k]), "x": fmt % x[k, 0], "y": fmt % x[k, 1],
                "z": fmt % x[k, 2], "vx": "0", "vy": "0", "vz": "0",
                "radius": fmt % radius[k], "ix": str(img[k, 0]), "iy": str(img[k, 1]),
                "iz": str(img[k, 2]), "xu": fmt % xu[k, 0], "yu": fmt % xu[k, 1],
                "zu": fmt % xu[k, 2]}
        lines.append(" ".join(vals[c] for c in names))
    return "\n".join(lines) + "\n"


class Scene:
    """Spheres with ids 1..n, aggregate ids = smallest member id, unwrapped positions."""

    def __init__(self):
        self.pos, self.agg = [], []

    def add(self, centres, bonded=True):
        centres = np.atleast_2d(np.asarray(centres, float))
        first = len(self.pos) + 1
        for k, c in enumerate(centres):
            self.pos.append(c)
            self.agg.append(first if bonded else first + k)
        return self

    @property
    def ids(self):
        return np.arange(1, len(self.pos) + 1)

    def text(self, step=0, **kw):
        return frame_text(step, self.ids, np.array(self.agg), np.array(self.pos), DUMP_RADIUS,
                          **kw)


def fcc_ball(R, spacing=0.999 * _D):
    """FCC packing of touching spheres within radius R of the origin."""
    s = spacing * math.sqrt(2)
    k = int(R / s) + 2
    base = np.array([[0, 0, 0], [.5, .5, 0], [.5, 0, .5], [0, .5, .5]])
    g = np.mgrid[-k:k + 1, -k:k + 1, -k:k + 1].reshape(3, -1).T
    p = (g[:, None, :] + base[None]).reshape(-1, 3) * s
    return p[np.linalg.norm(p, axis=1) <= R]


def known_scene():
    """Chain of 5 across the x boundary, 2x2x2 cube across the (lo, lo, lo) corner, a dimer,
    3 free spheres. Box [-L/2, L/2)."""
    h = DUMP_BOX / 2
    s = Scene()
    s.add(chain_centres(5, [h - 2.2 * _D, 0, 0], 0.999 * _D))        # ids 1-5, agg 1, wraps x
    cube = np.array([[i, j, k] for i in (0, 1) for j in (0, 1) for k in (0, 1)]) * 0.999 * _D
    s.add(cube + (-h - 0.5 * _D))                                     # ids 6-13, agg 6, wraps xyz
    s.add(chain_centres(2, [0, 0.5e-3, 0], 0.999 * _D))               # ids 14-15, agg 14
    s.add([[1e-3, -1e-3, 0], [-1e-3, 1e-3, 1e-3], [0, -1.5e-3, -1e-3]], bonded=False)
    return s


def write(path, *frames, meta=None):
    """A dump file of the given frames' text, and its DUMP.json when meta is given."""
    Path(path).write_text("".join(frames))
    if meta is not None:
        Path(str(path) + ".json").write_text(json.dumps(meta))
    return str(path)


# --------------------------------------------------------------------------------------------
# The scripts of analysis/ and bench/
# --------------------------------------------------------------------------------------------

def load_script(name, module_name=None, folder="analysis"):
    """The script <folder>/<name>.py (analysis/ or bench/) as a module (the scripts are not a
    package)."""
    spec = importlib.util.spec_from_file_location(module_name or name,
                                                  ROOT / folder / f"{name}.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def results_of(summary, not_results):
    """The summary without the keys in not_results, at the top and in its `skipped` block
    (whose near_pairs depends on the steps the near-pair lists were made at, which a resume
    or another LAMMPS changes: docs/engine.md, Skips)."""
    out = {k: v for k, v in summary.items() if k not in not_results}
    if "skipped" in out:
        out["skipped"] = {k: v for k, v in out["skipped"].items() if k not in not_results}
    return out


GOLDEN = ROOT / "tests" / "data" / "golden"


def golden_scenes():
    """{name: its -var values} of tests/data/golden/scenes.txt, in the file's order."""
    out = {}
    for line in (GOLDEN / "scenes.txt").read_text().splitlines():
        if not line.strip():
            continue
        name, *args = line.split()
        assert all(args[k] == "-var" for k in range(0, len(args), 3)), line
        out[name] = {args[k + 1]: args[k + 2] for k in range(0, len(args), 3)}
    return out


def assert_recorded_summary(got, want, not_results=("wall_seconds", "ranks")):
    """Every key of a recorded summary `want` has its value in `got` (but the keys in
    not_results); new keys are allowed, in the `scene` block too (tests/data/golden/README.md)."""
    for key, value in want.items():
        if key in not_results:
            continue
        if key == "scene":
            for k, v in value.items():
                assert got["scene"][k] == v, ("scene", k, got["scene"][k], v)
        else:
            assert got[key] == value, (key, got[key], value)


DOC = ROOT / "docs" / "reliability.md"


def doc_catalogue(doc=DOC):
    """{case: message} of every row `| case | ... | exit | `ERROR: ...` |` of the bad-input
    catalogues of docs/reliability.md; the tests hold the messages and check it shows them."""
    import re
    out = {}
    for line in Path(doc).read_text().splitlines():
        m = re.match(r"\| (\w+) \| .* \| \d \| `(ERROR: .*)` \|$", line)
        if m:
            out[m.group(1)] = m.group(2)
    return out


def matches(line, message):
    """`line` is `message`, where each `…` of message stands for any text (the machine's)."""
    pieces = message.split("…")
    if len(pieces) == 1:
        return line == message
    pos = 0
    for k, piece in enumerate(pieces):
        at = line.find(piece, pos)
        if at < 0 or (k == 0 and at != 0):
            return False
        pos = at + len(piece)
    return pieces[-1] == "" or line.endswith(pieces[-1])


def one_error_line(proc):
    """A rejected run: non-zero exit, exactly one line with ERROR, no traceback. Returns
    (that line, the whole output)."""
    out = proc.stdout + proc.stderr
    errors = [l for l in out.splitlines() if "ERROR" in l]
    assert proc.returncode != 0
    assert len(errors) == 1, out[-3000:]
    assert "Traceback" not in out
    return errors[0], out


def unused_rows(like, first, k):
    """k rows from row `first` on as a decomposed rank's tables leave the rows they do not use
    (ranks.RankTables): empty_tables' rows, each its own aggregate at its row, size 0.
    like: tables of the same bond slots and box."""
    from lammps_agglom.engine.tables import empty_tables
    blank = empty_tables(k, like.bonds.shape[1], like.box, pool=1, first=first)
    blank.size[:] = 0
    return blank
