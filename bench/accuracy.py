"""Accuracy against cost of every accuracy knob: the time step, the restitution solver, the skin.

    python bench/accuracy.py impact [--impacts 300]            # (i) two-aggregate impacts
    python bench/accuracy.py scene  [--seeds 4] [--Tmax 20]    # (ii) the paper's scene
    python bench/accuracy.py time   [--repeat 2]                # serial loop times, seed 1
    python bench/accuracy.py scene-table [--seeds 4]          # the table again (uses time.json)
    python bench/accuracy.py plot   [--png-dir docs/img]

Knobs: dt_factor (Delta t = f r / V_o) in {1/5, 1/10, 1/20, 1/40, 1/80}; the restitution
solver: the closed form ('exact') or the paper's relaxed fixed point at TOL_e in {0.1, 0.01,
1e-4}; contact_skin (LAMMPS's neighbor skin, the candidate-pair margin, in largest radii) in
{0.1, 0.3, 0.6, 1, 2}. Each knob is varied with the others at the reference (dt_factor 1/80,
exact, contact_skin 0.6).

(i) impact: random pairs of bonded aggregates (1-8 spheres each, lammps_agglom.aggregates.
random_contact_pair, mu = 0.3, Q_h = 0.5), backed off along their free flight to 3 radii apart
and stepped with the engine's own kernels (flight.advance, contacts.touching,
step.resolve_contacts) through the impact. Error against the reference dt (here 1/1280, the
impacts being cheap; 1/80 is in the table too): the fraction of impacts whose outcome differs
(aggregate membership or number of bonds broken), and for the others the largest error of
the post-impact aggregate velocities |dV|/u and angular momenta |dL|/(M u a) (both are
constant in free flight), u the impact speed scale, a the mean radius. Time: wall time of the
compiled stepping loop per impact (contact_skin does not exist at this level).
(ii) scene: inputs/agglom.in at N_s = 1000, Q_o = 4, Q_h in {0.5 (the paper's), 4
(aggregating)}, to T = Tmax, seeds 1..S. Error: |mean - mean_ref| of final Q_a, Q_b, peak Q_a
and impacts (relative), shown against the seed-to-seed standard error of the reference. Time:
the LAMMPS loop time. Runs live in runs/accuracy/ and are skipped when finished.
"""
from __future__ import annotations

import argparse
import json
import re
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

from lammps_agglom import launch

ROOT = Path(__file__).resolve().parents[1]
OUT = ROOT / "runs" / "accuracy"
REF = dict(dt_factor=1 / 80, restitution="exact", tol_e=0.1, contact_skin=0.6)
KNOBS = {
    # 1/160 (finer than the reference) shows how much of the error is chaos, not dt
    "dt_factor": [dict(dt_factor=f) for f in (1 / 5, 1 / 10, 1 / 20, 1 / 40, 1 / 80, 1 / 160)],
    "restitution": [dict(restitution="exact")] + [dict(restitution="fixed-point", tol_e=x)
                                                  for x in (0.1, 0.01, 1e-4)],
    "contact_skin": [dict(contact_skin=s) for s in (0.1, 0.3, 0.6, 1.0, 2.0)],
}


def label(cfg):
    if cfg["restitution"] == "fixed-point":
        return f"fixed-point tol_e={cfg['tol_e']:g}"
    return f"dt=r/V_o/{1 / cfg['dt_factor']:.0f} skin={cfg['contact_skin']:g}"


def configs():
    """(knob, setting, full config) for every knob setting, the reference included."""
    for knob, settings in KNOBS.items():
        for s in settings:
            yield knob, s, dict(REF, **s)


# ---------------------------------------------------------------------------- (i) impacts
def _impact_kernel():
    from numba import njit

    from lammps_agglom.engine.contacts import touching
    from lammps_agglom.engine.flight import advance
    from lammps_agglom.engine.step import resolve_contacts

    @njit
    def run(t, cand, buf, p, dt, nsteps, broken, log):
        for _ in range(nsteps):
            advance(t, dt)
            m = touching(t, cand, buf)
            if m:
                code, nimp, nlog = resolve_contacts(t, buf, m, p, broken, log, 0)
                if code != 0:
                    return code
        return 0
    return run


