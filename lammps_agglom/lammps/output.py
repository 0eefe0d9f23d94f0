"""What a run reports: the observables (thermo columns, history rows), history.csv, the
dump's scene sidecar DUMP.json and the summary JSON."""
from __future__ import annotations

import json
import os
import time

import numpy as np

from ..engine.flight import totals
from ..engine.state import (ADHESIONS, BONDS_BROKEN, IMPACTS, MEMBERS_TOUCHED, MEMBERS_VISITED,
                            REBOUNDS, RESTRUCTURE_SCANS, RESTRUCTURE_SKIPPED, SMALLER_PARTS)
from ..engine.tables import AUDIT_NAMES, AUDIT_ON, SKIPS
from ..formats import HISTORY_COLUMNS
from ..options import specs
from ..stats import aggregate_fractions, aggregate_stats
from .lib import say, writing

PROGRESS_ENV = "AGGLOM_PROGRESS_SECONDS"  # wall seconds between progress lines (default 10)
PROGRESS_SECONDS = 10.0


def observables(run, step):
    """Live observables of the run, cached per step: T, Q_a, Q_b, aggregates, KE ratio..."""
    t = run.engine_tables()
    cache = run.obs
    if cache and cache["step"] == step and cache["impacts"] == t.count[IMPACTS]:
        return cache
    if run.tables is not None:
        Q_a, Q_b, n_agg = aggregate_fractions(sizes=t.size)  # the engine keeps the sizes
    else:  # the decomposed run: every rank counts the bodies by size
        Q_a, Q_b, n_agg = aggregate_fractions(bodies=run.decomposed.body_sizes(),
                                              n_s=run.scene.N_s)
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
        with writing(run.opts.history, "-var history"), open(run.opts.history, "w") as fh:
            fh.write(",".join(HISTORY_COLUMNS) + "\n")


def history_row(run, step):
    if run.rank != 0:
        return
    o = observables(run, step)
    if run.last_hist == step:
        return
    run.last_hist = step
    run.max_size = max(run.max_size, largest_size(run))
    with writing(run.opts.history, "-var history"), open(run.opts.history, "a") as fh:
        # float(): numpy 2 writes repr(np.float64(x)) as "np.float64(x)"
        fh.write(",".join(repr(float(o[k])) if isinstance(o[k], float) else str(o[k])
                          for k in HISTORY_COLUMNS) + "\n")


def largest_size(run):
    """The largest aggregate's size (spheres)."""
    if run.tables is not None:
        return int(run.tables.size.max())
    return int(run.decomposed.largest_sizes(1)[0])


def scene_record(run):
    """{key: value} of every option that defines the run (RunOptions.recorded: Scene field
    names where there is one, else -var names) and the radii's range r_min, r_max (m) beside
    the mean-cube radius r, so that a polydisperse run is told from the default one."""
    opts, scene = run.opts, run.scene
    rec = {}
    for spec, key in opts.recorded():
        rec[key] = getattr(scene, spec.scene_field) if spec.scene_field else \
            getattr(opts, spec.name)
    if run.tables is not None:
        rec.update(r_min=float(run.tables.rad.min()), r_max=float(run.tables.rad.max()))
    else:  # the decomposed run keeps the range its first flight found
        rec.update(r_min=run.radius_range[0], r_max=run.radius_range[1])
    return rec


def write_meta(run):
    """Rank 0, with a dump: DUMP.json, the scene the analysis needs to read the dump."""
    opts, scene = run.opts, run.scene
    if run.rank != 0 or opts.dump_every <= 0:
        return
    d = scene.derived
    meta = dict(dt=d["dt"], V_o=d["V_o"], d_o=d["d_o"], r=d["r"], L=scene.L, N_s=scene.N_s,
                Q_o=scene.Q_o, Q_h=scene.Q_h, Q_v=scene.Q_v, mu=scene.mu, seed=scene.seed,
                dump_every=opts.dump_every)
    meta.update({k: v for k, v in scene_record(run).items() if k not in meta})
    with writing(opts.dump_file + ".json", "-var dump_file"), \
            open(opts.dump_file + ".json", "w") as fh:
        json.dump(meta, fh, indent=1)


def nonfinite(t):
    """Number of NaN or infinite values in the live rigid state (a stress-run check)."""
    live = t.size > 0
    return int(sum(np.count_nonzero(~np.isfinite(a[live])) for a in (t.X, t.V, t.W, t.L))
               + np.count_nonzero(~np.isfinite(t.Q[t.frame[t.frame >= 0]])))


