"""Peak memory per sphere: the sum of all ranks' peak resident sizes (RSS), set-up alone and a
short run with its set-up.

    python bench/memory.py [--sizes 100000 1000000] [--np 2] [--steps 20] [--json FILE]
                           [--keep DIR]

For each N_s (box scaled to keep the paper's Q_v = 0.2 and radius, as bench/scale.py) and
rank count, in this one invocation:
  set-up  bench/setup.in: inputs/agglom.in's set-up to the end of agglom_scene (scene, atoms,
          tables, durable per-atom state), then each rank's peak RSS (VmHWM,
          lammps/lib.py peak_resident), summed;
  run     inputs/agglom.in -var steps STEPS: the summary's memory.peak_bytes, the sum of the
          peak RSS of the ranks on rank 0's node at the end of the run, set-up included
          (lammps/commands.py _node_peak).
Printed per row: bytes per sphere of both, and of the set-up the largest rank's share. A first
run at 1000 spheres loads numba's cache, so that a compilation's memory counts in neither.

What the figures hold: every rank's process floor (Python, numpy, numba's kernels, MPI and
LAMMPS, about 120 MB a rank), LAMMPS's own atoms, the replicated tables (engine/tables.py,
on every rank) and the scratch of the set-up or the run. A short run touches only part of the
tables' zero pages (those of bodies, splits and re-imaging fill in as aggregates form), so its
peak grows with the steps; give --steps to see it. --keep DIR runs in DIR and keeps each
run's screen output there (setup-N-np.txt, run-N-np.txt) with its files.
"""
import argparse
import json
import re
import subprocess
import sys
import tempfile
from pathlib import Path

from lammps_agglom import launch

ROOT = Path(__file__).resolve().parents[1]


def run(inp, nranks, variables, cwd, keep=None):
    """lmp once in cwd; returns its stdout (exits with the tail on failure), also written to
    cwd/keep if given."""
    cmd = launch.lmp(inp, variables, nranks)
    proc = subprocess.run(cmd, cwd=cwd, capture_output=True, text=True, env=launch.env())
    if keep:
        Path(cwd, keep).write_text(proc.stdout + proc.stderr)
    if proc.returncode:
        sys.exit(f"benchmark run failed: {' '.join(cmd)}\n{proc.stdout[-2000:]}{proc.stderr[-2000:]}")
    return proc.stdout


def measure(n, nranks, steps, keep=None):
    L = 2e-3 * (n / 1000) ** (1 / 3)
    common = dict(Ns=n, L=L, thermo_every=10 ** 9, Tmax=1e9)
    with tempfile.TemporaryDirectory() as tmp:
        d = keep or tmp
        Path(d).mkdir(parents=True, exist_ok=True)
        run(ROOT / "inputs/agglom.in", 1, dict(common, Ns=1000, L=2e-3, steps=5), d)  # warm cache
        out = run(ROOT / "bench/setup.in", nranks, common, d, keep and f"setup-{n}-{nranks}.txt")
        peaks = [int(p) for p in re.search(r"agglom-bench: set-up peaks ([0-9 ]+)", out)[1].split()]
        run(ROOT / "inputs/agglom.in", nranks, dict(common, steps=steps), d,
            keep and f"run-{n}-{nranks}.txt")
        summary = json.loads(Path(d, "summary.json").read_text())
    mem = summary["memory"]
    return dict(N_s=n, np=nranks, steps=steps, setup_peak_bytes=sum(peaks),
                setup_peaks_bytes=peaks, run_peak_bytes=mem["peak_bytes"],
                estimate_bytes=mem["estimate_bytes"],
                setup_B_per_sphere=sum(peaks) / n, run_B_per_sphere=mem["peak_bytes"] / n,
                setup_largest_rank_B_per_sphere=max(peaks) / n)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--sizes", type=int, nargs="+", default=[100000])
    ap.add_argument("--np", type=int, nargs="+", default=[2])
    ap.add_argument("--steps", type=int, default=20)
    ap.add_argument("--json", help="write the rows to this file")
    ap.add_argument("--keep", help="run in this folder and keep the runs' screen output")
    args = ap.parse_args(argv)
    rows = []
    print(f"{'N_s':>9} {'np':>3} {'steps':>6} {'set-up B/sphere':>16} {'run B/sphere':>13} "
          f"{'largest rank, set-up':>21}")
    for n in args.sizes:
        for nranks in args.np:
            row = measure(n, nranks, args.steps, args.keep)
            rows.append(row)
            print(f"{n:>9} {nranks:>3} {args.steps:>6} {row['setup_B_per_sphere']:>16.0f} "
                  f"{row['run_B_per_sphere']:>13.0f} {row['setup_largest_rank_B_per_sphere']:>21.0f}",
                  flush=True)
    if args.json:
        Path(args.json).write_text(json.dumps(rows, indent=1) + "\n")


if __name__ == "__main__":
    main()
