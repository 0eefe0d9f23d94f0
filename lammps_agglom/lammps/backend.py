"""Which LAMMPS callback mechanism drives the engine: the one place that decides.

Today one mechanism exists: the PYTHON package's `fix python/move` (free flight) and
`fix python/invoke` (contacts), wired by inputs/agglom.in. A `fix external` backend (LAMMPS
builds without PYTHON, such as the PyPI wheel) adds a name here and an input of its own;
Simulation and the command line ask `choose()` and run `input_file()`.
"""
from __future__ import annotations

from pathlib import Path

INPUTS = Path(__file__).resolve().parents[2] / "inputs"
PYTHON = "python"  # fix python/move + fix python/invoke (LAMMPS with the PYTHON package)


def choose(lmp):
    """The backend for this LAMMPS instance, or an error naming what is missing."""
    if "PYTHON" in getattr(lmp, "installed_packages", ()):
        return PYTHON
    raise RuntimeError("this LAMMPS has no PYTHON package: build LAMMPS with -D PKG_PYTHON=on "
                       "(Debian's liblammps-dev has it); the PyPI wheel has none")


def input_file(backend, scene="volume"):
    """The input file that wires `backend` for `scene` (volume: agglom.in, chain:
    chain_impact.in)."""
    if backend != PYTHON:
        raise ValueError(f"unknown backend {backend!r}")
    return INPUTS / ("chain_impact.in" if scene == "chain" else "agglom.in")
