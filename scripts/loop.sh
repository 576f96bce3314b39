#!/usr/bin/env bash
# The reconstruct -> remove -> reconstruct loop around hlr, with the workspace's poses kept:
#   round 0   the original pass: feature_extractor, exhaustive_matcher, point_triangulator on the original images
#   round N   hlr run on the ORIGINAL images with round N-1's model (and mesh), then the same pass on its cleaned
#             images; where COLMAP has CUDA also image_undistorter, patch_match_stereo, stereo_fusion and
#             poisson_mesher, whose mesh the next round uses; without CUDA a mesh of the pass's sparse points
#             (hlr oriented-points, poisson_mesher), which the next round uses.
# Every round is written to L/round_N.partial and renamed to L/round_N when complete (L = W/loop, or --out); a
# rerun removes stale .partial folders, keeps the complete rounds and goes on from the last one.
set -euo pipefail
SCRIPT=loop.sh
HERE=$(cd "$(dirname "$0")" && pwd)
# shellcheck source=scripts/colmap-lib.sh
. "$HERE/colmap-lib.sh"

usage() {
  cat <<'EOF'
Usage: scripts/loop.sh --workspace W --iterations K [--mesh PATH] [--out L] [--dense auto|cuda|sparse|none]
                       [--threads N] [--hlr PATH] [-- HLR_RUN_ARGS...]

K rounds of: hlr run on W's original images with the latest model and mesh, then a second COLMAP pass on the
cleaned images with W's poses kept (feature_extractor, exhaustive_matcher, point_triangulator; with CUDA also
patch_match_stereo, stereo_fusion, poisson_mesher for a new mesh; without, poisson_mesher on the pass's
sparse points with normals from hlr oriented-points). Round 0 is the same pass on the original
images, the baseline the rounds are compared against.

  --workspace W      a COLMAP workspace with images/, a sparse model and database.db (what reconstruct.sh or
                     hlr synth writes); read, never written, except for L when L is inside W
  --iterations K     rounds of hlr run (K >= 1); a rerun with a larger K goes on from the last complete round
  --mesh PATH        the mesh for round 1 (default: W's, as hlr finds it: W/dense/meshed-poisson.ply ...)
  --out L            the loop folder (default W/loop: the one place the loop writes inside W)
  --dense MODE       auto (default): a new mesh per round, from dense stereo where COLMAP has CUDA, else from
                     the pass's sparse points; cuda: require dense stereo; sparse: the sparse mesh even with
                     CUDA; none: keep the input mesh in every round
  --threads N        threads for COLMAP and hlr (default: all cores)
  --hlr PATH         the hlr binary (default: $HLR_BIN, hlr on PATH, or this checkout's target/release/hlr)
  -- ARGS            passed to every `hlr run` (e.g. -- --max-iters 300)

Outputs, per round N in L/round_N/: clean/ (hlr run's workspace; round >= 1), database.db and sparse/ (the
second pass), dense/ (the round's new mesh: dense stereo with CUDA, else sparse-points.ply, meshed-poisson.ply
and its origin record), eval.json (hlr eval, where W/ground_truth exists), model_analyzer.txt,
stats.json, colmap.log (every command line and its output). L/table.md: registered images, points, mean track
length, mean reprojection error (model_analyzer), the mesh used and made (vertices; on an hlr synth workspace
their mean distance to W/ground_truth/mesh.ply in mm, where $PYTHON has numpy), the hlr objective and the hlr
eval scores, per round.
Needs COLMAP (`colmap` on PATH or $COLMAP), hlr, and python3 (standard library only; $PYTHON to choose one).
EOF
}

ws="" iters="" mesh="" out="" dense=auto threads="" hlr_args=()
while [ $# -gt 0 ]; do
  case $1 in
    --workspace) need_arg "$1" $#; ws=$2; shift 2 ;;
    --iterations) need_arg "$1" $#; iters=$2; shift 2 ;;
    --mesh) need_arg "$1" $#; mesh=$2; shift 2 ;;
    --out) need_arg "$1" $#; out=$2; shift 2 ;;
    --dense) need_arg "$1" $#; dense=$2; shift 2 ;;
    --threads) need_arg "$1" $#; threads=$2; shift 2 ;;
    --hlr) need_arg "$1" $#; HLR=$2; shift 2 ;;
    --) shift; hlr_args=("$@"); break ;;
    -h|--help) usage; exit 0 ;;
    *) die "unknown argument '$1' (see --help)" ;;
  esac