def impact_cases(n, seed=2026):
    """n random approaching pairs: (tables factory, speed scale u, mean radius a)."""
    from lammps_agglom import aggregates as ref
    from lammps_agglom.testing import tables_of
    from lammps_agglom.engine.flight import advance
    rng = np.random.default_rng(seed)
    cases = []
    while len(cases) < n:
        A, B, i, j = ref.random_contact_pair(rng, 20.0, mode="random")
        t = tables_of([A, B])
        a = float(np.mean(t.rad))
        u = float(np.linalg.norm(A.body.velocity - B.body.velocity)) + 1e-9
        u = max(u, float(np.max(np.linalg.norm(t.W, axis=1))) * a)
        back = 3 * a / u
        advance(t, -back)  # free flight backwards: the pair is apart and approaching
        d = np.linalg.norm(t.pos[:, None] - t.pos[None], axis=2) - (t.rad[:, None] + t.rad[None])
        other = t.agg[:, None] != t.agg[None]
        if (d[other] <= 0).any():
            continue  # rotation brought them through each other going back: skip this one
        cases.append((t, u, a, back))
    return cases


def solver_cost(n=200000, seed=5):
    """ns per restitution solve, closed form and fixed point at each TOL_e, on the same k
    values (log-uniform in [1e-4, 1], the range the scene's impacts span), in one run."""
    from numba import njit

    from lammps_agglom.engine.impacts import restitution_exact, restitution_fixed_point
    k = np.exp(np.random.default_rng(seed).uniform(np.log(1e-4), 0.0, n))

    @njit
    def exact(k):
        acc = 0.0
        for x in k:
            acc += restitution_exact(x, 0.1, 0.6)
        return acc

    @njit
    def fixed(k, tol):
        acc = 0.0
        its = 0
        for x in k:
            e, it = restitution_fixed_point(x, 0.1, 0.6, tol, 0.25, 200)
            acc += e
            its += it
        return acc, its

    exact(k[:10])
    fixed(k[:10], 0.1)
    out = {}
    for rep in range(3):
        t0 = time.perf_counter()
        exact(k)
        out["exact"] = min(out.get("exact", 1e9), (time.perf_counter() - t0) / n * 1e9)
        for tol in (0.1, 0.01, 1e-4):
            t0 = time.perf_counter()
            _, its = fixed(k, tol)
            key = f"fixed-point tol_e={tol:g}"
            out[key] = min(out.get(key, 1e9), (time.perf_counter() - t0) / n * 1e9)
            out[key + " iterations"] = its / n
    return out


