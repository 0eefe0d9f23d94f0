"""A run of inputs/agglom.in resolved through working sets (lammps_agglom.engine.working)
against the same run as always, serially: the same history byte for byte, how large the sets
are, how often a try needed a body held in part, and what the step costs each way.

    python bench/working_set.py [--size 100000] [--steps 600] [--rep 2]
                                [--var NAME VALUE ...] [--json FILE]

Each run goes in a fresh process (the lammps Python module) with entry.step replaced: as
always, the step itself, timed, after the set it would hold is counted (members_of); through
working sets, the step's touching pairs (entry.touching) resolved by WorkingSet.resolve, both
timed (time.perf_counter). The runs alternate, --rep of each, and the fastest of each is
printed per window of 100 steps (medians): touching pairs, spheres held, rows written back
(WorkingSet.written), the largest aggregate, tries per step with contacts, µs of the step each
way; then the stopped tries by the event that needed a body whole (WorkingSet.stops). Exits 1
if the histories differ.
"""
import argparse
import json
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "bench"))  # callbacks.py, beside this script
from callbacks import in_child, run_input  # noqa: E402
WINDOW = 100
SECONDS = 5  # the column of a row (run's) that holds the step's seconds


def run(n, steps, variables, through):
    """One run in this process: {"rows": a row a step (pairs, spheres held, largest aggregate,
    tries, rows written back, seconds of the step), "stops": WorkingSet.stops}. through:
    resolve each step through working sets (else as always, the working set only counted)."""
    sys.path.insert(0, str(ROOT))
    from lammps_agglom.engine import entry, working
    rows = []
    real_step = entry.step
    sets = working.WorkingSet()
    none = np.zeros(0, dtype=np.int64)

    def step(tables, pairs, work, p):
        if through:
            t0 = time.perf_counter()
            contacts = entry.touching(tables, work, pairs).copy()
            held, tries, written = sets.held, sets.tries, sets.written
            res = sets.resolve(tables, contacts, work, p)
            elapsed = time.perf_counter() - t0
            row = [len(contacts), sets.held - held, 0, sets.tries - tries,
                   sets.written - written]
        else:  # the set it would hold, counted before the step, which alone is timed
            contacts = entry.touching(tables, work, pairs).copy()
            held = len(working.members_of(tables, contacts, len(contacts), sets.whole_up_to,
                                          none)[0]) if len(contacts) else 0
            t0 = time.perf_counter()
            res = real_step(tables, pairs, work, p)
            elapsed = time.perf_counter() - t0
            row = [len(contacts), held, 0, 0, 0]
        row[2] = int(tables.size.max())
        rows.append(row + [elapsed])
        return res
    entry.step = step  # fix.py calls entry.step by this name
    run_input(ROOT, n, steps, variables).close()
    return dict(rows=rows, stops=sets.stops)


def child(n, steps, variables, through, cwd):
    """run() in a fresh process in cwd (its history.csv stays there): (rows, stops)."""
    got = in_child(ROOT, "working_set", f"run({n}, {steps}, "
                   f"{list(map(tuple, variables))!r}, {through})", cwd)
    return np.array(got["rows"]), got["stops"]


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--size", type=int, default=100000)
    ap.add_argument("--steps", type=int, default=600)
    ap.add_argument("--rep", type=int, default=2, help="runs of each, alternating")
    ap.add_argument("--var", nargs=2, action="append", default=[], metavar=("NAME", "VALUE"))
    ap.add_argument("--json", help="write the windows here")
    a = ap.parse_args(argv)
    best = {}
    with tempfile.TemporaryDirectory() as tmp:
        for r in range(a.rep):
            for through in (False, True):
                cwd = Path(tmp, f"{through}-{r}")
                cwd.mkdir()
                rows, stops = child(a.size, a.steps, a.var, through, cwd)
                if through not in best or rows[:, SECONDS].sum() < best[through][:, SECONDS].sum():
                    best[through] = rows
                    if through:
                        best_stops = stops
        histories = {Path(tmp, f"{th}-{r}", "history.csv").read_bytes()
                     for th in (False, True) for r in range(a.rep)}
    same = len(histories) == 1
    print(f"N_s {a.size}, {a.var or 'literal'}: histories {'identical' if same else 'DIFFER'};"
          f" per window of {WINDOW} steps, medians (fastest of {a.rep} runs each)")
    print("steps        pairs   held   held/N  written   largest  tries/step   step us"
          "  through us")
    out = []
    plain, ws = best[False], best[True]
    for w0 in range(0, len(plain), WINDOW):
        p_, w_ = plain[w0:w0 + WINDOW], ws[w0:w0 + WINDOW]
        mp, mw = np.median(p_, axis=0), np.median(w_, axis=0)
        tries = w_[:, 3].sum() / max(1, (w_[:, 0] > 0).sum())
        out.append(dict(first=w0, pairs=mp[0], held=mw[1], written=mw[4], largest=mp[2],
                        tries=tries, step_us=mp[SECONDS] * 1e6, through_us=mw[SECONDS] * 1e6))
        print(f"{w0:5d}-{w0 + len(p_):5d} {mp[0]:8.0f} {mw[1]:6.0f} {mw[1] / a.size:8.4f} "
              f"{mw[4]:8.0f} {mp[2]:9.0f} {tries:11.3f} {mp[SECONDS] * 1e6:9.0f} "
              f"{mw[SECONDS] * 1e6:11.0f}")
    # the first step loads the kernels from numba's cache (or compiles them): left out
    print(f"steps 1-{len(plain) - 1}: {plain[1:, SECONDS].sum():.2f} s as always, "
          f"{ws[1:, SECONDS].sum():.2f} s through working sets; tries per step with contacts "
          f"{ws[1:, 3].sum() / max(1, (ws[1:, 0] > 0).sum()):.3f}; stopped tries by the "
          f"event that needed a body whole: {best_stops}")
    if a.json:
        Path(a.json).write_text(json.dumps(dict(
            size=a.size, vars=a.var, steps=a.steps, rep=a.rep, identical=same,
            seconds=plain[1:, SECONDS].sum(), through_seconds=ws[1:, SECONDS].sum(),
            stops={k: int(v) for k, v in best_stops.items()}, windows=out), indent=1))
    if not same:
        sys.exit(1)


if __name__ == "__main__":
    main()