done
[ -n "$ws" ] || die "--workspace W is required (see --help)"
[ -n "$iters" ] || die "--iterations K is required (see --help)"
[[ $iters =~ ^[1-9][0-9]*$ ]] || die "--iterations $iters: expected a whole number >= 1"
[ -d "$ws" ] || die "--workspace $ws: no such folder"
case $dense in auto|cuda|sparse|none) ;; *) die "--dense $dense: expected auto, cuda, sparse or none" ;; esac
[ -z "$threads" ] || [[ $threads =~ ^[1-9][0-9]*$ ]] || die "--threads $threads: expected a positive whole number"
if [ -n "$mesh" ]; then
  [ -f "$mesh" ] || die "--mesh $mesh: no such file"
  mesh=$(cd "$(dirname "$mesh")" && pwd)/$(basename "$mesh")
fi
PY=${PYTHON:-python3}
command -v "$PY" >/dev/null 2>&1 || die "python3 not found (set PYTHON=/path/to/python3)"
find_hlr
ws=$(cd "$ws" && pwd)
loop=${out:-$ws/loop}
mkdir -p "$loop"
loop=$(cd "$loop" && pwd)
json_get() { "$PY" "$HERE/hlr_loop.py" get "$1" "$2"; }

# One loop at a time per loop folder: flock(1) on L/.lock, the kernel's lock, held by this script and every
# command it starts (they inherit it) and released when the last of them ends, a SIGKILL included; the holder
# writes its pid and start time in it, and a second loop on L stops at once naming them. Each round's hlr run
# takes its own lock too (round_N.partial/clean.lock), as every hlr run does.
command -v flock >/dev/null 2>&1 || die "flock (util-linux) not found: loop.sh needs it to keep a second loop off $loop"
exec 9<>"$loop/.lock"
if ! flock -n 9; then
  holder=""
  for _ in 1 2 3 4 5; do
    holder=$(head -n 1 "$loop/.lock" 2>/dev/null || true)
    [ -n "$holder" ] && break
    sleep 0.05
  done
  die "another loop.sh is running on $loop (${holder:-it has not yet written its pid}; lock file $loop/.lock): wait for it to end, or stop it"
fi
: >"$loop/.lock"
printf 'loop.sh, pid %s, started %s\n' "$$" "$(date -u +%Y-%m-%dT%H:%M:%SZ)" >&9
LOG=$loop/loop.log

# --- what W holds, as hlr reads it ---------------------------------------------------------------------
inspect_args=(); [ -n "$mesh" ] && inspect_args=(--mesh "$mesh")
step -o "$loop/inspect.json" "hlr inspect" "$HLR" inspect --workspace "$ws" "${inspect_args[@]}" --json --quiet
# A database in the 3.10+ schema (COLMAP 3.10 and later, 4.x, pycolmap 4.x) is one COLMAP 3.8-3.9 cannot read: it
# dies inside database_cleaner with "SQL logic error". Stop here, before any COLMAP step, naming both versions
# (read with sed, not python, so that the refusal comes at once).
db_schema=$(sed -n 's/^ *"schema": "\([^"]*\)".*/\1/p' "$loop/inspect.json" | head -n 1)
if [ -n "$db_schema" ] && [ "$db_schema" != 3.8 ]; then
  command -v "$COLMAP" >/dev/null 2>&1 || die "COLMAP not found ('$COLMAP' is not on PATH; install it or set COLMAP=/path/to/colmap)"
  colmap_ver=$(colmap_version)
  if [[ $colmap_ver =~ ^COLMAP\ 3\.([0-9]+) ]] && [ "${BASH_REMATCH[1]}" -lt 10 ]; then
    die "$ws/database.db has the COLMAP $db_schema database schema (written by COLMAP 3.10 or later, or pycolmap 4.x), which $colmap_ver ($COLMAP) cannot read. Run the loop through pycolmap instead: scripts/loop.py --workspace $ws --iterations $iters; or set COLMAP= to a COLMAP 3.10 or later"
  fi
fi
[ "$(json_get "$loop/inspect.json" layout)" = sparse ] \
  || die "$ws: hlr reads it as an undistorted (dense) workspace; the loop runs on the original images: pass the project folder (with images/ and sparse/N)"
