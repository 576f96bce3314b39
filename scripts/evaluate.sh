#!/usr/bin/env bash
# Regenerates the tables of EVALUATION.md: builds release, then scripts/evaluate.py (see its doc for flags).
#   ./scripts/evaluate.sh --ppv 4 --ablations --views-table      # Tables 1-4 on fine meshes
#   ./scripts/evaluate.sh --ppv 17                               # Tables 1-2 on Poisson-like meshes
set -euo pipefail
cd "$(dirname "$0")/.."
cargo build --release --locked -p hlr-stage >&2
export HLR_BIN=${CARGO_TARGET_DIR:-$PWD/target}/release/hlr
[ -x .venv/bin/python ] || ./scripts/install-deps.sh >&2
exec .venv/bin/python scripts/evaluate.py "$@"
