#!/usr/bin/env bash
# The COLMAP pipeline as a user runs it by hand, leaving a workspace `hlr run` and scripts/loop.sh take:
#   feature_extractor, exhaustive_matcher, mapper, image_undistorter, then where COLMAP has CUDA
#   patch_match_stereo, stereo_fusion, poisson_mesher (W/dense/meshed-poisson.ply).
# Without CUDA (or with --dense none) there is no dense stereo: the script says so in one line and takes the mesh
# from --mesh (copied to W/dense/meshed-poisson.ply, where hlr finds it), or stops after the sparse steps with a
# message saying what to pass.
set -euo pipefail
SCRIPT=reconstruct.sh
# shellcheck source=scripts/colmap-lib.sh
. "$(dirname "$0")/colmap-lib.sh"

usage() {
  cat <<'EOF'
Usage: scripts/reconstruct.sh --images DIR --workspace W [--mesh PATH] [--camera-model M] [--dense auto|cuda|none]
                              [--single-camera] [--threads N]

Runs COLMAP on the photographs in DIR and writes the workspace W:
  W/images            the photographs (DIR itself, or a link to DIR where DIR is elsewhere)
  W/database.db       feature_extractor + exhaustive_matcher
  W/sparse/N          mapper (the sparse model: cameras, poses, points)
  W/dense/            image_undistorter (undistorted images and PINHOLE model, for MVS)
  W/dense/fused.ply, W/dense/meshed-poisson.ply
                      patch_match_stereo + stereo_fusion + poisson_mesher, where COLMAP has CUDA;
                      otherwise the --mesh you pass is copied to W/dense/meshed-poisson.ply
  W/reconstruct.log   every COLMAP command line and its output

Options:
  --images DIR         the photographs (required)
  --workspace W        the workspace to write (required; created where missing)
  --mesh PATH          a PLY mesh in the sparse model's frame (for instance from Metashape or another MVS tool);
                       used instead of dense stereo
  --camera-model M     COLMAP camera model for feature_extractor (default SIMPLE_RADIAL, COLMAP's own default)
  --single-camera      one camera shared by all photographs (--ImageReader.single_camera 1)
  --dense MODE         auto (default): dense stereo where this COLMAP has CUDA; cuda: require it; none: skip it
  --threads N          threads for SIFT, matching and the mapper (default: all cores)
  -h, --help           this text

A rerun keeps the steps already done: an existing W/sparse skips extraction, matching and the mapper, an
existing W/dense/sparse skips the undistorter (remove them to redo those steps). COLMAP is `colmap` on PATH
unless $COLMAP names another binary.
EOF
}

images="" ws="" mesh="" camera_model=SIMPLE_RADIAL dense=auto single=0 threads=""
while [ $# -gt 0 ]; do
  case $1 in
    --images) need_arg "$1" $#; images=$2; shift 2 ;;
    --workspace) need_arg "$1" $#; ws=$2; shift 2 ;;
    --mesh) need_arg "$1" $#; mesh=$2; shift 2 ;;
    --camera-model) need_arg "$1" $#; camera_model=$2; shift 2 ;;
    --dense) need_arg "$1" $#; dense=$2; shift 2 ;;
    --single-camera) single=1; shift ;;
    --threads) need_arg "$1" $#; threads=$2; shift 2 ;;
    -h|--help) usage; exit 0 ;;
    *) die "unknown argument '$1' (see --help)" ;;
  esac
done
[ -n "$images" ] || die "--images DIR is required (see --help)"
[ -n "$ws" ] || die "--workspace W is required (see --help)"
[ -d "$images" ] || die "--images $images: no such folder"
case $dense in auto|cuda|none) ;; *) die "--dense $dense: expected auto, cuda or none" ;; esac
case $camera_model in *[!A-Z_0-9]*|"") die "--camera-model $camera_model: expected a COLMAP camera model name such as SIMPLE_RADIAL, OPENCV or PINHOLE" ;; esac
[ -z "$threads" ] || [[ $threads =~ ^[1-9][0-9]*$ ]] || die "--threads $threads: expected a positive whole number"
if [ -n "$mesh" ]; then
  [ -f "$mesh" ] || die "--mesh $mesh: no such file"
  [ "$(head -c 3 "$mesh")" = ply ] || die "--mesh $mesh: not a PLY file (it does not start with 'ply')"
  [ "$dense" != cuda ] || die "--mesh and --dense cuda: pass one of them (--mesh is used instead of dense stereo)"
  mesh=$(abspath "$mesh")
fi

# Before anything is written: COLMAP, and whether it can do what --dense asks.
colmap_cuda
cuda=$CUDA
if [ "$dense" = cuda ] && [ "$cuda" = no ]; then
  die "--dense cuda: $CUDA_WHY"
fi

mkdir -p "$ws"
ws=$(cd "$ws" && pwd)
images=$(cd "$images" && pwd)
LOG=$ws/reconstruct.log
printf '# %s %s\n' "$SCRIPT" "$(date -u +%FT%TZ)" >>"$LOG"

