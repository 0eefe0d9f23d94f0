"""Per-step cost of the engine against plain LAMMPS granular on the same atoms.

    python bench/engine.py [--sizes 10000 100000] [--np 1 2] [--steps 300] [--late 1500]

For each N_s and rank count it runs, in this one invocation:
  baseline  bench/baseline.in: the same scene's atoms, pair_style zero + fix nve/sphere, the
            same neighbor skin and steps;
  early     inputs/agglom.in, steps 0..S (impacts densest);
  late      inputs/agglom.in, steps L..L+S, timed as run(L+S) - run(L).
and prints microseconds per step and the ratios engine / baseline. Loop times come from the
LAMMPS log ("Loop time of"), so start-up and the numba load are excluded.
"""
import argparse
import json
import os
import re
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
ENV = dict(os.environ, OMPI_ALLOW_RUN_AS_ROOT="1", OMPI_ALLOW_RUN_AS_ROOT_CONFIRM="1",
           OMP_NUM_THREADS="1")


def loop_time(inp, nranks, variables, cwd, with_memory=False):
    """Run lmp once; returns (loop seconds, steps, summary or None[, peak RSS in bytes of the
    largest process: rank or mpirun, from wait4])."""
    cmd = ["lmp", "-in", str(inp), "-log", "log.lammps"]
    for k, v in variables.items():
        cmd += ["-var", k, str(v)]
    if nranks > 1:
        cmd = ["mpirun", "-np", str(nranks), "--oversubscribe"] + cmd
    with open(Path(cwd, "stdout.txt"), "w") as out_fh:
        proc = subprocess.Popen(cmd, cwd=cwd, stdout=out_fh, stderr=subprocess.STDOUT, env=ENV)
        _, status, usage = os.wait4(proc.pid, 0)
        proc.returncode = os.waitstatus_to_exitcode(status)
    out = Path(cwd, "stdout.txt").read_text()
    if proc.returncode:
        sys.exit(f"benchmark run failed: {' '.join(cmd)}\n{out[-2000:]}")
    m = re.search(r"Loop time of ([0-9.eE+-]+) on \d+ procs for (\d+) steps", out)
    summary = Path(cwd, "summary.json")
    res = (float(m.group(1)), int(m.group(2)),
           json.loads(summary.read_text()) if summary.exists() else None)
    return res + (usage.ru_maxrss * 1024,) if with_memory else res


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--sizes", type=int, nargs="+", default=[10000])
    ap.add_argument("--np", type=int, nargs="+", default=[1, 2])
    ap.add_argument("--steps", type=int, default=300)
    ap.add_argument("--late", type=int, default=1500)
    args = ap.parse_args(argv)
    print(f"{'N_s':>8} {'np':>3} {'base us/step':>13} {'early us/step':>14} {'late us/step':>13} "
          f"{'early/base':>11} {'late/base':>10} {'impacts early':>14} {'impacts/s early':>16}")
    for n in args.sizes:
        L = 2e-3 * (n / 1000) ** (1 / 3)  # the paper's volume fraction and radius
        common = dict(Ns=n, L=L, thermo_every=10 ** 9, Tmax=1e9)
        for nranks in args.np:
            with tempfile.TemporaryDirectory() as d:
                loop_time(ROOT / "inputs/agglom.in", 1, dict(common, Ns=1000, L=2e-3, steps=5), d)  # numba cache warm
                tb, sb, _ = loop_time(ROOT / "bench/baseline.in", nranks, dict(common, steps=args.steps), d)
                te, se, s_early = loop_time(ROOT / "inputs/agglom.in", nranks, dict(common, steps=args.steps), d)
                tl0, _, _ = loop_time(ROOT / "inputs/agglom.in", nranks, dict(common, steps=args.late), d)
                tl1, _, s_late = loop_time(ROOT / "inputs/agglom.in", nranks, dict(common, steps=args.late + args.steps), d)
            base = tb / sb * 1e6
            early = te / se * 1e6
            late = (tl1 - tl0) / args.steps * 1e6
            print(f"{n:>8} {nranks:>3} {base:>13.1f} {early:>14.1f} {late:>13.1f} {early / base:>11.2f} "
                  f"{late / base:>10.2f} {s_early['impacts']:>14} {s_early['impacts'] / te:>16.0f}", flush=True)


if __name__ == "__main__":
    main()
