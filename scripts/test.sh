#!/usr/bin/env bash
# Set up (idempotent), then run the test suite. Extra arguments go to pytest;
# --run-slow adds the long physics and stress runs.
set -euo pipefail
here="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
"$here/scripts/setup.sh"
source "${AGGLOM_VENV:-$here/.venv}/bin/activate"
export OMPI_ALLOW_RUN_AS_ROOT=1 OMPI_ALLOW_RUN_AS_ROOT_CONFIRM=1 OMP_NUM_THREADS=1
cd "$here"
exec python -m pytest "$@"
