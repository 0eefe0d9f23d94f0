"""`lammps-agglom run -var NAME VALUE ...`: a run of inputs/agglom.in's scene in this process.

It takes the -vars of inputs/agglom.in (inputs/README.md) and writes the same files
(log.lammps, history.csv, summary.json, dumps, restarts) in the current directory, through
`Simulation` (lammps_agglom/api.py). Under `mpiexec -n K` every rank runs it. The LAMMPS it
finds decides how the engine is called back (lammps/backend.py): fix python/move where LAMMPS
has the PYTHON package (Debian's 2021, a cluster build), fix external where it has not (the
PyPI wheel); `--callback` chooses one.
"""
from __future__ import annotations

import argparse
import sys

from .options import CALLBACKS


def parse(argv):
    p = argparse.ArgumentParser(
        prog="lammps-agglom",
        description="Agglomeration and refragmentation of rigid sphere aggregates (LAMMPS).")
    sub = p.add_subparsers(dest="command", required=True)
    run = sub.add_parser("run", help="run the scene of inputs/agglom.in (-var NAME VALUE ...)",
                         description="Run the scene of inputs/agglom.in; every -var is "
                         "explained in inputs/README.md.")
    run.add_argument("-var", "-v", nargs=2, action="append", default=[],
                     metavar=("NAME", "VALUE"), help="an inputs/agglom.in variable")
    run.add_argument("--callback", choices=CALLBACKS, default="auto",
                     help="python: fix python/move (needs LAMMPS's PYTHON package); external: "
                     "fix external; auto (default): python where PYTHON exists, else external")
    return p.parse_args(argv)


def _rank():
    try:
        from mpi4py import MPI
    except ImportError:
        return 0
    return MPI.COMM_WORLD.Get_rank()


def main(argv=None):
    """The exit status: 0, or 1 after one ERROR line."""
    args = parse(sys.argv[1:] if argv is None else argv)
    from .lammps.external import preload_mpi
    preload_mpi()  # before mpi4py and lammps load (the PyPI wheel's MPICH)
    from .api import Simulation, SimulationError, SimulationInterrupted
    from .options import OptionError, repeated_message
    try:
        values = {}
        for name, value in args.var:
            values.setdefault(name, []).append(value)
        again = next((n for n, v in values.items() if len(v) > 1), None)
        if again is not None:
            raise OptionError(repeated_message(again, values[again]))
        sim = Simulation(callback=args.callback, **{n: v[0] for n, v in values.items()})
    except OptionError as exc:
        if _rank() == 0:
            print(f"ERROR: {exc}", flush=True)
        return 1
    try:
        sim.run()
    except SimulationInterrupted as exc:
        return exc.status  # its line is printed, its files written
    except SimulationError as exc:
        if exc.before_lammps and _rank() == 0:
            print(f"ERROR: {exc}", flush=True)
        return 1  # else LAMMPS's rank 0 has printed the ERROR line
    return 0


if __name__ == "__main__":
    sys.exit(main())
