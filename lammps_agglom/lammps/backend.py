"""Which LAMMPS callback mechanism drives the engine: the one place that decides.

- `python`: the PYTHON package's `fix python/move` (free flight) and `fix python/invoke`
  (contacts), wired by inputs/agglom.in (chain_impact.in for the chain scene).
- `external`: `fix external pf/callback`, for LAMMPS builds without PYTHON such as the PyPI
  wheel. Without the `python` command no input file can hand LAMMPS a Python callback, so
  lammps/external.py issues inputs/agglom.in's commands from Python instead.
Simulation and the command line ask `choose()`, then run `input_file()` (python) or
lammps/external.py (external).
"""
from __future__ import annotations

from pathlib import Path

from ..options import CALLBACKS

# the input files, installed with the package (inputs/ at the top of a checkout holds the same
# files: tests/lammps/test_wiring.py)
INPUTS = Path(__file__).resolve().parents[1] / "inputs"
PYTHON = "python"      # fix python/move + fix python/invoke (LAMMPS with the PYTHON package)
EXTERNAL = "external"  # fix external pf/callback (lammps/external.py; LAMMPS 7Feb2024 or later)
CHOICES = CALLBACKS  # auto, PYTHON, EXTERNAL


def choose(lmp, callback="auto"):
    """The backend for this LAMMPS instance (`callback`: auto, python or external), or a
    RuntimeError naming what is missing."""
    if callback not in CHOICES:
        raise RuntimeError(f"callback {callback!r} is invalid: it must be {', '.join(CHOICES)}")
    python = "PYTHON" in getattr(lmp, "installed_packages", ())  # has_package() is newer than 2021
    external = hasattr(lmp, "set_internal_variable") and lmp.has_style("fix", "external")
    if callback == PYTHON or (callback == "auto" and python):
        if python:
            return PYTHON
        raise RuntimeError(f"--callback python needs LAMMPS's PYTHON package, which this LAMMPS "
                           f"({lmp.version()}) lacks; use --callback external or auto")
    if external:
        return EXTERNAL
    if callback == EXTERNAL:
        raise RuntimeError(f"--callback external needs fix external and set_internal_variable "
                           f"(LAMMPS 7Feb2024 or later); this LAMMPS is {lmp.version()}: use "
                           "--callback python")
    raise RuntimeError(f"this LAMMPS ({lmp.version()}) has neither the PYTHON package nor "
                       "fix external with set_internal_variable (7Feb2024 or later): "
                       "pip install lammps, or build LAMMPS with -D PKG_PYTHON=on")


def input_file(backend, scene="volume"):
    """The input file that wires `backend` for `scene` (volume: agglom.in, chain:
    chain_impact.in)."""
    if backend != PYTHON:
        raise ValueError(f"backend {backend!r} has no input file (lammps/external.py)")
    return INPUTS / ("chain_impact.in" if scene == "chain" else "agglom.in")
