"""lammps-agglom: agglomeration and refragmentation in microscale granular flows.

Public API (docs/api.md): `Simulation` runs inputs/agglom.in in this process and returns its
summary; `RunOptions` holds and checks every option (-var); `OptionError` and
`SimulationError` are what they raise, `SimulationInterrupted` (a KeyboardInterrupt) what a
run stopped by SIGINT or SIGTERM raises; `__version__`.

Modules, from the top down (each imports only the ones below it):
    cli.py, api.py     `lammps-agglom run | stats | render`; `Simulation`
    analysis/          the dump reader, run checks, geometry, contacts, AggregateAnalysis;
                       the `stats` and `render` commands (no numba, no LAMMPS)
    lammps/            the one layer that talks to LAMMPS (docs/api.md)
    scene.py, chain.py the scenes: packing and velocities (numba), the chain experiment
    engine/            the compiled engine: tables and the kernels of a time step
    aggregates.py,     the reference physics in pure numpy (public, docs/physics-core.md)
    impact.py
    material.py        `Material`, the parameters of an impact, and the Material of a run
    options.py         `RunOptions`, every option once (reads engine/params.py's choices)
    stats.py, formats.py, testing.py, launch.py
                       cluster statistics; the files a run writes; helpers of the tests
                       and benchmarks; how they start LAMMPS
Importing the package loads neither numba nor LAMMPS: `Simulation` does when it runs.
"""
import hashlib as _hashlib
import os as _os
from pathlib import Path as _Path

__version__ = "0.1.0"


def _cache_dir():
    # numba invalidates a cached kernel only when its own file changes, not when a kernel it
    # calls in another file does: key the cache on all compiled sources together.
    here = _Path(__file__).resolve().parent
    files = [here / "scene.py"] + sorted((here / "engine").glob("*.py"))
    digest = _hashlib.sha1()
    for f in files:
        digest.update(f.read_bytes())
    base = _os.environ.get("XDG_CACHE_HOME") or _os.path.join(_os.path.expanduser("~"), ".cache")
    return _os.path.join(base, "lammps-agglom", "numba-" + digest.hexdigest()[:16])


if "NUMBA_CACHE_DIR" not in _os.environ:
    _os.environ["NUMBA_CACHE_DIR"] = _cache_dir()

from .api import (Simulation, SimulationError,  # noqa: E402  (after NUMBA_CACHE_DIR is set)
                  SimulationInterrupted)
from .options import OptionError, RunOptions  # noqa: E402

__all__ = ["Simulation", "SimulationError", "SimulationInterrupted", "RunOptions",
           "OptionError"]
