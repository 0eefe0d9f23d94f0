#!/usr/bin/env bash
# Set up (idempotent), then run the default scene: lmp -in inputs/agglom.in in runs/default/.
# Extra arguments go to lmp, e.g. scripts/run.sh -var Qo 6 -var dump_every 100
# AGGLOM_NP=2 runs it under mpirun with that many ranks.
set -euo pipefail
here="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
ranks="${AGGLOM_NP:-1}"
if ! [[ "$ranks" =~ ^[1-9][0-9]*$ ]]; then  # before any set-up: a typo must not run serially
  echo "ERROR: AGGLOM_NP=$ranks is invalid: it must be an integer >= 1 (the MPI ranks of the run); e.g. AGGLOM_NP=2 ./scripts/run.sh" >&2
  exit 2
fi
"$here/scripts/setup.sh"
source "${AGGLOM_VENV:-$here/.venv}/bin/activate"
export OMPI_ALLOW_RUN_AS_ROOT=1 OMPI_ALLOW_RUN_AS_ROOT_CONFIRM=1 OMP_NUM_THREADS=1
out="${AGGLOM_RUN_DIR:-$here/runs/default}"
mkdir -p "$out" && cd "$out"

# An earlier run's outputs must not sit beside this run's (its dump.agglom, of another scene,
# would be taken for this run's): move them into previous/<that run's time>/ first. Outputs
# are the default names, the plain file names given by -var summary/history/dump_file and
# -log, and restart files. A resume continues the earlier run's files, so they stay.
names=(log.lammps history.csv summary.json dump.agglom dump.agglom.json)
resume=0
args=("$@")
for ((k = 0; k < ${#args[@]}; k++)); do
  case "${args[k]}" in
    -var|-v)
      case "${args[k + 1]:-}" in
        resume) resume=1 ;;
        summary|history) names+=("${args[k + 2]:-}") ;;
        dump_file) names+=("${args[k + 2]:-}" "${args[k + 2]:-}.json") ;;
      esac ;;
    -log|-l) names+=("${args[k + 1]:-}") ;;
  esac
done
if [ "$resume" = 0 ]; then
  found=()
  for f in "${names[@]}" restart.agglom.*; do
    case "$f" in */*|"") continue ;; esac  # only files of this folder
    if [ -f "$f" ] && [[ " ${found[*]:-} " != *" $f "* ]]; then found+=("$f"); fi
  done
  if [ "${#found[@]}" -gt 0 ]; then
    newest="$(ls -t "${found[@]}" | head -n 1)"
    dest="previous/$(date -r "$newest" +%Y%m%d-%H%M%S)"
    while [ -e "$dest" ]; do dest="$dest+"; done
    mkdir -p "$dest" && mv -- "${found[@]}" "$dest/"
    echo "run.sh: moved the earlier run's outputs (${found[*]}) to $out/$dest/"
  fi
fi
if [ "$ranks" -gt 1 ]; then
  exec mpirun -np "$ranks" --oversubscribe lmp -in "$here/inputs/agglom.in" "$@"
fi
exec lmp -in "$here/inputs/agglom.in" "$@"
