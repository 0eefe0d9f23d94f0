"""Cost against N_s: the engine against plain LAMMPS granular on the same atoms, serial and np 2.

    python bench/scale.py [--sizes 1000 10000 100000 1000000] [--np 1 2] [--steps 300]
                          [--late 1500] [--late-max 100000] [--json FILE] [--plot FILE]
                          [--scenes literal qh6 sf022] [--agg-sizes 10000 30000 100000]
                          [--agg-steps 1500] [--agg-rep 3] [--agg-np 1] [--box 30000:2.88e-3]
                          [--rows FILE ...] [--other CHECKOUT] [--rep R] [--seed S]

Two kinds of scene. The literal default scene (`literal`, below) and aggregating scenes, in
which aggregates grow to thousands of spheres: `qh6` (-var Qh 6) and `sf022` (-var
stress_factor 0.22). An aggregating scene runs --agg-steps steps from the start, against the
baseline for the same steps in the same invocation, alternating, each figure the fastest of
--agg-rep runs, on each rank count of --agg-np (default serial). Its box is the literal scene's (Q_v = 0.2 at the paper's radius)
unless --box N:L gives another side L (m) for N spheres; the default --box 30000:2.88e-3 is
the 3·10⁴ scene of docs/engine.md (smaller spheres, the same dimensionless scene). --rows adds the
rows of earlier --json files to the table and the plot (e.g. the literal scene's, whose scale
run takes hours at 10^6) without measuring them again.

For each N_s (box scaled to keep the paper's Q_v = 0.2 and radius) and rank count, in this one
invocation: the baseline (bench/baseline.in: pair_style zero + fix nve/sphere, same atoms,
skin and steps), the engine's first --steps steps (impacts densest), and for N_s <= --late-max
a late window: the engine's steps --late .. --late + --steps against the baseline run for
--steps steps from the state the engine reached there, both in one process (bench/late.in):
the spheres have slowed down by then and LAMMPS reneighbors less often than at the start.
Every time is the fastest of 3 runs for N_s <= 10^5 (one run at 10^6; --rep R: R runs).
--other CHECKOUT runs that checkout's engine too (its inputs and package), alternating with
this one's in the same invocation, for every scene. Printed per
row: microseconds per step, the ratios engine/baseline, impacts per second in the early window,
peak memory per sphere (largest process's peak RSS x ranks / N_s, from wait4), and the
np 1 -> np 2 speed-up. Loop times come from the LAMMPS log, so start-up is excluded.
"""
import argparse
import json
import sys
import tempfile
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from engine import ROOT, loop_time  # noqa: E402


def measure(n, nranks, steps, late, do_late, other=None, rep=None):
    """The literal scene at N_s = n on nranks ranks: baseline and engine, early (the first
    `steps` steps) and, with do_late, the late window (bench/late.in), each figure the fastest
    of `rep` alternating runs (default 3 up to 10^5, else 1). With `other` (the root of another
    checkout) its engine runs too, alternating with the others: other_early_us, other_late_us."""
    L = 2e-3 * (n / 1000) ** (1 / 3)
    common = dict(Ns=n, L=L, thermo_every=10 ** 9, Tmax=1e9)
    with tempfile.TemporaryDirectory() as d:
        loop_time(ROOT / "inputs/agglom.in", 1, dict(common, Ns=1000, L=2e-3, steps=5), d)  # warm cache
        if other:
            loop_time(Path(other) / "inputs/agglom.in", 1, dict(common, Ns=1000, L=2e-3, steps=5),
                      d, root=other)
        # every figure is the fastest of `rep` runs, baseline and engine alternating: run-to-run
        # noise on this VM reached 1.7x for one run (a 10^4 baseline of 1016 against 581 us)
        rep = rep or (3 if n <= 100000 else 1)
        base, early, oth = [], [], []
        for _ in range(rep):
            base.append(loop_time(ROOT / "bench/baseline.in", nranks, dict(common, steps=steps), d, True))
            early.append(loop_time(ROOT / "inputs/agglom.in", nranks, dict(common, steps=steps), d, True))
            if other:
                oth.append(loop_time(Path(other) / "inputs/agglom.in", nranks,
                                     dict(common, steps=steps), d, root=other))
        tb, sb = min(b[0] for b in base), base[0][1]
        te, se, s = min(e[0] for e in early), early[0][1], early[0][2]
        mb, me = max(b[3] for b in base), max(e[3] for e in early)
        row = dict(N_s=n, np=nranks, base_us=tb / sb * 1e6, early_us=te / se * 1e6,
                   impacts_early=s["impacts"], impacts_per_s=s["impacts"] / te,
                   mem_base_B_per_sphere=mb * nranks / n, mem_engine_B_per_sphere=me * nranks / n)
        if other:
            row.update(other=str(other), other_early_us=min(o[0] for o in oth) / se * 1e6)
        if do_late:
            # engine steps late .. late + steps, then the baseline for `steps` steps from the
            # engine's state there, in one process (bench/late.in); each the fastest of `rep`
            tl = tbl = tol = tobl = float("inf")
            for _ in range(rep):
                (a, b), (na, nb), _ = loop_time(ROOT / "bench/late.in", nranks,
                                                dict(common, steps=late, window=steps), d,
                                                run=(1, 2))
                tl, tbl = min(tl, a / na), min(tbl, b / nb)
                if other:
                    (a, b), (na, nb), _ = loop_time(ROOT / "bench/late.in", nranks,
                                                    dict(common, steps=late, window=steps), d,
                                                    run=(1, 2), root=other)
                    tol, tobl = min(tol, a / na), min(tobl, b / nb)
            row["late_us"] = tl * 1e6
            row["base_late_us"] = tbl * 1e6
            if other:
                # the other engine's late state is its own (trajectories part at round-off
                # once bonds form): plain LAMMPS from that state is its late baseline
                row["other_late_us"] = tol * 1e6
                row["other_base_late_us"] = tobl * 1e6
    row["early_ratio"] = row["early_us"] / row["base_us"]
    if "late_us" in row:
        row["late_ratio"] = row["late_us"] / row["base_late_us"]
    return row


