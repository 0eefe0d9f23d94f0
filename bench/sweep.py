"""Resumable sweeps of the paper's Figures 3 and 4 (docs/model.md section 8), and their plots.

    python bench/sweep.py run   --figure 3 4 --seeds 3 [--reading literal] [--np 1] [--jobs 2]
    python bench/sweep.py plot  --figure 3 4 [--reading literal] [--png-dir docs/img]
    python bench/sweep.py table --figure 3 4 [--reading literal | --reading-list A B ...]
    python bench/sweep.py summary --figure 3 4 --reading-list A B ...   # Q_b / Q_a grid

Figure 3: Q_h = 0.5, Q_o in {1, 2, 3, 4, 5, 6, 8}. Figure 4: Q_o = 4, Q_h in {1, 0.75, 0.5,
0.35, 0.25}. N_s = 1000, seeds 1..S (one seed = one packing, shared by every point, as in the
paper: "using the same initial packing"). Each run is inputs/agglom.in in its own folder
  OUT/READING/fig3/Qo4_Qh0.5/seed1/{summary.json,history.csv,log.lammps}
and a point is finished (and skipped) when summary.json and history.csv are both there and
its vars.json holds the same -vars (another --Tmax or --var reruns it).
At most --jobs runs (default 2; the machine has 2 shared cores) go at once; --np runs each
under mpirun (results do not depend on the rank count).

A reading (docs/model.md section 9) is a named set of -var values (READINGS below) or an ad-hoc
one, --reading "name:var=value,var=value". Extra -vars for every run: --var NAME VALUE.
"""
from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time
from pathlib import Path

from lammps_agglom import launch

ROOT = Path(__file__).resolve().parents[1]
INPUT = ROOT / "inputs" / "agglom.in"

FIGURES = {
    "3": [dict(Qo=q, Qh=0.5) for q in (1, 2, 3, 4, 5, 6, 8)],
    "4": [dict(Qo=4, Qh=q) for q in (1, 0.75, 0.5, 0.35, 0.25)],
    # not in the paper: stronger bonds at Q_o = 4, to find where the literal rules aggregate
    "qh": [dict(Qo=4, Qh=q) for q in (1, 1.25, 1.5, 2, 3, 4, 5, 6, 8, 16)],
}

# docs/model.md section 9's ambiguous choices, one -var set each (inputs/README.md explains them).
READINGS = {
    "literal": {},                                       # docs/model.md section 5 exactly
    "bonds-all": {"bonds_tested": "all"},
    "restructure-step": {"restructure": "step"},
    "stress-dt-step": {"stress_dt": "step"},
    "area-one": {"stress_area": "one"},
    "contacts-prestep": {"contacts": "prestep"},
    # the paper's own restitution solver: the (relaxed) fixed point at its TOL_e = 0.1
    "paper-solver": {"restitution": "fixed-point", "tol_e": 0.1},
    "paper-solver-factor-0.25": {"restitution": "fixed-point", "tol_e": 0.1, "stress_factor": 0.25},
    "paper-solver-factor-0.5": {"restitution": "fixed-point", "tol_e": 0.1, "stress_factor": 0.5},
    "factor-1": {"stress_factor": 1.0},
    "factor-0.5": {"stress_factor": 0.5},
    "factor-0.25": {"stress_factor": 0.25},
    "factor-0.22": {"stress_factor": 0.22},
    "factor-0.2": {"stress_factor": 0.2},
    "factor-0.1": {"stress_factor": 0.1},
    "dtstep-factor-4": {"stress_dt": "step", "stress_factor": 4.0},
    "dtstep-factor-8": {"stress_dt": "step", "stress_factor": 8.0},
    "dtstep-factor-16": {"stress_dt": "step", "stress_factor": 16.0},
    "dtstep-factor-32": {"stress_dt": "step", "stress_factor": 32.0},
}


def parse_reading(text):
    """'literal' (a READINGS name) or 'name:var=value,var=value' -> (name, vars)."""
    if text in READINGS:
        return text, dict(READINGS[text])
    if ":" not in text:
        sys.exit(f"ERROR: --reading {text!r} is unknown: use one of {', '.join(READINGS)} "
                 "or 'name:var=value,...'")
    name, rest = text.split(":", 1)
    out = {}
    for item in filter(None, rest.split(",")):
        if "=" not in item:
            sys.exit(f"ERROR: --reading item {item!r} is not var=value")
        k, v = item.split("=", 1)
        out[k.strip()] = v.strip()
    return name, out


def point_name(pt):
    return f"Qo{pt['Qo']:g}_Qh{pt['Qh']:g}"


def run_dirs(out, reading, figures, seeds):
    """(folder, -vars) for every run of the sweep, in a fixed order."""
    name, rvars = reading
    rows = []
    for fig in figures:
        for pt in FIGURES[fig]:
            for seed in range(1, seeds + 1):
                d = Path(out, name, f"fig{fig}", point_name(pt), f"seed{seed}")
                rows.append((d, dict(rvars, Qo=pt["Qo"], Qh=pt["Qh"], seed=seed)))
    return rows


