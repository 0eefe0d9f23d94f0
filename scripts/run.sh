#!/usr/bin/env bash
# Set up (idempotent), then run the default scene: lmp -in inputs/agglom.in in runs/default/.
# Extra arguments go to lmp, e.g. scripts/run.sh -var Qo 6 -var dump_every 100
# AGGLOM_NP=2 runs it under mpirun with that many ranks.
set -euo pipefail
here="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
"$here/scripts/setup.sh"
source "${AGGLOM_VENV:-$here/.venv}/bin/activate"
export OMPI_ALLOW_RUN_AS_ROOT=1 OMPI_ALLOW_RUN_AS_ROOT_CONFIRM=1 OMP_NUM_THREADS=1
out="${AGGLOM_RUN_DIR:-$here/runs/default}"
mkdir -p "$out" && cd "$out"
if [ "${AGGLOM_NP:-1}" -gt 1 ]; then
  exec mpirun -np "$AGGLOM_NP" --oversubscribe lmp -in "$here/inputs/agglom.in" "$@"
fi
exec lmp -in "$here/inputs/agglom.in" "$@"
