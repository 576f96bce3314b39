#!/usr/bin/env bash
# The README's first command: build, make a synthetic face workspace, run the stage on it, print the scores.
#   ./scripts/demo.sh [OUT_DIR]      (default: demo-out/ in the repo, ignored by git)
# Environment: DEMO_SEED (1), DEMO_LIGHT (warm), DEMO_VIEWS (12), DEMO_WIDTH (600), DEMO_HEIGHT (800).
set -euo pipefail
cd "$(dirname "$0")/.."
out=${1:-demo-out}
seed=${DEMO_SEED:-1}
light=${DEMO_LIGHT:-warm}

echo "[demo] building hlr (release)"
cargo build --release --locked -p hlr-stage
hlr=${CARGO_TARGET_DIR:-target}/release/hlr

rm -rf "$out"
mkdir -p "$out"
echo "[demo] hlr synth: a synthetic studio capture of a face with ground truth -> $out/workspace"
"$hlr" synth --out "$out/workspace" --seed "$seed" --light-color "$light" \
  --views "${DEMO_VIEWS:-12}" --width "${DEMO_WIDTH:-600}" --height "${DEMO_HEIGHT:-800}"
"$hlr" inspect --workspace "$out/workspace"

echo "[demo] hlr run: highlight removal -> $out/clean"
"$hlr" run --workspace "$out/workspace" --out "$out/clean"

echo
echo "[demo] scores of the input images (doing nothing) against the ground-truth diffuse:"
"$hlr" eval --pred "$out/workspace/images" --gt "$out/workspace/ground_truth"
echo
echo "[demo] scores of hlr's highlight-free images:"
"$hlr" eval --pred "$out/clean" --gt "$out/workspace/ground_truth"
echo
echo "[demo] the cleaned COLMAP workspace is $out/clean (images/, sparse/0, database.db); details in $out/clean/hlr/"
echo "[demo] report: $out/clean/hlr/report.html"