def cmd_impact(args):
    from lammps_agglom.engine import params
    from lammps_agglom.engine.state import BONDS_BROKEN
    from lammps_agglom.impact import Material
    run = _impact_kernel()
    cases = impact_cases(args.impacts)
    factors = [1 / 5, 1 / 10, 1 / 20, 1 / 40, 1 / 80, 1 / 320, 1 / 1280]
    settings = [("dt_factor", dict(REF, dt_factor=f)) for f in factors] + [
        ("restitution", dict(REF, dt_factor=1 / 1280, restitution="fixed-point", tol_e=x))
        for x in (0.1, 0.01, 1e-4)]
    results = {}
    for knob, cfg in settings:
        mat = Material(restitution=cfg["restitution"], tol_e=cfg["tol_e"], sigma_u=0.5 * 400e6)
        p = params.pack_params(mat)
        finals, wall = [], 0.0
        for t0, u, a, back in cases:
            t = type(t0)(*[x.copy() for x in t0])
            n = len(t.rad)
            ii, jj = np.triu_indices(n, 1)
            cand = np.stack([ii, jj], 1).astype(np.int64)
            buf = np.zeros_like(cand)
            dt = cfg["dt_factor"] * a / u
            nsteps = int(np.ceil((back + 3 * a / u) / dt))
            dt = (back + 3 * a / u) / nsteps  # every setting ends at the same time
            args_ = (t, cand, buf, p, dt, nsteps, np.zeros(n, dtype=np.bool_),
                     np.zeros((1, 6)))
            if not wall:
                run(*args_)  # compile outside the timing
                t = type(t0)(*[x.copy() for x in t0])
                args_ = (t,) + args_[1:]
            t1 = time.perf_counter()
            code = run(*args_)
            wall += time.perf_counter() - t1
            assert code == 0
            finals.append((t.agg.copy(), int(t.count[BONDS_BROKEN]), t.V.copy(), t.L.copy(), t.M.copy(),
                           int(t.count[0]), u, a))
        results[label(cfg) if knob == "restitution" else f"dt_factor=1/{1 / cfg['dt_factor']:.0f}"] = \
            (knob, cfg, finals, wall / len(cases))
    ref_key = "dt_factor=1/1280"
    ref_finals = results[ref_key][2]
    rows = []
    for key, (knob, cfg, finals, wall) in results.items():
        mism, verr, lerr = 0, [], []
        for (agg, nb, V, L, M, nimp, u, a), (agg0, nb0, V0, L0, M0, nimp0, _, _) in zip(finals, ref_finals):
            if not np.array_equal(agg, agg0) or nb != nb0:
                mism += 1
                continue
            roots = np.unique(agg)
            verr.append(np.max(np.linalg.norm(V[roots] - V0[roots], axis=1)) / u)
            lerr.append(np.max(np.linalg.norm(L[roots] - L0[roots], axis=1) / (M0[roots] * u * a)))
        rows.append(dict(setting=key, knob=knob, outcome_mismatch=mism / len(finals),
                         v_err_mean=float(np.mean(verr)), v_err_max=float(np.max(verr)),
                         L_err_mean=float(np.mean(lerr)), us_per_impact=wall * 1e6))
    cost = solver_cost()
    OUT.mkdir(parents=True, exist_ok=True)
    (OUT / "impact.json").write_text(json.dumps(dict(impacts=len(cases), reference=ref_key,
                                                     rows=rows, solver_ns=cost), indent=1))
    print(f"(i) {len(cases)} two-aggregate impacts, reference {ref_key}, exact restitution")
    print("| setting | outcome differs | mean abs(dV)/u | max abs(dV)/u | mean abs(dL)/(M u a) | us per impact run |")
    print("|---|---|---|---|---|---|")
    for r in rows:
        print(f"| {r['setting']} | {100 * r['outcome_mismatch']:.1f} % | {r['v_err_mean']:.2e} | "
              f"{r['v_err_max']:.2e} | {r['L_err_mean']:.2e} | {r['us_per_impact']:.0f} |")
    print("\nrestitution solve alone (same k values, one run; best of 3):\n")
    print("| solver | ns per solve | ratio to exact | mean iterations |")
    print("|---|---|---|---|")
    for key in ("exact", "fixed-point tol_e=0.1", "fixed-point tol_e=0.01", "fixed-point tol_e=0.0001"):
        its = cost.get(key + " iterations", 0)
        print(f"| {key} | {cost[key]:.1f} | {cost[key] / cost['exact']:.1f} | {its:.1f} |")
    return 0


# ---------------------------------------------------------------------------- (ii) scene
SCENES = {"Qh0.5": dict(Qo=4, Qh=0.5), "Qh4": dict(Qo=4, Qh=4)}


def scene_dir(scene, cfg, seed):
    name = (f"dt{1 / cfg['dt_factor']:.0f}_{cfg['restitution']}"
            f"{'_tol%g' % cfg['tol_e'] if cfg['restitution'] == 'fixed-point' else ''}"
            f"_skin{cfg['contact_skin']:g}")
    return OUT / "scene" / scene / name / f"seed{seed}"


def _launch(d, variables):
    d.mkdir(parents=True, exist_ok=True)
    (d / "summary.json").unlink(missing_ok=True)
    cmd = launch.lmp(ROOT / "inputs/agglom.in", variables, extra=("-screen", "none"))
    return subprocess.Popen(cmd, cwd=d, env=launch.env(), stdout=subprocess.DEVNULL, stderr=subprocess.STDOUT)


def cmd_scene(args):
    jobs = []
    seen = set()
    for scene, sv in SCENES.items():
        for _, _, cfg in configs():
            for seed in range(1, args.seeds + 1):
                d = scene_dir(scene, cfg, seed)
                if d in seen or (d / "summary.json").exists():
                    continue
                seen.add(d)
                jobs.append((d, dict(sv, seed=seed, Tmax=args.Tmax, **cfg)))
    print(f"{len(jobs)} scene runs to do", flush=True)
    running = []
    while jobs or running:
        while jobs and len(running) < args.jobs:
            d, v = jobs.pop(0)
            running.append((d, _launch(d, v)))
        time.sleep(0.2)
        for item in list(running):
            if item[1].poll() is not None:
                running.remove(item)
                if item[1].returncode:
                    print(f"FAILED: {item[0]}", flush=True)
    return scene_table(args)


