"""`lammps-agglom`: the command line, three subcommands.

    lammps-agglom run -var NAME VALUE ...     a run of inputs/agglom.in's scene in this process
    lammps-agglom stats DUMP ... --csv ...    aggregate statistics and plots (analysis/cluster_stats.py)
    lammps-agglom render DUMP -o OUT.png      pictures of the aggregates (analysis/render.py)

`run` takes the -vars of inputs/agglom.in (`lammps-agglom run --help` lists them, from
RunOptions) and writes the same files (log.lammps, history.csv, summary.json, dumps, restarts)
in the current directory, through `Simulation` (lammps_agglom/api.py). Under `mpiexec -n K`
every rank runs it. The LAMMPS it finds decides how the engine is called back
(lammps/backend.py): fix python/move where LAMMPS has the PYTHON package (Debian's 2021, a
cluster build), fix external where it has not (the PyPI wheel); `--callback` chooses one.
`stats` and `render` are lammps_agglom.analysis.cluster_stats and .render, the modules the
scripts of analysis/ run, with their options and exit statuses.
"""
from __future__ import annotations

import argparse
import sys

from .options import CALLBACKS

# the subcommands with their own parser: (module of lammps_agglom.analysis, what it does)
ANALYSIS = {"stats": ("cluster_stats", "aggregate statistics (CSV) and plots of dump files"),
            "render": ("render", "pictures of the aggregates in a dump (OVITO)")}


def parse(argv):
    from . import __version__
    from .options import help_text
    p = argparse.ArgumentParser(
        prog="lammps-agglom",
        description="Agglomeration and refragmentation of rigid sphere aggregates (LAMMPS).")
    p.add_argument("--version", action="version", version=f"lammps-agglom {__version__}")
    sub = p.add_subparsers(dest="command", required=True, metavar="{run,stats,render}")
    run = sub.add_parser("run", help="run the scene of inputs/agglom.in (-var NAME VALUE ...)",
                         description="Run the scene of inputs/agglom.in in this process; "
                         "it writes log.lammps, history.csv,\nsummary.json and, when asked, "
                         "dumps and restarts in the current directory.",
                         epilog="the -vars, by group (default, valid values, meaning):\n"
                         + help_text(),
                         formatter_class=argparse.RawDescriptionHelpFormatter)
    run.add_argument("-var", "-v", nargs=2, action="append", default=[],
                     metavar=("NAME", "VALUE"), help="an inputs/agglom.in variable (below)")
    run.add_argument("--callback", choices=CALLBACKS, default="auto",
                     help="python: fix python/move (needs LAMMPS's PYTHON package); external: "
                     "fix external; auto (default): python where PYTHON exists, else external")
    for name, (_, what) in ANALYSIS.items():
        sub.add_parser(name, help=f"{what}; lammps-agglom {name} --help", add_help=False)
    return p.parse_args(argv)


def _rank():
    try:
        from mpi4py import MPI
    except ImportError:
        return 0
    return MPI.COMM_WORLD.Get_rank()


def main(argv=None):
    """The exit status: 0, or 1 after one ERROR line (stats and render: theirs)."""
    argv = sys.argv[1:] if argv is None else list(argv)
    if argv and argv[0] in ANALYSIS:
        import importlib
        module = importlib.import_module(f".analysis.{ANALYSIS[argv[0]][0]}", __package__)
        return module.main(argv[1:], prog=f"lammps-agglom {argv[0]}")
    args = parse(argv)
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
