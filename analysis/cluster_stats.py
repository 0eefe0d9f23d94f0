#!/usr/bin/env python3
"""Aggregate statistics and plots from the engine's dump files: `lammps-agglom stats` from a
checkout, without installing the package (lammps_agglom/analysis/cluster_stats.py; options:
docs/analysis.md).

    python analysis/cluster_stats.py DUMP [DUMP ...] --csv OUT.csv --plot OUT.png
"""
import os
import sys

_REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
if _REPO not in sys.path:  # run from a checkout without installing the package
    sys.path.insert(0, _REPO)

from lammps_agglom.analysis.cluster_stats import main  # noqa: E402

if __name__ == "__main__":
    sys.exit(main())