def finished(d, variables=None):
    """summary.json and history.csv are there (and, given variables, the run used exactly
    those -vars: a sweep repeated with another --Tmax or --var reruns its points)."""
    if not ((d / "summary.json").exists() and (d / "history.csv").exists()):
        return False
    if variables is None:
        return True
    try:
        done = json.loads((d / "vars.json").read_text())
    except (OSError, ValueError):
        return False
    return done == json.loads(json.dumps(variables))


def command(variables, nranks):
    return launch.lmp(INPUT, variables, nranks, extra=("-screen", "none"))


def cmd_run(args):
    reading = parse_reading(args.reading)
    extra = dict(args.var or [])
    rows = [(d, dict(v, Ns=args.Ns, Tmax=args.Tmax, **extra))
            for d, v in run_dirs(args.out, reading, args.figure, args.seeds)]
    todo = [(d, v) for d, v in rows if not finished(d, v)]
    print(f"sweep {reading[0]}: {len(rows)} runs, {len(rows) - len(todo)} finished, "
          f"{len(todo)} to do", flush=True)
    running = []
    failed = 0
    t0 = time.time()
    while todo or running:
        while todo and len(running) < args.jobs:
            d, v = todo.pop(0)
            d.mkdir(parents=True, exist_ok=True)
            for f in ("summary.json", "history.csv"):
                (d / f).unlink(missing_ok=True)  # a half-finished run starts again
            (d / "vars.json").write_text(json.dumps(v, indent=1))
            running.append((d, subprocess.Popen(command(v, args.np), cwd=d, env=launch.env(),
                                                stdout=subprocess.DEVNULL, stderr=subprocess.STDOUT)))
        time.sleep(0.2)
        for item in list(running):
            d, proc = item
            if proc.poll() is None:
                continue
            running.remove(item)
            if proc.returncode or not finished(d):
                failed += 1
                print(f"FAILED ({proc.returncode}): {d} (see {d}/log.lammps)", flush=True)
            else:
                s = json.loads((d / "summary.json").read_text())
                print(f"{d.relative_to(args.out)}: T={s['T']:.3g} Q_a={s['Q_a']:.3f} "
                      f"Q_b={s['Q_b']:.3f} largest={s['largest_aggregates'][:3]} "
                      f"({s['wall_seconds']:.1f} s)", flush=True)
    print(f"sweep {reading[0]} done in {time.time() - t0:.0f} s, {failed} failed", flush=True)
    return 1 if failed else 0


# ---------------------------------------------------------------------------- results
def load(out, reading, fig, seeds=None):
    """{point name: [(history rows as dict of arrays, summary), ... per seed]} of one figure."""
    import numpy as np
    name = reading[0]
    res = {}
    for pt in FIGURES[fig]:
        runs = []
        base = Path(out, name, f"fig{fig}", point_name(pt))
        for d in sorted(base.glob("seed*"), key=lambda p: int(p.name[4:])):
            if seeds and int(d.name[4:]) > seeds:
                continue
            if not finished(d):
                continue
            h = np.genfromtxt(d / "history.csv", delimiter=",", names=True)
            runs.append((h, json.loads((d / "summary.json").read_text())))
        res[point_name(pt)] = (pt, runs)
    return res


def _common_grid(runs, key):
    """Seed curves of column key on a common T grid (each held at its last value after its
    run stopped): returns (T, array seeds x T)."""
    import numpy as np
    tmax = max(h["T"][-1] for h, _ in runs)
    T = np.linspace(0, tmax, 400)
    Y = np.array([np.interp(T, h["T"], h[key]) for h, _ in runs])
    return T, Y


def cmd_plot(args):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    reading = parse_reading(args.reading)
    Path(args.png_dir).mkdir(parents=True, exist_ok=True)
    for fig in args.figure:
        res = load(args.out, reading, fig, args.seeds)
        f, axes = plt.subplots(1, 2, figsize=(11, 4.2), sharex=True)
        label_key = "Qo" if fig == "3" else "Qh"
        for c, (pname, (pt, runs)) in enumerate(res.items()):
            if not runs:
                continue
            for ax, key in zip(axes, ("Q_a", "Q_b")):
                T, Y = _common_grid(runs, key)
                col = f"C{c}"
                ax.plot(T, Y.mean(0), color=col, label=f"{label_key} = {pt[label_key]:g} ({len(runs)} seeds)")
                ax.fill_between(T, Y.min(0), Y.max(0), color=col, alpha=0.2, lw=0)
        for ax, key in zip(axes, ("Q_a", "Q_b")):
            ax.set_xlabel("T = t V_o / d_o")
            ax.set_ylabel(key)
            ax.set_ylim(0, 1)
            ax.grid(alpha=0.3)
        fixed = "Q_h = 0.5" if fig == "3" else "Q_o = 4"
        title = f"Fig. {fig}" if fig in ("3", "4") else "Q_h scan"
        axes[0].set_title(f"{title} ({fixed}), reading {reading[0]}: Q_a")
        axes[1].set_title("Q_b (line: seed mean, band: seed min-max)")
        axes[1].legend(fontsize=8)
        f.tight_layout()
        png = Path(args.png_dir, f"fig{fig}_{reading[0]}.png")
        f.savefig(png, dpi=90)
        plt.close(f)
        print(f"wrote {png}")
    return 0


