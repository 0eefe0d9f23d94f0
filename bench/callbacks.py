"""Thread CPU time of the engine's two per-step callbacks, early and late in a run, serially.

    python bench/callbacks.py [--size 10000] [--steps 1800] [--rep 5] [--other CHECKOUT]
                              [--var NAME VALUE ...] [--json FILE]

inputs/agglom.in runs in-process (the lammps Python module) with the fix's initial_integrate
(free flight and x written) and post_force (contacts, impacts, outputs) wrapped, each call's
thread CPU time (time.thread_time_ns) recorded: what the engine itself costs a step, without
LAMMPS's share and less disturbed by other processes than the loop's wall time. Printed per
checkout: the median µs per step of each callback in the early window (steps 0-300) and the
late one (the last 300 steps), the fastest of --rep runs; with --other the two checkouts run
alternately in this invocation (each in a fresh process, its own package on PYTHONPATH).
The box is the literal scene's at N_s (Q_v = 0.2 at the paper's radius); --var adds -vars
(e.g. --var Qh 6). The trajectories of two engines differ at round-off once bonds form, so
the late states differ too: the summary's impacts and aggregates are printed beside them.
"""
import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
WINDOW = 300


def one_run(root, n, steps, variables):
    """In this process: the run, then {callback: per-step µs} and its summary (a child's body)."""
    sys.path.insert(0, str(root))
    import numpy as np
    import lammps_agglom.lammps as layer
    spent = {"fly": [], "post_force": []}
    fly, post = layer.AgglomFix.initial_integrate, layer.post_force

    def timed_fly(self, vflag):
        t0 = time.thread_time_ns()
        fly(self, vflag)
        spent["fly"].append(time.thread_time_ns() - t0)

    def timed_post(ptr, vflag=0):
        t0 = time.thread_time_ns()
        post(ptr, vflag)
        spent["post_force"].append(time.thread_time_ns() - t0)
    layer.AgglomFix.initial_integrate = timed_fly
    layer.post_force = timed_post  # the input imports it by this name when it wires the fix
    run_input(root, n, steps, variables)
    s = json.loads(Path("summary.json").read_text())
    out = {}
    for name, t in spent.items():
        us = np.array(t) / 1e3
        out[f"early_{name}"] = float(np.median(us[:WINDOW]))
        out[f"late_{name}"] = float(np.median(us[-WINDOW:]))
    out.update(steps=len(spent["fly"]), impacts=s["impacts"], aggregates=s["aggregates"],
               largest=s["largest_aggregates"][:3])
    return out


def run_input(root, n, steps, variables):
    """inputs/agglom.in of the checkout root run in this process (the lammps Python module),
    N_s = n in the literal scene's box (Q_v = 0.2 at the paper's radius), steps steps, no
    thermo, no time limit, -vars added from variables ((name, value) pairs). Returns the
    lammps object, open."""
    from lammps import lammps
    L = 2e-3 * (n / 1000) ** (1 / 3)
    args = ["-log", "none", "-screen", "none", "-var", "Ns", str(n), "-var", "L", repr(L),
            "-var", "steps", str(steps), "-var", "thermo_every", str(10 ** 9), "-var", "Tmax",
            "1e9", "-var", "agglom_root", str(root)]
    for name, value in variables:
        args += ["-var", name, value]
    lmp = lammps(cmdargs=args)
    lmp.file(str(Path(root) / "inputs/agglom.in"))
    return lmp


def in_child(root, module, call, cwd):
    """module.call (a call in Python source, on a module of bench/) in a fresh process in cwd,
    with root's package on PYTHONPATH; its result, which it prints as JSON on its last line."""
    env = dict(os.environ, PYTHONPATH=str(root))
    code = (f"import sys, json; sys.path.insert(0, {str(ROOT / 'bench')!r}); import {module}; "
            f"print(json.dumps({module}.{call}))")
    proc = subprocess.run([sys.executable, "-c", code], cwd=cwd, env=env, capture_output=True,
                          text=True)
    if proc.returncode:
        sys.exit(f"benchmark run failed ({root}):\n{proc.stderr[-2000:]}")
    return json.loads(proc.stdout.strip().splitlines()[-1])


def measure(root, n, steps, variables, cwd):
    """one_run in a fresh process (its own package on PYTHONPATH) in cwd."""
    return in_child(root, "callbacks", f"one_run({str(root)!r}, {n}, {steps}, "
                    f"{list(map(tuple, variables))!r})", cwd)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--size", type=int, default=10000)
    ap.add_argument("--steps", type=int, default=1800)
    ap.add_argument("--rep", type=int, default=5)
    ap.add_argument("--other", default=None, help="another checkout, run alternately")
    ap.add_argument("--var", nargs=2, action="append", default=[], metavar=("NAME", "VALUE"))
    ap.add_argument("--json", default=None)
    args = ap.parse_args(argv)
    if args.steps < 2 * WINDOW:
        ap.error(f"--steps {args.steps}: at least {2 * WINDOW} (two windows of {WINDOW})")
    roots = [ROOT] + ([Path(args.other).resolve()] if args.other else [])
    runs = {str(r): [] for r in roots}
    with tempfile.TemporaryDirectory() as d:
        for r in roots:  # numba's cache loaded (or compiled) outside the measured runs
            measure(r, 1000, 2 * WINDOW, args.var, d)
        for _ in range(args.rep):
            for r in roots:
                runs[str(r)].append(measure(r, args.size, args.steps, args.var, d))
    rows = []
    for r, got in runs.items():
        row = dict(checkout=r, N_s=args.size, steps=args.steps, vars=args.var, rep=args.rep)
        for k in ("early_fly", "early_post_force", "late_fly", "late_post_force"):
            row[k] = min(g[k] for g in got)
            row["all_" + k] = [round(g[k], 1) for g in got]
        row.update({k: got[0][k] for k in ("impacts", "aggregates", "largest")})
        rows.append(row)
        print(f"{r}: early fly {row['early_fly']:.0f} post_force {row['early_post_force']:.0f}"
              f" | late fly {row['late_fly']:.0f} post_force {row['late_post_force']:.0f} µs"
              f" (fastest of {args.rep}); impacts {row['impacts']}, aggregates"
              f" {row['aggregates']}, largest {row['largest']}")
    if args.json:
        Path(args.json).write_text(json.dumps(rows, indent=1))


if __name__ == "__main__":
    main()
