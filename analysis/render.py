#!/usr/bin/env python3
"""Pictures of the aggregates in an engine dump (OVITO): `lammps-agglom render` from a checkout,
without installing the package (lammps_agglom/analysis/render.py; options: docs/analysis.md,
"Pictures").

    python analysis/render.py DUMP [--frame K | --all] -o OUT.png | OUT.gif [--top N]
"""
import os
import sys

_REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
if _REPO not in sys.path:  # run from a checkout without installing the package
    sys.path.insert(0, _REPO)

from lammps_agglom.analysis.render import main  # noqa: E402

if __name__ == "__main__":
    sys.exit(main())