def cmd_time(args):
    """Serial timing pass: seed 1 of every scene config, one run at a time, best of --repeat
    LAMMPS loop times (the sweep's own runs go two at a time on shared cores)."""
    import tempfile
    res = {}
    for scene, sv in SCENES.items():
        res[scene] = {}
        for _, _, cfg in configs():
            key = scene_dir(scene, cfg, 1).parent.name
            if key in res[scene]:
                continue
            best = np.inf
            for _ in range(args.repeat):
                with tempfile.TemporaryDirectory() as tmp:
                    p = _launch(Path(tmp), dict(sv, seed=1, Tmax=args.Tmax, **cfg))
                    p.wait()
                    best = min(best, loop_seconds(Path(tmp)))
            res[scene][key] = best
            print(f"{scene} {key}: {best:.2f} s", flush=True)
    OUT.mkdir(parents=True, exist_ok=True)
    (OUT / "time.json").write_text(json.dumps(res, indent=1))
    return 0


def loop_seconds(d):
    m = re.search(r"Loop time of ([0-9.eE+-]+)", (d / "log.lammps").read_text())
    return float(m.group(1))


def scene_stats(scene, cfg, seeds):
    rows = []
    for seed in range(1, seeds + 1):
        d = scene_dir(scene, cfg, seed)
        s = json.loads((d / "summary.json").read_text())
        h = np.genfromtxt(d / "history.csv", delimiter=",", names=True)
        rows.append(dict(Q_a=s["Q_a"], Q_b=s["Q_b"], peak_Q_a=float(h["Q_a"].max()),
                         impacts=s["impacts"], loop=loop_seconds(d)))
    return {k: np.array([r[k] for r in rows]) for k in rows[0]}


def scene_table(args):
    out = {}
    serial = json.loads((OUT / "time.json").read_text()) if (OUT / "time.json").exists() else {}
    for scene in SCENES:
        ref = scene_stats(scene, REF, args.seeds)
        se = {k: ref[k].std(ddof=1) / np.sqrt(len(ref[k])) for k in ref}
        print(f"\n(ii) scene {scene} (Q_o = 4, {SCENES[scene]['Qh']=}), T <= {args.Tmax:g}, "
              f"{args.seeds} seeds; reference {label(REF)} exact. Entries: seed mean, "
              f"|mean - ref| in brackets; last row of each knob block is the reference's "
              f"standard error.")
        print("| knob | setting | final Q_a | final Q_b | peak Q_a | impacts | loop s "
              f"({'serial, seed 1, best of repeats' if serial else 'seed mean, 2 runs at once'}) |")
        print("|---|---|---|---|---|---|---|")
        rows = []
        for knob, s, cfg in configs():
            st = scene_stats(scene, cfg, args.seeds)
            key = scene_dir(scene, cfg, 1).parent.name
            if key in serial.get(scene, {}):
                st["loop"] = np.array([serial[scene][key]])
            dev = {k: abs(st[k].mean() - ref[k].mean()) for k in st}
            rows.append(dict(knob=knob, setting=label(cfg), **{k: float(st[k].mean()) for k in st},
                             **{f"err_{k}": float(dev[k]) for k in dev}))
            print(f"| {knob} | {label(cfg)} | {st['Q_a'].mean():.4f} ({dev['Q_a']:.4f}) | "
                  f"{st['Q_b'].mean():.4f} ({dev['Q_b']:.4f}) | {st['peak_Q_a'].mean():.4f} "
                  f"({dev['peak_Q_a']:.4f}) | {st['impacts'].mean():.0f} ({dev['impacts']:.0f}) | "
                  f"{st['loop'].mean():.2f} |")
        print(f"| reference standard error | | {se['Q_a']:.4f} | {se['Q_b']:.4f} | "
              f"{se['peak_Q_a']:.4f} | {se['impacts']:.0f} | |")
        out[scene] = dict(rows=rows, ref_se={k: float(v) for k, v in se.items()})
    OUT.mkdir(parents=True, exist_ok=True)
    (OUT / "scene.json").write_text(json.dumps(dict(seeds=args.seeds, Tmax=args.Tmax, scenes=out),
                                               indent=1))
    return 0


