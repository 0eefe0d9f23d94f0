#!/usr/bin/env bash
# Every run, table and figure of docs/RESULTS.md, from a fresh clone (resumable: finished
# runs are skipped). About 15 min on 2 cores. Runs go to runs/ (git-ignored).
set -euo pipefail
here="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
"$here/scripts/setup.sh" >/dev/null
source "${AGGLOM_VENV:-$here/.venv}/bin/activate"
export OMPI_ALLOW_RUN_AS_ROOT=1 OMPI_ALLOW_RUN_AS_ROOT_CONFIRM=1 OMP_NUM_THREADS=1
cd "$here"
S="python bench/sweep.py"
READINGS="bonds-all restructure-step stress-dt-step area-one contacts-prestep paper-solver
          paper-solver-factor-0.5 paper-solver-factor-0.25 factor-1 factor-0.5
          factor-0.25 factor-0.22 factor-0.2 factor-0.1 dtstep-factor-4 dtstep-factor-8
          dtstep-factor-16 dtstep-factor-32"
# 1. sweeps (N_s = 1000, seeds 1-3, T <= 40)
$S run --figure 3 4 qh --seeds 3 --reading literal
for r in $READINGS; do $S run --figure 3 4 --seeds 3 --reading "$r"; done
# seeds 4-6 for Figure 3 near the best factor (is the Q_o = 4 threshold robust?)
for r in factor-0.25 factor-0.22 factor-0.2; do $S run --figure 3 --seeds 6 --reading "$r"; done
# 2. tables and plots (3 seeds unless said)
mkdir -p docs/results
$S table --figure 3 4 qh --seeds 3 --reading literal > docs/results/literal.md
$S table --figure 3 4 --seeds 3 --reading-list $READINGS > docs/results/readings.md
$S summary --figure 3 4 --seeds 3 --reading-list literal $READINGS > docs/results/summary.md
$S table --figure 3 --seeds 6 --reading-list factor-0.25 factor-0.22 factor-0.2 > docs/results/threshold_6seeds.md
for r in literal factor-0.22 paper-solver-factor-0.25 stress-dt-step restructure-step contacts-prestep; do
  $S plot --figure 3 4 --seeds 3 --reading "$r" --png-dir docs/img/sweeps
done
$S plot --figure qh --seeds 3 --reading literal --png-dir docs/img/sweeps
# 3. accuracy against cost
python bench/accuracy.py scene --seeds 4 --Tmax 20 > /dev/null
python bench/accuracy.py time --repeat 2
python bench/accuracy.py scene-table --seeds 4 --Tmax 20 > docs/results/accuracy_scene.md
python bench/accuracy.py impact --impacts 300 > docs/results/accuracy_impact.md
python bench/accuracy.py plot --png-dir docs/img
