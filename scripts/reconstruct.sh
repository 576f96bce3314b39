#!/usr/bin/env bash
# The COLMAP pipeline as a user runs it by hand, leaving a workspace `hlr run` and scripts/loop.sh take:
#   feature_extractor, exhaustive_matcher, mapper, image_undistorter, then where COLMAP has CUDA
#   patch_match_stereo, stereo_fusion, poisson_mesher (W/dense/meshed-poisson.ply).
# Without CUDA there is no dense stereo: the script says so in one line and takes the mesh from --mesh (copied to
# W/dense/meshed-poisson.ply, where hlr finds it), or else meshes the sparse model's points (hlr oriented-points,
# then poisson_mesher). With --dense none and no --mesh it stops after the sparse steps saying what to pass.
set -euo pipefail
SCRIPT=reconstruct.sh
# shellcheck source=scripts/colmap-lib.sh
. "$(dirname "$0")/colmap-lib.sh"

usage() {
  cat <<'EOF'
Usage: scripts/reconstruct.sh --images DIR --workspace W [--mesh PATH] [--camera-model M]
                              [--dense auto|cuda|sparse|none] [--sparse-mesher poisson|delaunay]
                              [--neighbours K] [--trim T] [--single-camera] [--threads N] [--hlr PATH]

Runs COLMAP on the photographs in DIR and writes the workspace W:
  W/images            the photographs (DIR itself, or a link to DIR where DIR is elsewhere)
  W/database.db       feature_extractor + exhaustive_matcher
  W/sparse/N          mapper (the sparse model: cameras, poses, points)
  W/dense/            image_undistorter (undistorted images and PINHOLE model, for MVS)
  W/dense/fused.ply, W/dense/meshed-poisson.ply
                      patch_match_stereo + stereo_fusion + poisson_mesher, where COLMAP has CUDA;
                      otherwise the --mesh you pass is copied to W/dense/meshed-poisson.ply, or else
  W/dense/sparse-points.ply, W/dense/meshed-poisson.ply, W/dense/meshed-poisson.origin.json
                      a mesh from the sparse model: its points with normals (hlr oriented-points), meshed
                      by poisson_mesher, and the record of where the mesh came from (hlr inspect shows it)
  W/reconstruct.log   every COLMAP command line and its output

Options:
  --images DIR         the photographs (required)
  --workspace W        the workspace to write (required; created where missing)
  --mesh PATH          a PLY mesh in the sparse model's frame (for instance from Metashape or another MVS tool);
                       used instead of dense stereo
  --camera-model M     COLMAP camera model for feature_extractor (default SIMPLE_RADIAL, COLMAP's own default)
  --single-camera      one camera shared by all photographs (--ImageReader.single_camera 1)
  --dense MODE         auto (default): dense stereo where this COLMAP has CUDA, else (without --mesh) a mesh
                       from the sparse model; cuda: require dense stereo; sparse: the mesh from the sparse
                       model even with CUDA; none: no mesh but --mesh (without it, stop after the sparse steps)
  --sparse-mesher M    how the sparse model is meshed: poisson (default; oriented SfM points, poisson_mesher)
                       or delaunay (delaunay_mesher --input_type sparse; needs a COLMAP built with CGAL)
  --neighbours K       each SfM point's normal is the smallest principal axis of its K nearest points (20)
  --trim T             --PoissonMeshing.trim of the sparse mesh (5; COLMAP's default 10 keeps less surface)
  --hlr PATH           the hlr binary for the sparse mesh (default: $HLR_BIN, hlr on PATH, or target/release/hlr)
  --threads N          threads for SIFT, matching and the mapper (default: all cores)
  -h, --help           this text

A rerun keeps the steps already done: an existing W/sparse skips extraction, matching and the mapper, an
existing W/dense/sparse skips the undistorter, an existing mesh from the sparse model is kept (remove them to
redo those steps). COLMAP is `colmap` on PATH
unless $COLMAP names another binary.
EOF
}

images="" ws="" mesh="" camera_model=SIMPLE_RADIAL dense=auto single=0 threads="" sparse_mesher=poisson
while [ $# -gt 0 ]; do
  case $1 in
    --images) need_arg "$1" $#; images=$2; shift 2 ;;
    --workspace) need_arg "$1" $#; ws=$2; shift 2 ;;
    --mesh) need_arg "$1" $#; mesh=$2; shift 2 ;;
    --camera-model) need_arg "$1" $#; camera_model=$2; shift 2 ;;
    --dense) need_arg "$1" $#; dense=$2; shift 2 ;;
    --sparse-mesher) need_arg "$1" $#; sparse_mesher=$2; shift 2 ;;
    --neighbours) need_arg "$1" $#; NEIGHBOURS=$2; shift 2 ;;
    --trim) need_arg "$1" $#; TRIM=$2; shift 2 ;;
    --hlr) need_arg "$1" $#; HLR=$2; shift 2 ;;
    --single-camera) single=1; shift ;;
    --threads) need_arg "$1" $#; threads=$2; shift 2 ;;
    -h|--help) usage; exit 0 ;;
    *) die "unknown argument '$1' (see --help)" ;;
  esac
