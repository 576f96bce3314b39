#!/usr/bin/env bash
# Regenerates the tables of EVALUATION.md: builds release, then scripts/compare.py (see its doc for flags).
set -euo pipefail
cd "$(dirname "$0")/.."
cargo build --release --locked -p hlr-stage >&2
export HLR_BIN=${CARGO_TARGET_DIR:-$PWD/target}/release/hlr
[ -x .venv/bin/python ] || ./scripts/install-deps.sh >&2
exec .venv/bin/python scripts/compare.py "$@"
