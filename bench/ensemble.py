"""The physics as an ensemble over seeds: record it, and compare two engines with Welch's t.

    python bench/ensemble.py record --json FILE [--scenes qh6 sf022 literal] [--seeds 16]
                                    [--Ns 3000] [--jobs 2] [--first-seed 1]
    python bench/ensemble.py compare BEFORE.json AFTER.json [--t-max 3.5]

A change that is allowed to alter results at round-off (docs/engine.md: merges and splits from
the two records) changes every trajectory of an aggregating scene after the first event whose
bits differ; what it must not change is the physics. `record` runs each scene for --seeds
seeds at N_s = --Ns (the paper's Q_v = 0.2 and radius: L = 2e-3 (Ns/1000)^(1/3) m), twice
per seed: to T = 10 and to the default end (Tmax 50 or the Q_k stop); the first run's summary
is the state of the second at T = 10, since neither trajectory depends on the history's row
spacing. It keeps Q_a, Q_b, the largest aggregate and the impacts of both summaries.

Two ensembles recorded with the same seeds start from the same scenes and part only as their
round-off grows, so their means are correlated and Welch's t is lenient there; with other seeds
(--first-seed) the two are independent samples, as Welch's t assumes.

`compare` prints, per scene, time and quantity, the two means, their seed-to-seed standard
deviations and Welch's t = (m1 - m2) / sqrt(s1^2/n1 + s2^2/n2). It exits 1 when any |t|
exceeds --t-max (default 3.5: over the 24 comparisons of the default scenes, the chance that
one of them exceeds it for the same physics is about 1 %, Bonferroni), 0 otherwise.
A quantity that is the same in every run of both ensembles (t undefined) passes only when the
two constants are equal.
"""
import argparse
import json
import math
import subprocess
import sys
import tempfile
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

from lammps_agglom import launch

ROOT = Path(__file__).resolve().parents[1]
SCENES = {"qh6": dict(Qh=6), "sf022": dict(stress_factor=0.22), "literal": {}}
QUANTITIES = ("Q_a", "Q_b", "largest", "impacts")
TIMES = ("T10", "end")


def run_one(variables):
    """One lmp run of inputs/agglom.in with these -vars in a fresh folder: its summary."""
    with tempfile.TemporaryDirectory() as d:
        cmd = launch.lmp(ROOT / "inputs/agglom.in", variables, extra=("-screen", "none"))
        proc = subprocess.run(cmd, cwd=d, capture_output=True, text=True, env=launch.env())
        if proc.returncode:
            sys.exit(f"ensemble run failed: {' '.join(cmd)}\n{proc.stdout[-2000:]}"
                     f"{proc.stderr[-1000:]}")
        s = json.loads(Path(d, "summary.json").read_text())
    return dict(Q_a=s["Q_a"], Q_b=s["Q_b"], largest=s["largest_aggregates"][0],
                impacts=s["impacts"], T=s["T"], steps=s["steps"])


def record(args):
    L = 2e-3 * (args.Ns / 1000) ** (1 / 3)
    jobs = []
    for name in args.scenes:
        for seed in range(args.first_seed, args.first_seed + args.seeds):
            base = dict(SCENES[name], Ns=args.Ns, L=L, seed=seed, thermo_every=10 ** 9)
            jobs.append((name, seed, "T10", dict(base, Tmax=10)))
            jobs.append((name, seed, "end", base))
    with ThreadPoolExecutor(args.jobs) as pool:
        results = list(pool.map(lambda job: run_one(job[3]), jobs))
    out = dict(Ns=args.Ns, L=L, seeds=list(range(args.first_seed, args.first_seed + args.seeds)),
               scenes={name: dict(vars=SCENES[name], T10=[], end=[]) for name in args.scenes})
    for (name, seed, when, _), res in zip(jobs, results):
        out["scenes"][name][when].append(dict(res, seed=seed))
    Path(args.json).write_text(json.dumps(out, indent=1))
    print(f"wrote {args.json}: {len(jobs)} runs")


def _stats(values):
    n = len(values)
    m = sum(values) / n
    var = sum((v - m) ** 2 for v in values) / (n - 1) if n > 1 else 0.0
    return n, m, var


def welch(a, b):
    """Welch's t of two samples; 0 for two equal constants, inf for two different ones."""
    na, ma, va = _stats(a)
    nb, mb, vb = _stats(b)
    se = math.sqrt(va / na + vb / nb)
    if se == 0.0:
        return 0.0 if ma == mb else math.inf
    return (ma - mb) / se


def compare(before, after, t_max):
    """Rows (scene, time, quantity, mean before, sd, mean after, sd, t) and whether all pass."""
    rows, ok = [], True
    for name, sb in before["scenes"].items():
        sa = after["scenes"].get(name)
        if sa is None:
            continue
        for when in TIMES:
            for q in QUANTITIES:
                a = [r[q] for r in sb[when]]
                b = [r[q] for r in sa[when]]
                t = welch(a, b)
                _, ma, va = _stats(a)
                _, mb, vb = _stats(b)
                rows.append((name, when, q, ma, math.sqrt(va), mb, math.sqrt(vb), t))
                ok = ok and abs(t) <= t_max
    return rows, ok


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = ap.add_subparsers(dest="cmd", required=True)
    r = sub.add_parser("record")
    r.add_argument("--json", required=True)
    r.add_argument("--scenes", nargs="+", default=list(SCENES), choices=list(SCENES))
    r.add_argument("--seeds", type=int, default=16)
    r.add_argument("--first-seed", type=int, default=1)
    r.add_argument("--Ns", type=int, default=3000)
    r.add_argument("--jobs", type=int, default=2)
    c = sub.add_parser("compare")
    c.add_argument("before")
    c.add_argument("after")
    c.add_argument("--t-max", type=float, default=3.5)
    args = ap.parse_args(argv)
    if args.cmd == "record":
        record(args)
        return 0
    rows, ok = compare(json.loads(Path(args.before).read_text()),
                       json.loads(Path(args.after).read_text()), args.t_max)
    print(f"{'scene':>8} {'time':>4} {'quantity':>8} {'before':>12} {'sd':>10} {'after':>12} "
          f"{'sd':>10} {'t':>7}")
    for name, when, q, ma, sa, mb, sb, t in rows:
        print(f"{name:>8} {when:>4} {q:>8} {ma:>12.5g} {sa:>10.3g} {mb:>12.5g} {sb:>10.3g} "
              f"{t:>7.2f}")
    print("the same physics within the seed-to-seed scatter" if ok else
          f"DIFFERENT: some |t| > {args.t_max}")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
