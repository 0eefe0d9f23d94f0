"""Per-step cost of the engine against plain LAMMPS granular on the same atoms.

    python bench/engine.py [--sizes 10000 100000] [--np 1 2] [--steps 300] [--late 1500]

For each N_s and rank count it runs, in this one invocation:
  baseline  bench/baseline.in: the same scene's atoms, pair_style zero + fix nve/sphere, the
            same neighbor skin and steps;
  early     inputs/agglom.in, steps 0..S (impacts densest);
  late      bench/late.in: the engine's steps L..L+S, then the baseline for S steps from
            the state the engine reached, in one process.
and prints microseconds per step and the ratios engine / baseline, through bench/scale.py
(which adds impacts/s and memory). Loop times come from the LAMMPS log ("Loop time of"), so
start-up and the numba load are excluded.
"""
import argparse
import json
import os
import re
import subprocess
import sys
from pathlib import Path

from lammps_agglom import launch

ROOT = Path(__file__).resolve().parents[1]


def loop_time(inp, nranks, variables, cwd, with_memory=False, run=0, root=None):
    """Run lmp once; returns (loop seconds, steps, summary or None[, peak RSS in bytes of the
    largest process: rank or mpirun, from wait4]) of the run-th `run` command of the input
    (-1: its last; a tuple of indices gives a tuple of seconds and of steps). root: another
    checkout whose package and inputs the run uses (PYTHONPATH), e.g. to time an earlier
    engine in the same invocation."""
    cmd = launch.lmp(inp, variables, nranks, extra=("-var", "agglom_root", root or ROOT))
    env = launch.env(PYTHONPATH=str(root)) if root else launch.env()
    with open(Path(cwd, "stdout.txt"), "w") as out_fh:
        proc = subprocess.Popen(cmd, cwd=cwd, stdout=out_fh, stderr=subprocess.STDOUT, env=env)
        _, status, usage = os.wait4(proc.pid, 0)
        proc.returncode = os.waitstatus_to_exitcode(status)
    out = Path(cwd, "stdout.txt").read_text()
    if proc.returncode:
        sys.exit(f"benchmark run failed: {' '.join(cmd)}\n{out[-2000:]}")
    loops = re.findall(r"Loop time of ([0-9.eE+-]+) on \d+ procs for (\d+) steps", out)
    if isinstance(run, tuple):
        sec, steps = tuple(float(loops[k][0]) for k in run), tuple(int(loops[k][1]) for k in run)
    else:
        sec, steps = float(loops[run][0]), int(loops[run][1])
    summary = Path(cwd, "summary.json")
    res = (sec, steps, json.loads(summary.read_text()) if summary.exists() else None)
    return res + (usage.ru_maxrss * 1024,) if with_memory else res


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--sizes", type=int, nargs="+", default=[10000])
    ap.add_argument("--np", type=int, nargs="+", default=[1, 2])
    ap.add_argument("--steps", type=int, default=300)
    ap.add_argument("--late", type=int, default=1500)
    args = ap.parse_args(argv)
    # the measurement itself is bench/scale.py's, with a late window at every size
    import scale
    scale.main(["--sizes", *map(str, args.sizes), "--np", *map(str, args.np), "--steps",
                str(args.steps), "--late", str(args.late), "--late-max", str(max(args.sizes)),
                "--scenes", "literal"])


if __name__ == "__main__":
    main()
