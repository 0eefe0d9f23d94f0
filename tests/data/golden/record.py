"""Record the outputs of scenes of scenes.txt (README.md beside this file says when that is
allowed): each named scene runs at np 1, 2 and 4 (oversubscribed), the three histories,
summaries and thermo blocks must be identical, and np 1's are written here.

    python tests/data/golden/record.py NAME [NAME ...]

Not a test: it writes the reference the tests compare with.
"""
import json
import subprocess
import sys
import tempfile
from pathlib import Path

from lammps_agglom import launch

HERE = Path(__file__).resolve().parent
ROOT = HERE.parents[2]
NOT_RESULTS = {"wall_seconds", "ranks", "memory"}  # memory: the machine's, not a result


def scenes():
    return {line.split()[0]: line.split()[1:]
            for line in (HERE / "scenes.txt").read_text().splitlines() if line.strip()}


def thermo_block(log):
    lines = log.splitlines(keepends=True)
    start = next(k for k, line in enumerate(lines) if line.startswith("Step "))
    end = next(k for k in range(start, len(lines)) if lines[k].startswith("Loop time"))
    return "".join(lines[start:end])


def run(args, np_):
    with tempfile.TemporaryDirectory() as d:
        cmd = launch.lmp(ROOT / "inputs/agglom.in", np=np_, extra=args)
        proc = subprocess.run(cmd, cwd=d, capture_output=True, text=True, env=launch.env())
        if proc.returncode:
            sys.exit(f"{' '.join(cmd)} failed:\n{proc.stdout[-2000:]}")
        summary = json.loads(Path(d, "summary.json").read_text())
        for key in NOT_RESULTS:
            summary.pop(key, None)
        return (Path(d, "history.csv").read_bytes(), summary,
                thermo_block(Path(d, "log.lammps").read_text()))


def main(names):
    known = scenes()
    for name in names:
        args = known[name]
        outs = [run(args, np_) for np_ in (1, 2, 4)]
        if not all(o == outs[0] for o in outs[1:]):
            sys.exit(f"{name}: np 1, 2 and 4 differ; nothing written")
        history, summary, thermo = outs[0]
        (HERE / f"{name}.history.csv").write_bytes(history)
        (HERE / f"{name}.summary.json").write_text(json.dumps(summary, indent=1, sort_keys=True))
        (HERE / f"{name}.thermo.txt").write_text(thermo)
        print(f"{name}: recorded (np 1, 2 and 4 identical)")


if __name__ == "__main__":
    main(sys.argv[1:])