AGGREGATING = {"qh6": dict(Qh=6), "sf022": dict(stress_factor=0.22)}


def measure_aggregating(name, n, L, steps, rep, seed=None, other=None, nranks=1):
    """One aggregating scene at N_s = n, box side L: (row) with the fastest engine and baseline
    loop times of `rep` alternating runs on nranks ranks, `steps` steps from the start. With `other`
    (the root of another checkout) its engine runs too, alternating with the others, in the
    same invocation: the same scene through that checkout's inputs/agglom.in and package."""
    common = dict(Ns=n, L=L, thermo_every=10 ** 9, Tmax=1e9, steps=steps)
    if seed is not None:
        common["seed"] = seed
    with tempfile.TemporaryDirectory() as d:
        loop_time(ROOT / "inputs/agglom.in", 1, dict(Ns=1000, L=2e-3, steps=5), d)  # warm cache
        if other:
            loop_time(Path(other) / "inputs/agglom.in", 1, dict(Ns=1000, L=2e-3, steps=5), d,
                      root=other)
        base, eng, oth = [], [], []
        for _ in range(rep):
            base.append(loop_time(ROOT / "bench/baseline.in", nranks, common, d))
            eng.append(loop_time(ROOT / "inputs/agglom.in", nranks,
                                 dict(common, **AGGREGATING[name]), d))
            if other:
                oth.append(loop_time(Path(other) / "inputs/agglom.in", nranks,
                                     dict(common, **AGGREGATING[name]), d, root=other))
    tb, te, s = min(b[0] for b in base), min(e[0] for e in eng), eng[0][2]
    row = dict(scene=name, N_s=n, L=L, np=nranks, steps=steps, seed=seed, base_s=tb, engine_s=te,
               base_us=tb / steps * 1e6, engine_us=te / steps * 1e6, ratio=te / tb,
               # the engine's own cost per sphere and step: what it adds to plain LAMMPS
               own_us_per_sphere_step=(te - tb) / (n * steps) * 1e6,
               all_base_s=[b[0] for b in base], all_engine_s=[e[0] for e in eng],
               impacts=s["impacts"], largest=s["largest_aggregates"][:1],
               bonds_broken=s["bonds_broken"], adhesions=s["adhesions"])
    for key in ("restructure_scans", "restructure_skipped", "members_visited",
                "members_touched", "smaller_parts"):
        if key in s:
            row[key] = s[key]
    if other:
        to = min(o[0] for o in oth)
        row.update(other=str(other), other_s=to, other_ratio=to / tb,
                   other_own_us_per_sphere_step=(to - tb) / (n * steps) * 1e6,
                   all_other_s=[o[0] for o in oth], other_largest=oth[0][2]["largest_aggregates"][:1])
    return row