images=$(json_get "$loop/inspect.json" images_path)
model=$(json_get "$loop/inspect.json" sparse_path)
database=$(json_get "$loop/inspect.json" database.path 2>/dev/null) \
  || die "$ws has no database.db: the loop's passes start from a copy of the database the model was made from (reconstruct.sh writes it), so that image and camera ids agree"
input_mesh=$(json_get "$loop/inspect.json" mesh.path 2>/dev/null) \
  || die "$ws: no mesh found (W/dense/meshed-poisson.ply or meshed-delaunay.ply): pass --mesh PATH"
gt=""; [ -d "$ws/ground_truth/diffuse" ] && gt=$ws/ground_truth
# An hlr synth workspace's true mesh (in W's frame, which every pass keeps): each record gets the mean distance of
# the round's meshes to it (hlr_loop.py record --true-mesh; needs numpy in $PYTHON, else a line says so).
true_mesh_args=(); [ -f "$ws/ground_truth/mesh.ply" ] && true_mesh_args=(--true-mesh "$ws/ground_truth/mesh.ply")

colmap_cuda
gpu=0; [ "$CUDA" = yes ] && gpu=1
if [ "$dense" = cuda ] && [ "$CUDA" = no ]; then die "--dense cuda: $CUDA_WHY"; fi
# How each round's new mesh is made: dense stereo (yes), from the pass's sparse points (sparse), or not at all.
run_dense=no
if [ "$dense" = cuda ] || { [ "$dense" = auto ] && [ "$CUDA" = yes ]; }; then run_dense=yes
elif [ "$dense" = none ]; then run_dense=no
else run_dense=sparse
fi
if [ "$run_dense" != yes ]; then
  why=$CUDA_WHY; [ "$dense" = none ] && why="--dense none"; [ "$dense" = sparse ] && why="--dense sparse"
  if [ "$run_dense" = sparse ]; then
    say "dense stereo skipped: $why; each round meshes its pass's sparse points (hlr oriented-points, poisson_mesher), for the next round"
  else
    say "dense stereo skipped: $why; every round uses the input mesh $input_mesh"
  fi
fi

# The settings the rounds are made with; a rerun with others would mix rounds of two loops.
settings=$(printf 'driver=loop.sh\nworkspace=%s\nmodel=%s\ndatabase=%s\nmesh=%s\ndense=%s\nhlr_run_args=%s\n' \
  "$ws" "$model" "$database" "$input_mesh" "$run_dense" "${hlr_args[*]:-}")
if [ -f "$loop/settings.txt" ]; then
  if [ "$(cat "$loop/settings.txt")" != "$settings" ]; then
    printf '%s: error: %s was made with other settings; pass the same flags, or remove it (or use --out) to start over:\n' "$SCRIPT" "$loop" >&2
    diff <(cat "$loop/settings.txt") <(printf '%s\n' "$settings") | sed 's/^/    /' >&2 || true
    exit 2
  fi
else
  printf '%s\n' "$settings" >"$loop/settings.txt"
fi

for stale in "$loop"/round_*.partial; do
  [ -e "$stale" ] || continue
  say "removing $stale (an interrupted round)"
  rm -rf "$stale"
done

# second_pass DIR IMAGES: a copy of W's database with the features cleared (same image and camera ids as the
# model), SIFT on IMAGES, exhaustive matching, point_triangulator with W's poses (--clear_points 1 drops the
# model's old points and keypoints), model_analyzer.
second_pass() {
  local dir=$1 imgs=$2
  cp "$database" "$dir/database.db"
  step database_cleaner "$COLMAP" database_cleaner --type features --database_path "$dir/database.db"
  threads_opt SiftExtraction.num_threads
  step feature_extractor "$COLMAP" feature_extractor --database_path "$dir/database.db" --image_path "$imgs" \
    --SiftExtraction.use_gpu "$gpu" "${THREAD_OPTS[@]}"
  threads_opt SiftMatching.num_threads
  step exhaustive_matcher "$COLMAP" exhaustive_matcher --database_path "$dir/database.db" \
    --SiftMatching.use_gpu "$gpu" "${THREAD_OPTS[@]}"
  mkdir "$dir/sparse"
  threads_opt Mapper.num_threads
  step point_triangulator "$COLMAP" point_triangulator --database_path "$dir/database.db" --image_path "$imgs" \
    --input_path "$model" --output_path "$dir/sparse" --clear_points 1 "${THREAD_OPTS[@]}"
  step -O "$dir/model_analyzer.txt" model_analyzer "$COLMAP" model_analyzer --path "$dir/sparse"
}