# ---------------------------------------------------------------------------- plots
def cmd_plot(args):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    Path(args.png_dir).mkdir(parents=True, exist_ok=True)
    imp = json.loads((OUT / "impact.json").read_text())
    f, ax = plt.subplots(1, 2, figsize=(11, 4))
    for knob, mk in (("dt_factor", "o-"), ("restitution", "s--")):
        rows = [r for r in imp["rows"] if r["knob"] == knob and r["setting"] != imp["reference"]]
        x = [r["us_per_impact"] for r in rows]
        ax[0].loglog(x, [max(r["v_err_mean"], 1e-17) for r in rows], mk, label=f"{knob}: mean |dV|/u")
        ax[1].semilogx(x, [100 * r["outcome_mismatch"] for r in rows], mk, label=knob)
        for r, xx in zip(rows, x):
            ax[0].annotate(r["setting"].replace("dt_factor=", "").replace("fixed-point ", ""),
                           (xx, max(r["v_err_mean"], 1e-17)), fontsize=7)
    ax[0].set_xlabel("compiled stepping time per impact run, us")
    ax[0].set_ylabel("error vs dt = r/V/1280, exact")
    ax[1].set_xlabel("compiled stepping time per impact run, us")
    ax[1].set_ylabel("outcome differs, % of impacts")
    ax[0].legend(fontsize=8)
    ax[1].legend(fontsize=8)
    ax[0].set_title(f"(i) {imp['impacts']} two-aggregate impacts")
    f.tight_layout()
    f.savefig(Path(args.png_dir, "accuracy_impact.png"), dpi=90)
    plt.close(f)
    sc = json.loads((OUT / "scene.json").read_text())
    f, axes = plt.subplots(len(sc["scenes"]), 3, figsize=(13, 3.6 * len(sc["scenes"])))
    for row, (scene, data) in zip(np.atleast_2d(axes), sc["scenes"].items()):
        for ax, key in zip(row, ("Q_b", "peak_Q_a", "impacts")):
            for knob, mk in (("dt_factor", "o-"), ("restitution", "s--"), ("contact_skin", "^:")):
                rows = [r for r in data["rows"] if r["knob"] == knob]
                ax.plot([r["loop"] for r in rows], [r[f"err_{key}"] for r in rows], mk, label=knob)
                for r in rows:
                    ax.annotate(r["setting"].replace("dt=r/V_o/", "1/").replace("fixed-point ", ""),
                                (r["loop"], r[f"err_{key}"]), fontsize=6)
            ax.axhline(data["ref_se"][key], color="k", lw=0.8, ls="--", label="ref. std. error (seeds)")
            ax.set_xscale("log")
            ax.set_xlabel("LAMMPS loop time per run, s")
            ax.set_ylabel(f"|mean - ref| of {key}")
            ax.set_title(f"(ii) {scene}: {key}", fontsize=9)
        row[0].legend(fontsize=7)
    f.tight_layout()
    f.savefig(Path(args.png_dir, "accuracy_scene.png"), dpi=90)
    plt.close(f)
    print(f"wrote {args.png_dir}/accuracy_impact.png and accuracy_scene.png")
    return 0


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = ap.add_subparsers(dest="cmd", required=True)
    p = sub.add_parser("impact")
    p.add_argument("--impacts", type=int, default=300)
    for name in ("scene", "scene-table"):
        p = sub.add_parser(name)
        p.add_argument("--seeds", type=int, default=4)
        p.add_argument("--Tmax", type=float, default=20.0)
        p.add_argument("--jobs", type=int, default=2)
    p = sub.add_parser("time")
    p.add_argument("--Tmax", type=float, default=20.0)
    p.add_argument("--repeat", type=int, default=2)
    p = sub.add_parser("plot")
    p.add_argument("--png-dir", default=str(ROOT / "docs" / "img"))
    args = ap.parse_args(argv)
    return dict(impact=cmd_impact, scene=cmd_scene, plot=cmd_plot, time=cmd_time,
                **{"scene-table": scene_table})[args.cmd](args)


if __name__ == "__main__":
    sys.exit(main())
