# shellcheck shell=bash
# Shared by scripts/reconstruct.sh and scripts/loop.sh (sourced, not run): logging of COLMAP calls, steps that
# stop the script with their name, CUDA detection, and the hlr binary.
#
# The caller sets SCRIPT (its name, for messages) and LOG (the log file every COLMAP call and its output go to).
# COLMAP is `colmap` on PATH unless $COLMAP names another binary.

COLMAP=${COLMAP:-colmap}

say() { printf 'hlr: %s\n' "$*" >&2; }
die() { printf '%s: error: %s\n' "$SCRIPT" "$*" >&2; exit 2; }

# The argument of an option, or an error naming the option.
need_arg() { # need_arg OPTION NUMBER_OF_REMAINING_ARGS
  [ "$2" -ge 2 ] || die "$1 needs a value (see --help)"
}

abspath() { # the absolute path of an existing or not yet existing file
  case $1 in /*) printf '%s\n' "$1" ;; *) printf '%s/%s\n' "$PWD" "$1" ;; esac
}

# step [-o FILE | -O FILE] NAME CMD...: logs `+ CMD` (shell-quoted, copy-pasteable) to stderr and to $LOG, runs CMD
# with its output appended to $LOG, and on failure stops the script naming the step, its exit status and the
# log's tail. -o FILE: CMD's stdout goes to FILE instead (its stderr to $LOG); -O FILE: both go to FILE, and are
# appended to $LOG afterwards.
step() {
  local out="" both=0
  case $1 in
    -o) out=$2; shift 2 ;;
    -O) out=$2; both=1; shift 2 ;;
  esac
  local name=$1; shift
  local line rc=0 t0=$SECONDS
  line=$(printf '%q ' "$@")
  line=${line% }
  printf '+ %s\n' "$line" >>"$LOG"
  printf '+ %s\n' "$line" >&2
  if [ -z "$out" ]; then
    "$@" >>"$LOG" 2>&1 </dev/null || rc=$?
  elif [ "$both" = 0 ]; then
    "$@" >"$out" 2>>"$LOG" </dev/null || rc=$?
  else
    "$@" >"$out" 2>&1 </dev/null || rc=$?
    cat "$out" >>"$LOG"
  fi
  if [ "$rc" -ne 0 ]; then
    printf '%s: step %s failed (exit status %s); the last lines of its output (all of it in %s):\n' \
      "$SCRIPT" "$name" "$rc" "$LOG" >&2
    tail -n 15 "$LOG" | sed 's/^/    /' >&2
    exit 1
  fi
  printf '# %s: done in %ss\n' "$name" "$((SECONDS - t0))" >>"$LOG"
}

dense_mesh() { # dense_mesh DENSE: COLMAP's dense stereo, fusion and Poisson mesh in an undistorted workspace
  # DENSE (image_undistorter's output), ending in DENSE/meshed-poisson.ply; needs a CUDA build of COLMAP
  local dense=$1
  step patch_match_stereo "$COLMAP" patch_match_stereo --workspace_path "$dense" --workspace_format COLMAP \
    --PatchMatchStereo.geom_consistency true
  step stereo_fusion "$COLMAP" stereo_fusion --workspace_path "$dense" --workspace_format COLMAP \
    --input_type geometric --output_path "$dense/fused.ply"
  step poisson_mesher "$COLMAP" poisson_mesher --input_path "$dense/fused.ply" \
    --output_path "$dense/meshed-poisson.ply"
}

# sparse_mesh WS MODEL DENSE: a mesh from MODEL's SfM points, for a COLMAP without dense stereo. `hlr
# oriented-points` writes DENSE/sparse-points.ply (each normal the smallest principal axis of the point's
# $NEIGHBOURS nearest points, turned towards the cameras that see it), `poisson_mesher` meshes it (trimmed at
# $TRIM) into DENSE/meshed-poisson.ply, and DENSE/meshed-poisson.origin.json records where the mesh came from
# (hlr inspect and hlr run's report show it; its mesh_bytes ties it to this very file). Needs HLR (find_hlr).
NEIGHBOURS=${NEIGHBOURS:-20}
TRIM=${TRIM:-5}
sparse_mesh() {
  local ws=$1 model=$2 dense=$3 points n_points bytes
  mkdir -p "$dense"
  points=$dense/sparse-points.ply
  step "hlr oriented-points" "$HLR" oriented-points --workspace "$ws" --sparse "$model" --out "$points" \
    --neighbours "$NEIGHBOURS" --quiet
  n_points=$(ply_count vertex "$points")
  rm -f "$dense/meshed-poisson.origin.json" "$dense/meshed-poisson.partial.ply"
  threads_opt PoissonMeshing.num_threads
  local trim=$TRIM faces range
  step poisson_mesher "$COLMAP" poisson_mesher --input_path "$points" --output_path "$dense/meshed-poisson.partial.ply" \
    --PoissonMeshing.trim "$trim" "${THREAD_OPTS[@]}"
  faces=$(ply_count face "$dense/meshed-poisson.partial.ply")
  # Poisson's trim drops the surface where the octree's sample density is below the value; the density scale
  # grows with the points, so a few hundred points can sit wholly below 5. Then the trim is set again at the
  # middle of the density range poisson_mesher logged ("Value Range: [lo,hi]") and the mesher runs once more.
  if [ "${faces:-0}" = 0 ]; then
    range=$(grep -a 'Value Range: \[' "$LOG" | tail -n 1 | sed 's/.*\[\(.*\)\].*/\1/')
    trim=$(printf '%s\n' "$range" | awk -F, '$2 > $1 { printf "%.2f", ($1 + $2) / 2 }')
    [ -n "$trim" ] || die "poisson_mesher left no surface of the $n_points points of $model at trim $TRIM, and logged no density range (see $LOG)"
    say "poisson_mesher at trim $TRIM left no surface (the density of $n_points points spans ${range/,/ to }): again at trim $trim"
    rm -f "$dense/meshed-poisson.partial.ply"
    step poisson_mesher "$COLMAP" poisson_mesher --input_path "$points" --output_path "$dense/meshed-poisson.partial.ply" \
      --PoissonMeshing.trim "$trim" "${THREAD_OPTS[@]}"
    faces=$(ply_count face "$dense/meshed-poisson.partial.ply")
  fi
  [ "${faces:-0}" != 0 ] \
    || die "poisson_mesher wrote no surface from the $n_points points of $model (see $LOG)"
  mv "$dense/meshed-poisson.partial.ply" "$dense/meshed-poisson.ply"
  bytes=$(stat -c %s "$dense/meshed-poisson.ply")
  printf '{\n  "source": "sparse",\n  "num_points": %s,\n  "points_file": "sparse-points.ply",\n  "neighbours": %s,\n  "mesher": "poisson_mesher",\n  "trim": %s,\n  "mesh_bytes": %s\n}\n' \
    "$n_points" "$NEIGHBOURS" "$trim" "$bytes" >"$dense/meshed-poisson.origin.json"
  SPARSE_MESH_POINTS=$n_points SPARSE_MESH_TRIM=$trim
}

