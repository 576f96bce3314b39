#!/usr/bin/env bash
# The README's test command: installs what is missing, builds, runs every test.
#   cargo test --workspace        (unit, property and integration tests of the Rust crates)
#   cargo doc --workspace         (the API docs build without a warning: broken intra-doc links fail)
#   pytest tests/                 (pycolmap- and COLMAP-CLI-driven integration tests)
# Long soak runs are `#[ignore]`d; run them with `cargo test --workspace -- --ignored`.
# Debian's chromium is installed too: tests/test_report.py opens the run's report.html in headless chromium (it is
# skipped, saying so, where chromium is missing).
set -euo pipefail
cd "$(dirname "$0")/.."
export HLR_APT_EXTRA="chromium ${HLR_APT_EXTRA:-}"
./scripts/install-deps.sh
echo "[test] cargo build (release binary for the integration tests)"
cargo build --release --locked -p hlr-stage
echo "[test] cargo test --workspace"
cargo test --workspace --locked
echo "[test] cargo doc --workspace --no-deps (warnings are errors)"
RUSTDOCFLAGS="-D warnings" cargo doc --workspace --no-deps --locked
echo "[test] pytest tests/"
export HLR_BIN="$PWD/target/release/hlr"
.venv/bin/python -m pytest tests/ -q