# The workspace's image folder is W/images (hlr and loop.sh look there); photographs elsewhere are linked.
if [ "$images" != "$ws/images" ]; then
  if [ -L "$ws/images" ] && [ "$(readlink "$ws/images")" = "$images" ]; then :
  elif [ -e "$ws/images" ]; then
    die "$ws/images exists and is not --images $images: use another workspace, or pass --images $ws/images"
  else
    ln -s "$images" "$ws/images"
    say "images: $ws/images links to $images"
  fi
fi
n_images=$(find -L "$ws/images" -type f | wc -l)
[ "$n_images" -ge 2 ] || die "--images $images: $n_images file(s); COLMAP needs at least two photographs"

say "$(colmap_version) ($([ "$cuda" = yes ] && echo with || echo without) CUDA); $n_images photographs; log: $LOG"
gpu=0; [ "$cuda" = yes ] && gpu=1

# Where no dense stereo runs and no mesh is given, the sparse steps still run (their model is what a mesh from
# another tool must be aligned to), then the script stops saying what to pass.
run_dense=no
[ "$dense" = cuda ] && run_dense=yes
[ "$dense" = auto ] && [ "$cuda" = yes ] && [ -z "$mesh" ] && run_dense=yes

# --- sparse ------------------------------------------------------------------------------------------------
if compgen -G "$ws/sparse/*/cameras.*" >/dev/null; then
  say "sparse: $ws/sparse exists, keeping it (remove it to redo extraction, matching and the mapper)"
else
  single_args=(); [ "$single" = 1 ] && single_args=(--ImageReader.single_camera 1)
  threads_opt SiftExtraction.num_threads
  step feature_extractor "$COLMAP" feature_extractor --database_path "$ws/database.db" --image_path "$ws/images" \
    --ImageReader.camera_model "$camera_model" "${single_args[@]}" --SiftExtraction.use_gpu "$gpu" \
    "${THREAD_OPTS[@]}"
  threads_opt SiftMatching.num_threads
  step exhaustive_matcher "$COLMAP" exhaustive_matcher --database_path "$ws/database.db" \
    --SiftMatching.use_gpu "$gpu" "${THREAD_OPTS[@]}"
  rm -rf "$ws/sparse.partial"
  mkdir -p "$ws/sparse.partial"
  threads_opt Mapper.num_threads
  step mapper "$COLMAP" mapper --database_path "$ws/database.db" --image_path "$ws/images" \
    --output_path "$ws/sparse.partial" "${THREAD_OPTS[@]}"
  compgen -G "$ws/sparse.partial/*/cameras.*" >/dev/null \
    || die "mapper built no model from $n_images photographs (no good initial pair; see $LOG): more overlap or texture is needed"
  mv "$ws/sparse.partial" "$ws/sparse"
fi
# The model with the most registered images (the count at the head of images.bin, or the "# Number of images:"
# line of images.txt; ties to the lowest number), as hlr chooses.
model="" best=-1 best_index=-1
for d in "$ws"/sparse/*/; do
  d=${d%/} n="" index=${d##*/}
  [[ $index =~ ^[0-9]+$ ]] || continue
  if [ -f "$d/images.bin" ]; then
    n=$(od -An -t u8 -N 8 "$d/images.bin" | tr -d ' ')
  elif [ -f "$d/images.txt" ]; then
    n=$(sed -n 's/^# Number of images: *\([0-9]*\).*/\1/p' "$d/images.txt" | head -n 1)
  fi
  [ -n "$n" ] || continue
  if [ "$n" -gt "$best" ] || { [ "$n" -eq "$best" ] && [ "$index" -lt "$best_index" ]; }; then
    best=$n best_index=$index model=$d
  fi
done
[ -n "$model" ] || die "no sparse model in $ws/sparse"

# --- dense -------------------------------------------------------------------------------------------------
if [ -d "$ws/dense/sparse" ]; then
  say "dense: $ws/dense/sparse exists, keeping the undistorted workspace"
else
  step image_undistorter "$COLMAP" image_undistorter --image_path "$ws/images" --input_path "$model" \
    --output_path "$ws/dense" --output_type COLMAP
fi

if [ "$run_dense" = yes ]; then
  dense_mesh "$ws/dense"
  say "mesh: $ws/dense/meshed-poisson.ply (poisson_mesher)"
else
  if [ "$dense" = none ]; then why="--dense none"
  elif [ -n "$mesh" ] && [ "$cuda" = yes ]; then why="--mesh given"
  else why=$CUDA_WHY
  fi
  if [ -n "$mesh" ]; then
    say "dense stereo skipped: $why; using --mesh $mesh"
    if [ "$mesh" != "$ws/dense/meshed-poisson.ply" ]; then
      cp "$mesh" "$ws/dense/meshed-poisson.ply.partial"
      mv "$ws/dense/meshed-poisson.ply.partial" "$ws/dense/meshed-poisson.ply"
    fi
    say "mesh: copied to $ws/dense/meshed-poisson.ply, where hlr run finds it"
  else
    say "dense stereo skipped: $why"
    printf '%s: no mesh: pass --mesh PATH (e.g. from Metashape, in the frame of %s) or run on a machine whose COLMAP has CUDA; the sparse model is done, and a rerun with --mesh keeps it\n' \
      "$SCRIPT" "$model" >&2
    exit 3
  fi
fi

say "workspace ready: $ws (model $model). Next: hlr run --workspace $ws --out CLEAN, or scripts/loop.sh --workspace $ws --iterations 2"
