#!/usr/bin/env bash
# One idempotent set-up step for lammps-agglom on Debian 12 (bookworm).
#   1. Debian packages: LAMMPS 29Sep2021 with PYTHON/GRANULAR/RIGID, OpenMPI, numpy, scipy...
#   2. A venv made from Debian's /usr/bin/python3 (the interpreter `lmp` embeds), with
#      --system-site-packages so that Debian's lammps, numpy 1.x, scipy and mpi4py are seen.
#   3. MDAnalysis and numba from PyPI, and this package, editable, into that venv.
#   4. OVITO 3.17 (analysis/render.py) from PyPI, with the Vulkan loader and Mesa's software
#      Vulkan driver from Debian (OVITO's offscreen Tachyon renderer needs them, no GPU).
# Re-running it does only what is missing. Set AGGLOM_VENV to put the venv elsewhere.
set -euo pipefail
here="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
venv="${AGGLOM_VENV:-$here/.venv}"

debs=(lammps python3-lammps liblammps-dev openmpi-bin python3-numpy python3-mpi4py
      python3-scipy python3-matplotlib python3-pytest python3-venv python3-pip
      libvulkan1 mesa-vulkan-drivers)
missing=()
for p in "${debs[@]}"; do
  dpkg-query -W -f='${Status}' "$p" 2>/dev/null | grep -q "install ok installed" || missing+=("$p")
done
if [ ${#missing[@]} -gt 0 ]; then
  echo "setup: installing Debian packages: ${missing[*]}"
  sudo=""; [ "$(id -u)" -eq 0 ] || sudo="sudo"
  $sudo apt-get update -qq
  DEBIAN_FRONTEND=noninteractive $sudo apt-get install -y -qq --no-install-recommends "${missing[@]}" >/dev/null
fi

if [ ! -x "$venv/bin/python" ]; then
  echo "setup: creating venv $venv from /usr/bin/python3"
  /usr/bin/python3 -m venv --system-site-packages "$venv"
fi
py="$venv/bin/python"
stamp="$venv/.agglom-setup"
want="$(cat "$here/pyproject.toml" "$here/scripts/setup.sh" | sha1sum | cut -c1-40)"
if [ ! -f "$stamp" ] || [ "$(cat "$stamp")" != "$want" ] || ! "$py" -c "import lammps_agglom, MDAnalysis, numba, ovito" 2>/dev/null; then
  echo "setup: installing MDAnalysis, numba, ovito and lammps-agglom (editable) into $venv"
  # numpy stays below 2: Debian's compiled scipy 1.10 and lammps module need numpy 1.x.
  "$py" -m pip install -q --disable-pip-version-check "numpy>=1.26,<2" "MDAnalysis==2.11.0" "numba==0.68.1"
  # ovito declares numpy>=2, yet its compiled modules import and render on numpy 1.26
  # (tests/test_render.py); --no-deps keeps numpy 1.x, so its own dependencies are pinned here.
  "$py" -m pip install -q --disable-pip-version-check --no-deps "ovito==3.17.2" \
    "PySide6-Essentials==6.12.1" "shiboken6==6.12.1" "traits==7.3.0"
  "$py" -m pip install -q --disable-pip-version-check --no-deps --no-build-isolation -e "$here"
  echo "$want" > "$stamp"
fi
