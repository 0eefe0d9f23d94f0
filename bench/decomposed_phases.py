"""Where a decomposed run's step goes, phase by phase: one run of the decomposed engine
(AGGLOM_DECOMPOSED=1) with a timer around each of the engine's phase functions, and each
rank's wall time in each, in ms a step, with LAMMPS's loop time.

    python bench/decomposed_phases.py [--size 100000] [--steps 300] [--np 2]
                                      [--var NAME VALUE ...] [--json FILE]

The timers are installed from outside the package: a sitecustomize.py in a temporary folder
on the run's PYTHONPATH wraps the functions named in PHASES (module, attribute) before the
run starts, and each rank writes its sums there at exit. Nothing in the package changes (the
wrappers' own cost, two clock reads a call, is not measured here). A phase's time includes
the phases it calls (the indented names) and its waits in collectives for the slower rank.
"""
import json
import os
import re
import subprocess
import sys
import tempfile
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from decomposed_run import scene_parser, scene_variables  # noqa: E402
from engine import ROOT  # noqa: E402

sys.path.insert(0, str(ROOT))
from lammps_agglom import launch  # noqa: E402
from lammps_agglom.engine.decomposed import DECOMPOSED_RUN_ENV  # noqa: E402

# (label, module, attribute; a dotted attribute is a method of a class): in the order printed
PHASES = (
    ("fly (initial_integrate)", "lammps_agglom.lammps.rank_driver", "fly"),
    ("post_force", "lammps_agglom.lammps.fix", "_post_force_ranks"),
    ("  step", "lammps_agglom.lammps.rank_driver", "step"),
    ("    reneighbour", "lammps_agglom.engine.decomposed", "RankEngine.reneighbour"),
    ("    candidates' rows", "lammps_agglom.engine.decomposed", "RankEngine.rows_of"),
    ("    touching", "lammps_agglom.engine.decomposed", "touching"),
    ("    share_pairs", "lammps_agglom.engine.decomposed", "share_pairs"),
    ("      keep_local", "lammps_agglom.engine.rank_islands", "_keep_local"),
    ("    flight's totals", "lammps_agglom.engine.decomposed", "RankEngine._flight_change"),
    ("    resolve_by_islands", "lammps_agglom.engine.decomposed", "resolve_by_islands"),
    ("      at home", "lammps_agglom.engine.rank_islands", "_resolve_at_home"),
    ("      own_members", "lammps_agglom.engine.rank_islands", "own_members"),
    ("      pack_rows (sets)", "lammps_agglom.engine.rank_islands", "pack_rows"),
    ("      resolve_set", "lammps_agglom.engine.rank_islands", "_resolve_set"),
    ("      share (results)", "lammps_agglom.engine.rank_islands", "_share"),
    ("      kernels (resolve_logged)", "lammps_agglom.engine.entry", "resolve_logged"),
    ("    totals moved on", "lammps_agglom.engine.decomposed", "RankEngine._advance_totals"),
    ("  print_totals", "lammps_agglom.lammps.rank_driver", "print_totals"),
)

_SITE = '''
import atexit, functools, importlib, json, os, time
_T = {}
def _wrap(label, module, attr):
    obj = importlib.import_module(module)
    *owner, name = attr.split(".")
    for o in owner:
        obj = getattr(obj, o)
    f = getattr(obj, name)
    @functools.wraps(f)
    def timed(*a, **k):
        t0 = time.perf_counter()
        try:
            return f(*a, **k)
        finally:
            v = _T.setdefault(label, [0.0, 0])
            v[0] += time.perf_counter() - t0
            v[1] += 1
    setattr(obj, name, timed)
for _p in PHASES:
    _wrap(*_p)
def _report():
    rank = os.environ.get("OMPI_COMM_WORLD_RANK", os.environ.get("PMI_RANK", "0"))
    with open(os.path.join(os.path.dirname(__file__), f"phases.{rank}.json"), "w") as fh:
        json.dump(_T, fh)
atexit.register(_report)
'''


def main(argv=None):
    ap = scene_parser(__doc__, 100000, 300)
    ap.add_argument("--np", type=int, default=2)
    a = ap.parse_args(argv)
    n = a.size
    variables = scene_variables(a)
    with tempfile.TemporaryDirectory() as tmp:
        site = Path(tmp, "site")
        site.mkdir()
        (site / "sitecustomize.py").write_text(f"PHASES = {PHASES!r}\n" + _SITE)
        path = os.pathsep.join([str(ROOT), str(site)])
        cmd = launch.lmp(ROOT / "inputs/agglom.in", variables, a.np,
                         extra=("-var", "agglom_root", ROOT))
        out = subprocess.run(cmd, cwd=tmp, capture_output=True, text=True,
                             env=launch.env(PYTHONPATH=path, **{DECOMPOSED_RUN_ENV: "1"}))
        text = out.stdout + out.stderr
        if out.returncode:
            sys.exit(f"benchmark run failed: {' '.join(map(str, cmd))}\n{text[-2000:]}")
        ranks = {int(f.name.split(".")[1]): json.loads(f.read_text())
                 for f in site.glob("phases.*.json")}
    loop = float(re.search(r"Loop time of ([0-9.eE+-]+)", text).group(1))
    steps = a.steps
    print(f"N_s = {n}, np {a.np}, {steps} steps, {' '.join(f'-var {k} {v}' for k, v in a.var)}"
          f": loop time {loop:.3f} s ({loop / steps * 1e3:.2f} ms a step)")
    print("  ms a step, per rank".ljust(34) + "".join(f"{'rank ' + str(r):>10s}"
                                                      for r in sorted(ranks)))
    for label, _, _ in PHASES:
        print(f"  {label:32s}" + "".join(f"{ranks[r].get(label, [0.0])[0] / steps * 1e3:10.2f}"
                                         for r in sorted(ranks)))
    if a.json:
        Path(a.json).write_text(json.dumps(dict(
            size=n, np=a.np, steps=steps, vars=dict(a.var), loop_seconds=loop,
            ms_per_step={str(r): {k: v[0] / steps * 1e3 for k, v in d.items()}
                         for r, d in ranks.items()}), indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
