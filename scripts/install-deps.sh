#!/usr/bin/env bash
# Installs what hlr's tests and scripts need and is not there yet:
#   - COLMAP, Slurm (slurm-wlm) and munge from Debian (apt-get; `apt-get update` only when something must be
#     installed),
#   - a Python virtual environment under the repo (.venv, ignored by git) with pycolmap 4.x from PyPI,
#     pytest, numpy and scikit-image (the reference SSIM).
# Idempotent: when everything is present it only checks, in about a second.
set -euo pipefail
cd "$(dirname "$0")/.."

log() { printf '[install-deps] %s\n' "$*"; }

apt_packages=()
command -v colmap >/dev/null 2>&1 || apt_packages+=(colmap)
# Slurm and munge: tests/test_batch.py starts a one-node cluster on localhost (its own config, key, socket and
# ports) to run scripts/batch.sh --slurm; the daemons are not enabled or configured system-wide by the tests.
for p in slurm-wlm munge; do
  dpkg -s "$p" >/dev/null 2>&1 || apt_packages+=("$p")
done
# Extra Debian packages a caller asks for (scripts/test.sh asks for chromium, for tests/test_report.py).
for p in ${HLR_APT_EXTRA:-}; do
  dpkg -s "$p" >/dev/null 2>&1 || apt_packages+=("$p")
done
if [ ${#apt_packages[@]} -gt 0 ]; then
  if [ "$(id -u)" != 0 ] && ! command -v sudo >/dev/null 2>&1; then
    log "need root to install: ${apt_packages[*]}"; exit 1
  fi
  SUDO=""; [ "$(id -u)" != 0 ] && SUDO=sudo
  log "installing from Debian: ${apt_packages[*]}"
  $SUDO apt-get update -qq
  DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq --no-install-recommends "${apt_packages[@]}" >/dev/null
fi
log "colmap: $(command -v colmap) ($(colmap help 2>&1 | head -n1 | sed 's/ --.*//'))"
log "slurm-wlm: $(dpkg-query -W -f '${Version}' slurm-wlm 2>/dev/null || echo missing), munge: $(dpkg-query -W -f '${Version}' munge 2>/dev/null || echo missing)"

PY=${PYTHON:-python3}
if [ ! -x .venv/bin/python ]; then
  log "creating .venv with $($PY --version)"
  if ! "$PY" -m venv .venv; then
    # Debian's own python3 ships venv separately.
    rm -rf .venv
    log "python3 -m venv failed: installing python3-venv from Debian"
    SUDO=""; [ "$(id -u)" != 0 ] && SUDO=sudo
    $SUDO apt-get update -qq
    DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq python3-venv >/dev/null
    "$PY" -m venv .venv
  fi
fi
want='pycolmap>=4,<5 pytest numpy scipy scikit-image'
if ! .venv/bin/python -c 'import pycolmap, pytest, numpy, scipy, skimage; assert int(pycolmap.__version__.split(".")[0]) == 4' 2>/dev/null; then
  log "installing into .venv: $want"
  .venv/bin/pip install -q --disable-pip-version-check $want
fi
log "pycolmap: $(.venv/bin/python -c 'import pycolmap; print(pycolmap.__version__, "cuda" if pycolmap.has_cuda else "cpu")')"