def cmd_table(args):
    """Markdown: per point, seed mean (min-max) of final Q_a, Q_b, the max over time of Q_b,
    the two largest aggregates per seed, and impacts."""
    import numpy as np
    for text in args.reading_list or [args.reading]:
        reading = parse_reading(text)
        for fig in args.figure:
            res = load(args.out, reading, fig, args.seeds)
            print(f"\nreading `{reading[0]}`, Figure {fig}\n")
            print("| point | seeds | final Q_a | final Q_b | max_T Q_b | two largest (per seed) | final T | impacts |")
            print("|---|---|---|---|---|---|---|---|")
            for pname, (pt, runs) in res.items():
                if not runs:
                    print(f"| {pname} | 0 | | | | | | |")
                    continue
                fa = np.array([s["Q_a"] for _, s in runs])
                fb = np.array([s["Q_b"] for _, s in runs])
                mb = np.array([h["Q_b"].max() for h, _ in runs])
                big = "; ".join("/".join(str(x) for x in s["largest_aggregates"][:2]) for _, s in runs)
                Tf = np.array([s["T"] for _, s in runs])
                imp = np.array([s["impacts"] for _, s in runs])

                def mm(a, fmt="{:.3f}"):
                    return f"{fmt.format(a.mean())} ({fmt.format(a.min())}-{fmt.format(a.max())})"
                print(f"| Qo={pt['Qo']:g} Qh={pt['Qh']:g} | {len(runs)} | {mm(fa)} | {mm(fb)} | "
                      f"{mm(mb)} | {big} | {mm(Tf, '{:.1f}')} | {mm(imp, '{:.0f}')} |")
    return 0


def cmd_summary(args):
    """Markdown: one row per reading, one column per point: seed-mean final Q_b / Q_a."""
    import numpy as np
    names = args.reading_list or [args.reading]
    cols = [(fig, pt) for fig in args.figure for pt in FIGURES[fig]]
    print("| reading | " + " | ".join(f"F{fig} {point_name(pt)}" for fig, pt in cols) + " |")
    print("|---|" + "---|" * len(cols))
    for text in names:
        reading = parse_reading(text)
        cells = []
        for fig in args.figure:
            res = load(args.out, reading, fig, args.seeds)
            for pt in FIGURES[fig]:
                runs = res[point_name(pt)][1]
                if not runs:
                    cells.append("–")
                    continue
                qb = np.mean([s["Q_b"] for _, s in runs])
                qa = np.mean([s["Q_a"] for _, s in runs])
                cells.append(f"{qb:.3f} / {qa:.2f}")
        print(f"| {reading[0]} | " + " | ".join(cells) + " |")
    return 0


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = ap.add_subparsers(dest="cmd", required=True)
    for name in ("run", "plot", "table", "summary"):
        p = sub.add_parser(name)
        p.add_argument("--figure", nargs="+", choices=list(FIGURES), default=["3", "4"])
        p.add_argument("--out", default=str(ROOT / "runs" / "sweeps"))
        p.add_argument("--reading", default="literal",
                       help=f"one of {', '.join(READINGS)}, or 'name:var=value,...'")
        p.add_argument("--seeds", type=int, default=3 if name == "run" else None)
        if name == "run":
            p.add_argument("--Ns", type=int, default=1000)
            p.add_argument("--Tmax", type=float, default=40.0)
            p.add_argument("--np", type=int, default=1)
            p.add_argument("--jobs", type=int, default=2)
            p.add_argument("--var", nargs=2, action="append", metavar=("NAME", "VALUE"))
        if name == "plot":
            p.add_argument("--png-dir", default=str(ROOT / "docs" / "img"))
        if name in ("table", "summary"):
            p.add_argument("--reading-list", nargs="+")
    args = ap.parse_args(argv)
    if args.cmd == "run" and (args.jobs < 1 or args.jobs * args.np > 2):
        print("WARNING: more than 2 processes at once on this 2-core machine", flush=True)
    return dict(run=cmd_run, plot=cmd_plot, table=cmd_table, summary=cmd_summary)[args.cmd](args)


if __name__ == "__main__":
    sys.exit(main())