def plot(rows, path, agg_rows=()):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, ax = plt.subplots(figsize=(8.5, 4.5) if agg_rows else (5.5, 4))
    for nranks, style in ((1, "-"), (2, "--")) if not agg_rows else ((1, "-"),):
        sel = sorted((r for r in rows if r["np"] == nranks and "scene" not in r), key=lambda r: r["N_s"])
        if not sel:
            continue
        ns = [r["N_s"] for r in sel]
        ax.loglog(ns, [r["base_us"] for r in sel], "k" + style, marker="o", label=f"baseline np {nranks}")
        ax.loglog(ns, [r["early_us"] for r in sel], "C0" + style, marker="s", label=f"engine, early, np {nranks}")
        late = [(r["N_s"], r["late_us"], r["base_late_us"]) for r in sel if "late_us" in r]
        if late:
            n_l, e_l, b_l = zip(*late)
            ax.loglog(n_l, b_l, "C7" + style, marker="v", label=f"baseline, late state, np {nranks}")
            ax.loglog(n_l, e_l, "C1" + style, marker="^", label=f"engine, late, np {nranks}")
    base_drawn = False
    for name, colour in (("qh6", "C3"), ("sf022", "C2")):
        sel = sorted((r for r in agg_rows if r["scene"] == name and r.get("np", 1) == 1),
                     key=lambda r: r["N_s"])
        if sel:
            ns = [r["N_s"] for r in sel]
            label = " ".join(f"{k} {v}" for k, v in AGGREGATING[name].items())
            if not base_drawn:  # the baseline input ignores Qh and stress_factor
                ax.loglog(ns, [r["base_us"] for r in sel], "k:", marker="x",
                          label=f"baseline, {sel[0]['steps']} steps from the start, np 1")
                base_drawn = True
            ax.loglog(ns, [r["engine_us"] for r in sel], colour + ":", marker="D",
                      label=f"engine, {label}, {sel[0]['steps']} steps, np 1")
    ax.set_xlabel("N_s (spheres)")
    ax.set_ylabel("cost per step (us)")
    if agg_rows:
        ax.legend(fontsize=8, loc="upper left", bbox_to_anchor=(1.02, 1.0))
    else:
        ax.legend(fontsize=8)
    ax.grid(True, which="both", alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=120)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--sizes", type=int, nargs="+", default=[1000, 10000, 100000, 1000000])
    ap.add_argument("--np", type=int, nargs="+", default=[1, 2])
    ap.add_argument("--steps", type=int, default=300)
    ap.add_argument("--late", type=int, default=1500)
    ap.add_argument("--late-max", type=int, default=100000, help="largest N_s given a late window")
    ap.add_argument("--json", help="write the rows here")
    ap.add_argument("--plot", help="write the log-log cost plot here (PNG)")
    ap.add_argument("--scenes", nargs="+", default=["literal", "qh6", "sf022"],
                    choices=["literal", *AGGREGATING])
    ap.add_argument("--agg-sizes", type=int, nargs="*", default=[10000, 30000, 100000])
    ap.add_argument("--agg-steps", type=int, default=1500)
    ap.add_argument("--agg-rep", type=int, default=3)
    ap.add_argument("--agg-np", type=int, nargs="+", default=[1],
                    help="rank counts of the aggregating scenes")
    ap.add_argument("--box", nargs="*", default=["30000:2.88e-3"],
                    help="N:L pairs, box side L (m) of the aggregating scene at N spheres")
    ap.add_argument("--rows", nargs="*", default=[], help="earlier --json files to plot along")
    ap.add_argument("--seed", type=int, help="the aggregating scenes' -var seed (default: the input's)")
    ap.add_argument("--other", help="root of another checkout whose engine runs too (every "
                                    "scene), alternating, in the same invocation")
    ap.add_argument("--rep", type=int, help="runs per figure of the literal scene (default 3 up "
                                            "to 10^5, else 1)")
    args = ap.parse_args(argv)
    earlier = [r for f in args.rows for r in json.loads(Path(f).read_text())]
    boxes = {int(b.split(":")[0]): float(b.split(":")[1]) for b in args.box}
    agg_rows = []
    for name in (s for s in args.scenes if s != "literal"):
        print(f"{'scene':>6} {'N_s':>8} {'np':>3} {'L':>9} {'steps':>6} {'base s':>8} {'engine s':>9} "
              f"{'ratio':>6} {'own us':>7} {'impacts':>9} {'largest':>8} {'scans':>9} "
              f"{'skipped':>9} {'visited':>11} {'touched':>9} {'smaller':>9}"
              + (f" {'other s':>8} {'ratio':>6} {'own us':>7}" if args.other else ""), flush=True)
        for n, nranks in ((n, k) for n in args.agg_sizes for k in args.agg_np):
            L = boxes.get(n, 2e-3 * (n / 1000) ** (1 / 3))
            r = measure_aggregating(name, n, L, args.agg_steps, args.agg_rep, args.seed, args.other,
                                    nranks)
            agg_rows.append(r)
            print(f"{name:>6} {n:>8} {nranks:>3} {L:>9.4g} {r['steps']:>6} {r['base_s']:>8.2f} "
                  f"{r['engine_s']:>9.2f} {r['ratio']:>6.2f} {r['own_us_per_sphere_step']:>7.3f} "
                  f"{r['impacts']:>9} {r['largest'][0] if r['largest'] else 0:>8} "
                  f"{r.get('restructure_scans', '-'):>9} {r.get('restructure_skipped', '-'):>9} "
                  f"{r.get('members_visited', '-'):>11} {r.get('members_touched', '-'):>9} "
                  f"{r.get('smaller_parts', '-'):>9}"
                  + (f" {r['other_s']:>8.2f} {r['other_ratio']:>6.2f} "
                     f"{r['other_own_us_per_sphere_step']:>7.3f}" if args.other else ""),
                  flush=True)
    for r2 in (r for r in agg_rows if r["np"] == 2):
        r1 = next((r for r in agg_rows if r["np"] == 1 and r["scene"] == r2["scene"]
                   and r["N_s"] == r2["N_s"]), None)
        if r1:
            print(f"np 1 -> 2 speed-up, {r2['scene']} at N_s = {r2['N_s']}: baseline "
                  f"{r1['base_s'] / r2['base_s']:.2f}, engine {r1['engine_s'] / r2['engine_s']:.2f}"
                  + (f", other {r1['other_s'] / r2['other_s']:.2f}" if args.other else ""))
    if "literal" not in args.scenes:
        if args.json:
            Path(args.json).write_text(json.dumps(agg_rows, indent=1))
        if args.plot:
            plot([r for r in earlier if "scene" not in r], args.plot,
                 agg_rows + [r for r in earlier if "scene" in r])
        return
    print(f"{'N_s':>8} {'np':>3} {'base us':>10} {'early us':>10} {'base late':>10} {'late us':>10} "
          f"{'early/base':>10} {'late/base':>9} {'impacts/s':>10} {'B/sphere base':>13} "
          f"{'B/sphere eng':>12}", flush=True)
    rows = []
    for n in args.sizes:
        for nranks in args.np:
            r = measure(n, nranks, args.steps, args.late, n <= args.late_max, args.other,
                        args.rep)
            rows.append(r)
            late = (f"{r['base_late_us']:>10.0f} {r['late_us']:>10.0f} " if "late_us" in r
                    else f"{'-':>10} {'-':>10} ")
            lr = f"{r['late_ratio']:>9.2f}" if "late_ratio" in r else f"{'-':>9}"
            print(f"{n:>8} {nranks:>3} {r['base_us']:>10.0f} {r['early_us']:>10.0f} {late}"
                  f"{r['early_ratio']:>10.2f} {lr} {r['impacts_per_s']:>10.3g} "
                  f"{r['mem_base_B_per_sphere']:>13.0f} {r['mem_engine_B_per_sphere']:>12.0f}"
                  + (f"  other: early {r['other_early_us']:.0f} late "
                     f"{r.get('other_late_us', float('nan')):.0f} (its base late "
                     f"{r.get('other_base_late_us', float('nan')):.0f}) us" if args.other else ""),
                  flush=True)
    for n in args.sizes:
        one = [r for r in rows if r["N_s"] == n and r["np"] == 1]
        two = [r for r in rows if r["N_s"] == n and r["np"] == 2]
        if one and two:
            print(f"np 1 -> 2 speed-up at N_s = {n}: baseline {one[0]['base_us'] / two[0]['base_us']:.2f}, "
                  f"engine early {one[0]['early_us'] / two[0]['early_us']:.2f}")
    if args.json:
        Path(args.json).write_text(json.dumps(rows + agg_rows, indent=1))
    if args.plot:
        plot(rows + [r for r in earlier if "scene" not in r], args.plot,
             agg_rows + [r for r in earlier if "scene" in r])


if __name__ == "__main__":
    main()