def summary(run, step, final=None):
    """The summary dict of the run at `step` (the keys of summary.json). final: in a
    decomposed run, rank_driver.final's (totals, non-finite count), gathered before (rank 0)."""
    opts, scene, t = run.opts, run.scene, run.engine_tables()
    if run.near is not None:  # the near-pair list's count into t.count (contacts.NearPairs)
        run.near.flush(t)
    if run.tables is not None:
        P, Lt, ke, mt, _ = totals(t)
        bad = nonfinite(t)
        largest = aggregate_stats(t.agg).sizes[:10]
    else:
        (P, Lt, ke, mt, _), bad = final
        largest = run.decomposed.largest_sizes(10)
    o = observables(run, step)
    mom = float(np.linalg.norm(P - run.P0) / run.pscale) if run.pscale else 0.0
    ang = float(np.linalg.norm(Lt - t.dL_img - run.L0) / run.lscale) if run.lscale else 0.0
    out = dict(steps=int(step - run.step0), T=o["T"], impacts=o["impacts"],
               adhesions=o["adhesions"], rebounds=o["rebounds"],
               bonds_broken=o["bonds_broken"], aggregates=o["aggregates"], Q_a=o["Q_a"],
               Q_b=o["Q_b"], ke_ratio=o["ke_ratio"], momentum_drift=mom,
               angular_momentum_drift=ang, wall_seconds=run.wall_prev + time.time() - run.wall0,
               nonfinite=bad,
               ranks=run.nranks, largest_aggregates=[int(s) for s in largest],
               candidate_rebuilds=run.rebuilds,
               readings=dict(opts.readings, stress_factor=opts.stress_factor,
                             bonds_tested=opts.bonds_tested,
                             restitution=opts.restitution, tol_e=opts.tol_e,
                             dt_factor=scene.dt_factor,
                             contact_skin=opts.contact_skin),
               prestep_fallbacks=run.fallbacks,
               # np > 1: the steps resolved by contact islands, their sizes and messages
               islands=run.islands.as_dict(),
               # docs/model.md section 10: bodies scanned, bodies the bound ruled out, members
               restructure_scans=int(t.count[RESTRUCTURE_SCANS]),
               restructure_skipped=int(t.count[RESTRUCTURE_SKIPPED]),
               members_visited=int(t.count[MEMBERS_VISITED]),
               # docs/engine.md: what merges and splits cost against their smaller parts
               members_touched=int(t.count[MEMBERS_TOUCHED]),
               smaller_parts=int(t.count[SMALLER_PARTS]),
               # work the scene did not need, one key per engine/tables.py SKIPS row
               skipped={s.key: int(t.count[s.counter]) for s in SKIPS},
               scene=dict(Q_o=scene.Q_o, Q_h=scene.Q_h, N_s=scene.N_s,
                          Q_v=scene.Q_v, L=scene.L, mu=scene.mu,
                          seed=scene.seed, **scene.derived))
    out["scene"].update({k: v for k, v in scene_record(run).items() if k not in out["scene"]})
    if t.audit[AUDIT_ON]:
        # the bookkeeping audit (engine/audit.py): records audited, exact checks failed, the
        # largest relative deviations from the records rebuilt from their members
        out["record_audit"] = {name: float(v) for name, v in zip(AUDIT_NAMES[1:], t.audit[1:])}
    if run.decomposed is not None:
        # engine/decomposed.py: rank 0's figures of the decomposed engine, with
        # AGGLOM_CHECK_DECOMPOSED=1 run beside the replicated tables and every step checked
        # against them, with AGGLOM_DECOMPOSED=1 the run's own
        out["decomposed" if run.decomposed_run else "decomposed_check"] = \
            run.decomposed.figures()
    if opts.check_energy:
        en = run.work.energy  # the energy check's totals (engine/entry.py Work)
        out.update(energy_checked_impacts=int(en[0]), energy_rises=int(en[1]),
                   max_energy_change=float(en[2]))
    out.update(stop_record(run))
    return out


def skips_table():
    """docs/engine.md's Skips table, from engine/tables.py SKIPS: each skip, what it skips,
    why it changes no result, its key in the summary's `skipped` block (tests/lammps/
    test_skips.py checks the docs hold it; its failure message prints the table to paste)."""
    rows = ["| summary key (`skipped`) | what is skipped | why no result changes |",
            "|---|---|---|"]
    for s in SKIPS:
        assert "|" not in s.skips + s.why, s.key  # a | would end the table's cell
        rows.append(f"| `{s.key}` | {s.skips} | {s.why} |")
    return "\n".join(rows)


