#!/usr/bin/env bash
# The non-editable installs (the tests marked `pip`, run here with --run-pip):
# 1. the pip-only path, as a user without root would take it: a fresh venv made with pip alone
#    (no --system-site-packages, no Debian LAMMPS), `pip install .` (LAMMPS from the PyPI
#    `lammps` wheel, MPI from the PyPI `mpich` package), then a short subset of the tests there:
#    tests/lammps/test_pip_path.py (same history and summary as Debian's lmp, np 1 and 2) and
#    the pure tests that need no lmp;
# 2. from that pytest, tests/install/test_install.py: `pip install` (not -e) into a venv that
#    sees Debian's LAMMPS and mpi4py, used from outside the checkout (about a minute more).
# Extra arguments go to pytest.
#   AGGLOM_PIP_VENV  where the venv goes (default .pipvenv; it is made anew each time)
#   PYTHON           the Python to make it from (default python3; 3.10 or newer)
set -euo pipefail
here="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
venv="${AGGLOM_PIP_VENV:-$here/.pipvenv}"
python="${PYTHON:-python3}"

start=$SECONDS
rm -rf "$venv"
"$python" -m venv "$venv"
# the versions this path was checked with (docs/lammps-versions.md); plain `pip install .`
# takes the newest
# (MDAnalysis 2.11 needs Python 3.11; 2.9 is the newest for 3.10)
log="$(mktemp)"
if ! "$venv/bin/python" -m pip install -q --disable-pip-version-check \
    "lammps==2025.7.22.4.0" "mpich==5.0.2" "mpi4py==4.1.2" "numba==0.68.1" \
    "MDAnalysis==2.11.0; python_version >= '3.11'" "MDAnalysis==2.9.0; python_version < '3.11'" \
    "pytest>=7" "$here" > "$log" 2>&1; then
  grep -v "is ignored: it is neither a file nor a directory" "$log" >&2
  echo "test-pip: pip install into $venv failed" >&2
  exit 1
fi
echo "test-pip: fresh venv $venv with pip alone in $((SECONDS - start)) s"

# run from a folder outside the checkout, so that the installed package (not ./lammps_agglom)
# is what the tests import; Debian's lmp, OpenMPI and python3-lammps stay out of sight
cd "$(mktemp -d)"
unset PYTHONPATH
export OMP_NUM_THREADS=1 PATH="$venv/bin:$PATH"
exec "$venv/bin/python" -m pytest -p no:cacheprovider -c "$here/pyproject.toml" \
  --rootdir "$here" --run-pip "$here/tests/lammps/test_pip_path.py" "$here/tests/unit/test_impact.py" \
  "$here/tests/unit/test_stats.py" "$here/tests/unit/test_aggregates.py" \
  "$here/tests/install/test_install.py" -m "not lammps and not slow" "$@"