done
[ -n "$images" ] || die "--images DIR is required (see --help)"
[ -n "$ws" ] || die "--workspace W is required (see --help)"
[ -d "$images" ] || die "--images $images: no such folder"
case $dense in auto|cuda|sparse|none) ;; *) die "--dense $dense: expected auto, cuda, sparse or none" ;; esac
case $sparse_mesher in poisson|delaunay) ;; *) die "--sparse-mesher $sparse_mesher: expected poisson or delaunay" ;; esac
[[ $NEIGHBOURS =~ ^[1-9][0-9]*$ ]] && [ "$NEIGHBOURS" -ge 3 ] || die "--neighbours $NEIGHBOURS: expected a whole number >= 3"
[[ $TRIM =~ ^[0-9]+([.][0-9]+)?$ ]] || die "--trim $TRIM: expected a number >= 0"
case $camera_model in *[!A-Z_0-9]*|"") die "--camera-model $camera_model: expected a COLMAP camera model name such as SIMPLE_RADIAL, OPENCV or PINHOLE" ;; esac
[ -z "$threads" ] || [[ $threads =~ ^[1-9][0-9]*$ ]] || die "--threads $threads: expected a positive whole number"
if [ -n "$mesh" ]; then
  [ -f "$mesh" ] || die "--mesh $mesh: no such file"
  [ "$(head -c 3 "$mesh")" = ply ] || die "--mesh $mesh: not a PLY file (it does not start with 'ply')"
  [ "$dense" != cuda ] || die "--mesh and --dense cuda: pass one of them (--mesh is used instead of dense stereo)"
  [ "$dense" != sparse ] || die "--mesh and --dense sparse: pass one of them (--mesh is used instead of a mesh from the sparse model)"
  mesh=$(abspath "$mesh")
fi

# Before anything is written: COLMAP, and whether it can do what --dense asks.
colmap_cuda
cuda=$CUDA
if [ "$dense" = cuda ] && [ "$cuda" = no ]; then
  die "--dense cuda: $CUDA_WHY"
fi
# Where the mesh comes from: dense stereo, --mesh, the sparse model, or nowhere (stop after the sparse steps).
if [ -n "$mesh" ]; then mesh_from=given
elif [ "$dense" = cuda ] || { [ "$dense" = auto ] && [ "$cuda" = yes ]; }; then mesh_from=dense
elif [ "$dense" = none ]; then mesh_from=none
else mesh_from=sparse
fi
if [ "$mesh_from" = sparse ]; then
  find_hlr
  if [ "$sparse_mesher" = delaunay ]; then
    colmap_cgal
    [ "$CGAL" = yes ] || die "--sparse-mesher delaunay: this COLMAP ($(colmap_version)) has no delaunay_mesher (built without CGAL); use --sparse-mesher poisson"
  fi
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

if [ "$mesh_from" = dense ]; then
  dense_mesh "$ws/dense"
  rm -f "$ws/dense/meshed-poisson.origin.json"
  say "mesh: $ws/dense/meshed-poisson.ply (poisson_mesher)"
else
  if [ "$dense" = none ]; then why="--dense none"
  elif [ "$dense" = sparse ]; then why="--dense sparse"
  elif [ -n "$mesh" ] && [ "$cuda" = yes ]; then why="--mesh given"
  else why=$CUDA_WHY
  fi
  case $mesh_from in
    given)
      say "dense stereo skipped: $why; using --mesh $mesh"
      if [ "$mesh" != "$ws/dense/meshed-poisson.ply" ]; then
        cp "$mesh" "$ws/dense/meshed-poisson.ply.partial"
        rm -f "$ws/dense/meshed-poisson.origin.json"
        mv "$ws/dense/meshed-poisson.ply.partial" "$ws/dense/meshed-poisson.ply"
      fi
      say "mesh: copied to $ws/dense/meshed-poisson.ply, where hlr run finds it" ;;
    sparse)
      say "dense stereo skipped: $why; meshing the sparse model's points instead"
      if [ "$sparse_mesher" = poisson ]; then out_mesh=$ws/dense/meshed-poisson.ply; else out_mesh=$ws/dense/meshed-delaunay.ply; fi
      if [ -f "$out_mesh" ]; then
        say "mesh: $out_mesh exists, keeping it (remove it to mesh the sparse model again)"
      elif [ "$sparse_mesher" = poisson ]; then
        sparse_mesh "$ws" "$model" "$ws/dense"
        say "mesh: $out_mesh, from $SPARSE_MESH_POINTS sparse points (poisson_mesher, trim $SPARSE_MESH_TRIM)"
      else
        n_points=$("$HLR" inspect --workspace "$ws" --sparse "$model" --json --quiet | "${PYTHON:-python3}" -c 'import json,sys; print(json.load(sys.stdin)["num_points3D"])')
        step delaunay_mesher "$COLMAP" delaunay_mesher --input_path "$model" --input_type sparse \
          --output_path "$ws/dense/meshed-delaunay.partial.ply"
        mv "$ws/dense/meshed-delaunay.partial.ply" "$out_mesh"
        printf '{\n  "source": "sparse",\n  "num_points": %s,\n  "mesher": "delaunay_mesher",\n  "mesh_bytes": %s\n}\n' \
          "$n_points" "$(stat -c %s "$out_mesh")" >"$ws/dense/meshed-delaunay.origin.json"
        say "mesh: $out_mesh, from $n_points sparse points (delaunay_mesher)"
      fi ;;
    none)
      say "dense stereo skipped: $why"
      printf '%s: no mesh: pass --mesh PATH (e.g. from Metashape, in the frame of %s), or leave out --dense none to mesh the sparse model; the sparse model is done, and a rerun keeps it\n' \
        "$SCRIPT" "$model" >&2
      exit 3 ;;
  esac
fi

say "workspace ready: $ws (model $model). Next: hlr run --workspace $ws --out CLEAN, or scripts/loop.sh --workspace $ws --iterations 2"
