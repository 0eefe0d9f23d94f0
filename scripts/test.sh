#!/usr/bin/env bash
# Set up (idempotent), then run the test suite: the Debian LAMMPS suite, then (only for the
# plain command, with no arguments) the pip-only path in a fresh venv made with pip alone
# (scripts/test-pip.sh, about 5 minutes; AGGLOM_SKIP_PIP=1 leaves it out). Extra arguments go
# to pytest and run the Debian suite alone; --run-slow adds the long physics and stress runs.
set -euo pipefail
here="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
"$here/scripts/setup.sh"
source "${AGGLOM_VENV:-$here/.venv}/bin/activate"
export OMPI_ALLOW_RUN_AS_ROOT=1 OMPI_ALLOW_RUN_AS_ROOT_CONFIRM=1 OMP_NUM_THREADS=1
cd "$here"
python -m pytest "$@" || exit $?
if [ $# -eq 0 ] && [ "${AGGLOM_SKIP_PIP:-0}" != 1 ]; then
  exec "$here/scripts/test-pip.sh"
fi