dense_pass() { # dense_pass DIR IMAGES: a new mesh DIR/dense/meshed-poisson.ply from the cleaned images
  local dir=$1 imgs=$2
  step image_undistorter "$COLMAP" image_undistorter --image_path "$imgs" --input_path "$dir/sparse" \
    --output_path "$dir/dense" --output_type COLMAP
  dense_mesh "$dir/dense"
}

finish_round() { # finish_round N: the table, then the rename that makes the round complete
  local n=$1
  mv "$loop/round_$n.partial" "$loop/round_$n"
  "$PY" "$HERE/hlr_loop.py" table --loop "$loop" --out "$loop/table.md" >/dev/null
  say "round $n complete: $loop/round_$n"
}

for ((n = 0; n <= iters; n++)); do
  if [ -d "$loop/round_$n" ]; then
    say "round $n: complete, kept ($loop/round_$n)"
    continue
  fi
  dir=$loop/round_$n.partial
  mkdir "$dir"
  LOG=$dir/colmap.log
  t0=$SECONDS
  if [ "$n" = 0 ]; then
    say "round 0: the original pass on $images (poses of $model)"
    second_pass "$dir" "$images"
    eval_args=()
    if [ -n "$gt" ]; then
      step -o "$dir/eval.json" "hlr eval" "$HLR" eval --pred "$images" --gt "$gt" --json --quiet
      eval_args=(--eval "$dir/eval.json")
    fi
    "$PY" "$HERE/hlr_loop.py" record --round 0 --images "$images" --model "$model" \
      --analyzer "$dir/model_analyzer.txt" "${eval_args[@]}" "${true_mesh_args[@]}" --seconds $((SECONDS - t0)) \
      --out "$dir/stats.json"
  else
    prev=$loop/round_$((n - 1))
    round_mesh=$input_mesh mesh_source=input
    if [ -f "$prev/dense/meshed-poisson.origin.json" ]; then
      round_mesh=$prev/dense/meshed-poisson.ply mesh_source="round $((n - 1)) sparse points"
    elif [ -f "$prev/dense/meshed-poisson.ply" ]; then
      round_mesh=$prev/dense/meshed-poisson.ply mesh_source="round $((n - 1)) poisson_mesher"
    fi
    say "round $n/$iters: hlr run on the original images, model round_$((n - 1))/sparse, mesh $round_mesh"
    threads_opt threads
    step "hlr run" "$HLR" run --workspace "$ws" --images "$images" --sparse "$prev/sparse" \
      --database "$prev/database.db" --mesh "$round_mesh" --out "$dir/clean" --quiet \
      "${THREAD_OPTS[@]}" "${hlr_args[@]}"
    eval_args=()
    if [ -n "$gt" ]; then
      step -o "$dir/eval.json" "hlr eval" "$HLR" eval --pred "$dir/clean" --gt "$gt" --json --quiet
      eval_args=(--eval "$dir/eval.json")
    fi
    say "round $n/$iters: second pass on the cleaned images"
    second_pass "$dir" "$dir/clean/images"
    if [ "$run_dense" = yes ]; then
      dense_pass "$dir" "$dir/clean/images"
    elif [ "$run_dense" = sparse ]; then
      sparse_mesh "$ws" "$dir/sparse" "$dir/dense"
    fi
    made_args=(); [ -f "$dir/dense/meshed-poisson.ply" ] && made_args=(--mesh-made "$dir/dense/meshed-poisson.ply")
    # The record names the cleaned images (and the mesh made) where they are once the round is renamed.
    "$PY" "$HERE/hlr_loop.py" record --round "$n" --images "$loop/round_$n/clean/images" --model "$prev/sparse" \
      --analyzer "$dir/model_analyzer.txt" --report "$dir/clean/hlr/report.json" "${eval_args[@]}" \
      --mesh "$round_mesh" --mesh-source "$mesh_source" "${made_args[@]}" "${true_mesh_args[@]}" \
      --seconds $((SECONDS - t0)) --out "$dir/stats.json"
  fi
  finish_round "$n"
done

LOG=$loop/loop.log
say "table ($loop/table.md):"
cat "$loop/table.md" >&2
