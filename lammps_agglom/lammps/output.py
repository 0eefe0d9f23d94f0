"""What a run reports: the observables (thermo columns, history rows), history.csv, the
dump's scene sidecar DUMP.json and the summary JSON."""
from __future__ import annotations

import json
import time

import numpy as np

from ..engine.flight import totals
from ..engine.state import ADHESIONS, BONDS_BROKEN, IMPACTS, REBOUNDS
from ..formats import HISTORY_COLUMNS
from ..stats import aggregate_fractions, aggregate_stats


def observables(run, step):
    """Live observables of the run, cached per step: T, Q_a, Q_b, aggregates, KE ratio..."""
    t = run.tables
    cache = run.obs
    if cache and cache["step"] == step and cache["impacts"] == t.count[IMPACTS]:
        return cache
    Q_a, Q_b, n_agg = aggregate_fractions(sizes=t.size)  # the engine keeps the sizes
    c = t.count
    d = run.scene.derived
    obs = dict(step=step, T=step * run.dt * d["V_o"] / d["d_o"], Q_a=Q_a,
               Q_b=Q_b, aggregates=n_agg,
               ke_ratio=run.ke / run.ke0 if run.ke0 else 1.0, impacts=int(c[IMPACTS]),
               adhesions=int(c[ADHESIONS]), rebounds=int(c[REBOUNDS]),
               bonds_broken=int(c[BONDS_BROKEN]))
    run.obs = obs
    return obs


def start_history(run):
    """Rank 0: history.csv with its header (a new run; a resume rewrites it instead)."""
    if run.rank == 0:
        with open(run.opts.history, "w") as fh:
            fh.write(",".join(HISTORY_COLUMNS) + "\n")


def history_row(run, step):
    if run.rank != 0:
        return
    o = observables(run, step)
    if run.last_hist == step:
        return
    run.last_hist = step
    with open(run.opts.history, "a") as fh:
        # float(): numpy 2 writes repr(np.float64(x)) as "np.float64(x)"
        fh.write(",".join(repr(float(o[k])) if isinstance(o[k], float) else str(o[k])
                          for k in HISTORY_COLUMNS) + "\n")


def write_meta(run):
    """Rank 0, with a dump: DUMP.json, the scene the analysis needs to read the dump."""
    opts, scene = run.opts, run.scene
    if run.rank != 0 or opts.dump_every <= 0:
        return
    d = scene.derived
    meta = dict(dt=d["dt"], V_o=d["V_o"], d_o=d["d_o"], r=d["r"], L=scene.L, N_s=scene.N_s,
                Q_o=scene.Q_o, Q_h=scene.Q_h, Q_v=scene.Q_v, mu=scene.mu, seed=scene.seed,
                dump_every=opts.dump_every)
    with open(opts.dump_file + ".json", "w") as fh:
        json.dump(meta, fh, indent=1)


def nonfinite(t):
    """Number of NaN or infinite values in the live rigid state (a stress-run check)."""
    live = t.size > 0
    return int(sum(np.count_nonzero(~np.isfinite(a[live])) for a in (t.X, t.V, t.W, t.L, t.Q)))


def summary(run, step):
    """The summary dict of the run at `step` (the keys of summary.json)."""
    opts, scene, t = run.opts, run.scene, run.tables
    P, Lt, ke, mt, _ = totals(t)
    o = observables(run, step)
    mom = float(np.linalg.norm(P - run.P0) / run.pscale) if run.pscale else 0.0
    ang = float(np.linalg.norm(Lt - t.dL_img - run.L0) / run.lscale) if run.lscale else 0.0
    out = dict(steps=int(step - run.step0), T=o["T"], impacts=o["impacts"],
               adhesions=o["adhesions"], rebounds=o["rebounds"],
               bonds_broken=o["bonds_broken"], aggregates=o["aggregates"], Q_a=o["Q_a"],
               Q_b=o["Q_b"], ke_ratio=o["ke_ratio"], momentum_drift=mom,
               angular_momentum_drift=ang, wall_seconds=run.wall_prev + time.time() - run.wall0,
               nonfinite=nonfinite(t),
               ranks=run.nranks, largest_aggregates=[int(s) for s in aggregate_stats(t.agg).sizes[:10]],
               candidate_rebuilds=run.rebuilds,
               readings=dict(opts.readings, stress_factor=opts.stress_factor,
                             bonds_tested=opts.bonds_tested,
                             restitution=opts.restitution, tol_e=opts.tol_e,
                             dt_factor=scene.dt_factor,
                             contact_skin=opts.contact_skin),
               prestep_fallbacks=run.fallbacks,
               scene=dict(Q_o=scene.Q_o, Q_h=scene.Q_h, N_s=scene.N_s,
                          Q_v=scene.Q_v, L=scene.L, mu=scene.mu,
                          seed=scene.seed, **scene.derived))
    if opts.check_energy:
        out.update(energy_checked_impacts=int(run.energy[0]), energy_rises=int(run.energy[1]),
                   max_energy_change=float(run.energy[2]))
    return out


def write_summary(run, out):
    with open(run.opts.summary, "w") as fh:
        json.dump(out, fh, indent=1)
    print(f"agglom: done in {out['steps']} steps, T = {out['T']:.4g}, KE/KE0 = "
          f"{out['ke_ratio']:.3g}, {out['impacts']} impacts, Q_a = {out['Q_a']:.4g}, "
          f"Q_b = {out['Q_b']:.4g}; summary in {run.opts.summary}", flush=True)
