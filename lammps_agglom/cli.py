"""`lammps-agglom run -var NAME VALUE ...`: the run of inputs/agglom.in, in this process.

It takes inputs/agglom.in's -vars and writes the same files (log.lammps, history.csv,
summary.json, dumps, restarts) in the current directory. Under `mpiexec -n K` every rank
runs it. The LAMMPS it finds decides how the engine is called back:
  - with the PYTHON package (Debian's LAMMPS 2021, a cluster build): inputs/agglom.in itself,
    through fix python/move and fix python/invoke;
  - without it (the PyPI `lammps` wheel): the same commands issued from Python, through
    fix external (lammps_agglom.lammps.external).
"""
from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

INPUT = Path(__file__).resolve().parent.parent / "inputs" / "agglom.in"
BACKENDS = ("auto", "python", "external")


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
    run.add_argument("-log", default="log.lammps", help="LAMMPS log file (default log.lammps)")
    run.add_argument("-screen", default=None, help="LAMMPS screen output to this file "
                     "('none' for none; default: the terminal)")
    run.add_argument("--callback", choices=BACKENDS, default="auto",
                     help="python: fix python/move (needs LAMMPS's PYTHON package); external: "
                     "fix external; auto (default): python where PYTHON exists, else external")
    return p.parse_args(argv)


def _comm():
    try:
        from mpi4py import MPI
    except ImportError:
        return None  # serial: LAMMPS initialises MPI itself
    return MPI.COMM_WORLD


def main(argv=None):
    args = parse(sys.argv[1:] if argv is None else argv)
    from .lammps.external import preload_mpi
    preload_mpi()
    comm = _comm()
    try:
        from lammps import lammps
    except ImportError as exc:
        print(f"ERROR: the LAMMPS Python module cannot be imported ({exc}); install it with "
              "'pip install lammps mpich' or your LAMMPS build's python module", flush=True)
        return 1
    cmdargs = ["-log", args.log]
    if args.screen is not None:
        cmdargs += ["-screen", args.screen]
    for name, value in args.var:
        cmdargs += ["-var", name, value]
    lmp = lammps(cmdargs=cmdargs, comm=comm) if comm is not None else lammps(cmdargs=cmdargs)
    python = "PYTHON" in lmp.installed_packages  # has_package() is newer than 2021
    how = args.callback if args.callback != "auto" else ("python" if python else "external")
    if how == "python" and not python:
        _error(lmp, "--callback python needs LAMMPS's PYTHON package, which this LAMMPS "
                    f"({lmp.version()}) lacks; use --callback external or auto")
        return 1
    if how == "python":
        if not INPUT.is_file():
            _error(lmp, f"{INPUT} not found: --callback python runs inputs/agglom.in of a "
                        "source checkout (pip install -e .); use --callback external")
            return 1
        lmp.file(str(INPUT))
        status = 0
    else:
        from .lammps.external import ExternalRun
        status = ExternalRun(lmp).run()
    lmp.close()
    return status


def _error(lmp, text):
    if lmp.extract_setting("world_rank") == 0:
        print(f"ERROR: {text}", flush=True)
    lmp.close()


if __name__ == "__main__":
    sys.exit(main())