ply_count() { # ply_count ELEMENT FILE: the count of a PLY header's element (read up to end_header only)
  LC_ALL=C sed -n "/^end_header/q; s/^element $1 \([0-9][0-9]*\).*/\1/p" "$2"
}

# colmap_cgal: sets CGAL to `yes` where this COLMAP's delaunay_mesher runs (`colmap delaunay_mesher -h` says
# "Delaunay meshing requires CGAL, which is not available on your system" and fails on a build without it).
# shellcheck disable=SC2034  # CGAL is read by the scripts that source this file
colmap_cgal() {
  if "$COLMAP" delaunay_mesher -h >/dev/null 2>&1; then CGAL=yes; else CGAL=no; fi
}

# colmap_version: the first line of `colmap -h` ("COLMAP 3.8 -- Structure-from-Motion ...") without the tail.
# The whole banner is read first: `colmap -h | head -n 1` lets COLMAP die of SIGPIPE, which pipefail turns into
# the failure of an assignment such as v=$(colmap_version).
colmap_version() {
  local banner
  banner=$("$COLMAP" -h 2>&1 || true)
  printf '%s\n' "${banner%%$'\n'*}" | sed 's/ --.*//'
}

# colmap_cuda: sets CUDA to `yes` or `no`, and CUDA_WHY to the evidence (for the one line that says why dense
# stereo is skipped). COLMAP's `colmap -h` names its build ("... with CUDA" / "... without CUDA"); where it does
# not, `colmap patch_match_stereo -h` fails on a build without CUDA ("Dense stereo reconstruction requires CUDA").
# shellcheck disable=SC2034  # CUDA and CUDA_WHY are read by the scripts that source this file
colmap_cuda() {
  local banner version
  command -v "$COLMAP" >/dev/null 2>&1 || die "COLMAP not found ('$COLMAP' is not on PATH; install it or set COLMAP=/path/to/colmap)"
  banner=$("$COLMAP" -h 2>&1 | head -n 3 || true)
  version=$(printf '%s\n' "$banner" | head -n 1 | sed 's/ --.*//')
  case $banner in
    *"without CUDA"*) CUDA_WHY="this COLMAP ($version, built without CUDA) has no patch_match_stereo"; CUDA=no; return ;;
    *"with CUDA"*) CUDA_WHY="$version, built with CUDA"; CUDA=yes; return ;;
  esac
  if "$COLMAP" patch_match_stereo -h >/dev/null 2>&1; then
    CUDA_WHY="$version: patch_match_stereo -h runs"; CUDA=yes
  else
    CUDA_WHY="this COLMAP ($version) refuses patch_match_stereo (no CUDA)"; CUDA=no
  fi
}

# find_hlr: sets HLR to the hlr binary: --hlr, else $HLR_BIN, else `hlr` on PATH, else this checkout's
# target/release/hlr (or $CARGO_TARGET_DIR/release/hlr).
# threads_opt NAME...: sets THREAD_OPTS to `--NAME $threads` for each NAME where $threads is set, else to nothing.
threads_opt() {
  THREAD_OPTS=()
  [ -z "${threads:-}" ] && return
  local n
  for n in "$@"; do THREAD_OPTS+=("--$n" "$threads"); done
}

find_hlr() {
  local here repo
  here=$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)
  repo=$(dirname "$here")
  if [ -n "${HLR:-}" ]; then :
  elif [ -n "${HLR_BIN:-}" ]; then HLR=$HLR_BIN
  elif command -v hlr >/dev/null 2>&1; then HLR=$(command -v hlr)
  elif [ -x "${CARGO_TARGET_DIR:-$repo/target}/release/hlr" ]; then HLR=${CARGO_TARGET_DIR:-$repo/target}/release/hlr
  else die "hlr not found: build it (cargo build --release -p hlr-stage), put it on PATH, or pass --hlr PATH"
  fi
  [ -x "$HLR" ] || die "hlr binary $HLR does not exist or is not executable"
}
