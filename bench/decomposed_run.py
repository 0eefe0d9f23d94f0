"""The decomposed run (AGGLOM_DECOMPOSED=1: each rank holds only its own tables) against the
replicated run, on the same scene, in one invocation: LAMMPS's loop time of the replicated
run at np 1 and np 2 and of the decomposed run at np 2, alternating, the fastest of --rep
each, and their ratios; and whether the three histories are the same byte for byte (exits 1
if they differ).

    python bench/decomposed_run.py [--size 10000] [--steps 600] [--rep 2]
                                   [--var NAME VALUE ...] [--json FILE]

The box keeps the literal scene's Q_v = 0.2 at the paper's radius (L = 2e-3 (N_s/1000)^(1/3) m).
Loop times come from the LAMMPS log, so start-up is excluded.
"""
import argparse
import hashlib
import json
import os
import sys
import tempfile
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from engine import ROOT, loop_time  # noqa: E402

sys.path.insert(0, str(ROOT))
from lammps_agglom.engine.decomposed import DECOMPOSED_RUN_ENV  # noqa: E402

MODES = (("replicated, np 1", 1, False), ("replicated, np 2", 2, False),
         ("decomposed, np 2", 2, True))


def one_run(nranks, decomposed, variables, cwd):
    """(loop seconds, md5 of history.csv, the summary) of one run in a fresh folder cwd."""
    saved = os.environ.get(DECOMPOSED_RUN_ENV)
    os.environ[DECOMPOSED_RUN_ENV] = "1" if decomposed else "0"
    try:
        sec, _, summary = loop_time(ROOT / "inputs/agglom.in", nranks, variables, cwd)
    finally:
        if saved is None:
            os.environ.pop(DECOMPOSED_RUN_ENV)
        else:
            os.environ[DECOMPOSED_RUN_ENV] = saved
    digest = hashlib.md5(Path(cwd, "history.csv").read_bytes()).hexdigest()
    return sec, digest, summary


def scene_parser(doc, size, steps):
    """The options of the decomposed benchmarks' scene: --size, --steps, --var NAME VALUE
    (repeatable), --json FILE."""
    ap = argparse.ArgumentParser(description=doc.splitlines()[0])
    ap.add_argument("--size", type=int, default=size)
    ap.add_argument("--steps", type=int, default=steps)
    ap.add_argument("--var", nargs=2, action="append", default=[], metavar=("NAME", "VALUE"))
    ap.add_argument("--json")
    return ap


def scene_variables(a):
    """The -var values of the scene scene_parser's options `a` name: the literal scene's Q_v
    at the paper's radius, no time limit, no thermo output but the last."""
    n = a.size
    return dict(Ns=n, L=2e-3 * (n / 1000) ** (1 / 3), steps=a.steps, Tmax=1e9,
                thermo_every=10 ** 9, **{k: v for k, v in a.var})


def main(argv=None):
    ap = scene_parser(__doc__, 10000, 600)
    ap.add_argument("--rep", type=int, default=2)
    a = ap.parse_args(argv)
    n = a.size
    variables = scene_variables(a)
    best = {m[0]: float("inf") for m in MODES}
    digests, figures = set(), None
    with tempfile.TemporaryDirectory() as tmp:
        for r in range(a.rep):
            for name, nranks, decomposed in MODES:
                cwd = Path(tmp, f"{r}-{nranks}-{int(decomposed)}")
                cwd.mkdir()
                sec, digest, summary = one_run(nranks, decomposed, variables, cwd)
                best[name] = min(best[name], sec)
                digests.add(digest)
                if decomposed:
                    figures = summary.get("decomposed")
    base = best[MODES[0][0]]
    print(f"N_s = {n}, {a.steps} steps, {' '.join(f'-var {k} {v}' for k, v in a.var)}")
    for name, _, _ in MODES:
        print(f"  {name:18s} {best[name]:9.3f} s   {best[name] / base:6.2f} x replicated np 1")
    identical = len(digests) == 1
    print(f"  histories identical: {identical}")
    if figures:
        print(f"  decomposed (rank 0): rows max {figures['rows_max']} of {n}, tries "
              f"{figures['tries']} for {figures['resolved_steps']} steps resolved, packed "
              f"{figures['packed_bytes'] / 1e6:.1f} MB, printed totals gathered "
              f"{figures['printed_totals_gathered']} times")
    if a.json:
        Path(a.json).write_text(json.dumps(dict(size=n, steps=a.steps, vars=dict(a.var),
                                                seconds=best, identical=identical,
                                                decomposed=figures), indent=1))
    return 0 if identical else 1


if __name__ == "__main__":
    sys.exit(main())