def write_summary(run, out):
    """The summary JSON, written whole (a temporary file, then renamed: a second signal or a
    full disk never leaves half a summary), then the screen's end lines."""
    from .restart import atomic_write
    with writing(run.opts.summary, "-var summary"):
        atomic_write(run.opts.summary, json.dumps(out, indent=1))
    for line in (interrupted_lines(run, out) if run.interrupted else end_lines(run, out)):
        say(line, run)


def stop_record(run):
    """The summary keys of how the run ended: `interrupted` (the signal, or None) and
    `memory` (this node's estimate, checks.memory_needed, and the sum of the largest resident
    sizes its ranks reached: lammps/commands.py gathers them)."""
    return dict(interrupted=run.interrupted,
                memory=dict(estimate_bytes=None if run.memory_estimate is None else
                            int(run.memory_estimate), peak_bytes=run.memory_peak))


def interrupted_lines(run, out):
    """The one line of an interrupted run."""
    return [f"agglom: {run.interrupted}: interrupted at step {run.stop_step} "
            f"(T = {out['T']:.6g}); resume with -var resume {run.restart_file} and the same "
            "-vars"]


def _shown(x):
    """A ratio for the screen: round-off below zero (-1e-16) shown as 0 (not in the files)."""
    return 0.0 if -1e-12 < x < 0 else x


def literal_paper_scene(opts):
    """Every option of the model, the §9 readings and the material at the paper's literal
    value (RunOptions' defaults), in the volume scene."""
    return opts.scene == "volume" and all(
        getattr(opts, s.name) == s.default for s in specs().values()
        if s.group in ("model", "reading", "material"))


def end_lines(run, out):
    """The screen's summary of a finished run: what was reached, the aggregates, the files;
    and, for the literal paper scene that made nothing beyond dimers, why and what to try."""
    opts = run.opts
    limit = "steps" if run.nsteps == opts.steps else "Tmax"
    why = (f"KE/KE0 <= Qk = {opts.Qk:g}" if out["steps"] + run.step0 < run.nsteps
           else f"-var {limit}")
    largest = out["largest_aggregates"][:5]
    files = [f"summary {opts.summary}", f"history {opts.history}"]
    if opts.dump_every:
        files.append(f"dump {opts.dump_file} (+ {opts.dump_file}.json)")
    if opts.restart_every:
        files.append(f"restarts {', '.join(run.committed) or 'none committed'}")
    lines = [
        f"agglom: done in {out['steps']} steps, T = {out['T']:.4g}, KE/KE0 = "
        f"{_shown(out['ke_ratio']):.3g}, {out['impacts']} impacts, Q_a = {out['Q_a']:.4g}, "
        f"Q_b = {out['Q_b']:.4g}; summary in {opts.summary}",
        f"agglom: reached T = {out['T']:.4g} (stopped by {why}); Q_a = {out['Q_a']:.4g}, "
        f"Q_b = {out['Q_b']:.4g}; {out['aggregates']} aggregates, the largest "
        f"{' '.join(str(s) for s in largest)} spheres",
        f"agglom: files in {os.getcwd()}: " + "; ".join(files)]
    biggest = max(run.max_size, largest[0] if largest else 0)
    if literal_paper_scene(opts) and biggest <= 2:
        lines.append(
            f"agglom: note: no aggregate grew past {biggest} spheres: with the literal rules "
            "(stress_factor 2) the next impact breaks the bonds of every dimer "
            "(docs/RESULTS.md sections 4-5); -var stress_factor 0.22 shows the paper's trends "
            "(Figures 3 and 4)")
    return lines


def progress(run, step, now=None):
    """Rank 0, at thermo steps: a progress line beside the thermo output once every
    AGGLOM_PROGRESS_SECONDS (10) wall seconds: elapsed wall time and an estimate of the time
    left to the step limit (the run may stop earlier, at KE/KE0 <= Qk)."""
    now = time.time() if now is None else now
    if run.rank != 0:
        return
    try:
        every = float(os.environ.get(PROGRESS_ENV, PROGRESS_SECONDS))
    except ValueError:
        every = PROGRESS_SECONDS
    if run.progress_at is None:  # the first thermo step of this process: the rate's origin
        run.progress_at = run.progress_start = (now, step)
        return
    t0, s0 = run.progress_start
    if now - run.progress_at[0] < every or step <= s0:
        return
    run.progress_at = (now, step)
    elapsed = now - run.wall0 if run.wall0 is not None else now - t0
    left = (now - t0) / (step - s0) * max(0, run.nsteps - step)
    say(f"agglom: progress step {step} of {run.nsteps} ({100 * step / run.nsteps:.1f} %), "
        f"wall {elapsed:.1f} s elapsed, about {left:.1f} s left", run)
