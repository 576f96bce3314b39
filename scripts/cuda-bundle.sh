#!/usr/bin/env bash
# Packs what scripts/loop.py's dense branch needs on a CUDA machine that reaches no registry, in one tar.xz:
# pycolmap's CUDA build and the libraries it loads, numpy and Pillow, hlr's release binary and the loop's scripts.
# Run it where PyPI and Debian's archive are reached (pip download, apt-get download; nothing is installed).
set -euo pipefail
SCRIPT=cuda-bundle.sh
HERE=$(cd "$(dirname "$0")" && pwd)
# shellcheck source=scripts/colmap-lib.sh
. "$HERE/colmap-lib.sh"

# The pinned versions. pycolmap-cuda12 4.2.1 is pycolmap 4.2.1 (the CPU tests' API) built with CUDA 12; its
# _core loads libcudart.so.12, libcurand.so.10 and the X11 client libraries below. It lists libcurand.so.10 as
# NEEDED but imports none of its symbols (`nm -D --undefined-only` shows no curand*, `readelf -V` no curand
# version), so by default (CURAND_WHEEL=stub) the pack holds an empty library of that soname, built with $CC
# after checking that claim with nm on the downloaded _core: the curand wheels hold a 100 MB libcurand.so.10
# (measured: the pack is 61.6 MiB with the stub, 104.0 MiB with CUDA 13's). CURAND_WHEEL=nvidia-curand==10.4.5.76
# (CUDA 13's, the same soname) or nvidia-curand-cu12==10.3.10.19 (CUDA 12's) takes the library from that wheel.
WHEELS=(
  pycolmap-cuda12==4.2.1
  nvidia-cuda-runtime-cu12==12.9.79
  numpy==2.4.6
  pillow==13.0.0
)
CURAND_WHEEL=${CURAND_WHEEL:-stub}
# Debian 12's X11 client libraries and what they depend on beyond libc6 and libuuid1 (on every Debian system).
DEBS=(
  libsm6=2:1.2.3-1
  libice6=2:1.0.10-1
  libx11-6=2:1.8.4-2+deb12u2
  libx11-data=2:1.8.4-2+deb12u2
  libxext6=2:1.3.4-1+b1
  libxcb1=1.15-1
  libxau6=1:1.0.9-1
  libxdmcp6=1:1.1.2-3
  libbsd0=0.11.7-2
  libmd0=1.0.4-2
)
PIP=${PIP:-pip}
APT_GET=${APT_GET:-apt-get}
PY=${PYTHON:-python3}
NAME=hlr-cuda

usage() {
  cat <<EOF
Usage: scripts/cuda-bundle.sh DIR

Downloads (pip download, apt-get download) and packs into DIR/$NAME.tar.xz what scripts/loop.py --dense cuda
needs on a CUDA machine without network; scripts/cuda-loop.sh DIR unpacks it there and runs its check.
  wheels: ${WHEELS[*]} (curand: $CURAND_WHEEL)
  Debian packages (apt-get download, dpkg -x): ${DEBS[*]}
  and hlr's release binary (--hlr's rules: \$HLR_BIN, hlr on PATH, target/release/hlr) and the loop's scripts.
The wheels are for this machine's Python ($PY; the CUDA machine needs the same minor version). Prints every
file's size, the unpacked size and the pack's. DIR/download keeps the downloads (a rerun reuses them).
Environment: PIP, APT_GET, PYTHON, CC (the tools used), CURAND_WHEEL ('stub', the default: an empty
libcurand.so.10, checked with nm to be enough for pycolmap's _core; or a curand wheel such as
nvidia-curand==10.4.5.76, 41 MiB more to carry).
EOF
}

[ $# -ge 1 ] || die "DIR is required (see --help)"
case $1 in -h|--help) usage; exit 0 ;; -*) die "unknown argument '$1' (see --help)" ;; esac
[ $# -eq 1 ] || die "one DIR only (see --help)"
dir=$1
find_hlr
command -v dpkg >/dev/null 2>&1 || die "dpkg not found (it unpacks the Debian packages: dpkg -x)"
pytag=$("$PY" -c 'import sys; print(f"cp{sys.version_info[0]}{sys.version_info[1]}")') \
  || die "$PY does not run (set PYTHON=/path/to/python3)"
mkdir -p "$dir/download/wheels" "$dir/download/debs"
dir=$(cd "$dir" && pwd)
dl=$dir/download
LOG=$dir/bundle.log
: >"$LOG"

size() { stat -c %s "$1"; }
mib() { awk -v b="$1" 'BEGIN { printf "%.1f MiB", b / 1048576 }'; }
show() { printf '  %-62s %12s bytes  %10s\n' "$1" "$2" "$(mib "$2")"; }

# --- downloads ------------------------------------------------------------------------------------------------
download_wheels=("${WHEELS[@]}")
[ "$CURAND_WHEEL" = stub ] || download_wheels+=("$CURAND_WHEEL")
for w in "${download_wheels[@]}"; do
  name=${w%%==*} version=${w##*==}
  stem=$(printf '%s' "$name" | tr '-' '_')
  if ! compgen -G "$dl/wheels/$stem-$version-*.whl" >/dev/null; then
    step "pip download $w" "$PIP" download --no-deps --only-binary=:all: --dest "$dl/wheels" "$w"
  fi
  compgen -G "$dl/wheels/$stem-$version-*.whl" >/dev/null \
    || die "pip download $w left no $stem-$version-*.whl in $dl/wheels"
done
# apt-get download names a file NAME_VERSION_ARCH.deb with the epoch's colon written %3a: found by its name,
# checked by the version dpkg-deb reads from it.
deb_of() { # deb_of NAME VERSION: the downloaded .deb of NAME at VERSION, or nothing
  local f
  for f in "$dl/debs/$1"_*.deb; do
    [ -e "$f" ] && [ "$(dpkg-deb -f "$f" Package)" = "$1" ] && [ "$(dpkg-deb -f "$f" Version)" = "$2" ] \
      && { printf '%s\n' "$f"; return; }
  done
  return 0
}
for d in "${DEBS[@]}"; do
  name=${d%%=*} version=${d#*=}
  if [ -z "$(deb_of "$name" "$version")" ]; then
    (cd "$dl/debs" && step "apt-get download $d" "$APT_GET" download "$d")
  fi
  [ -n "$(deb_of "$name" "$version")" ] || die "apt-get download $d left no $name .deb of version $version in $dl/debs"
done

# --- the pack's tree ----------------------------------------------------------------------------------------
stage=$dir/$NAME
rm -rf "$stage" "$dir/$NAME.tar.xz.tmp"
mkdir -p "$stage/site" "$stage/lib" "$stage/bin" "$stage/scripts"
manifest=$stage/MANIFEST.txt
{
  printf 'python=%s\n' "$pytag"
  printf 'wheel %s\n' "${download_wheels[@]}"
  [ "$CURAND_WHEEL" != stub ] || printf 'curand stub (an empty libcurand.so.10)\n'
  printf 'deb %s\n' "${DEBS[@]}"
} >"$manifest"

unzip_into() { "$PY" -m zipfile -e "$1" "$2"; }
for w in "${WHEELS[@]}"; do
  name=${w%%==*} version=${w##*==}
  stem=$(printf '%s' "$name" | tr '-' '_')
  for f in "$dl/wheels/$stem-$version-"*.whl; do unzip_into "$f" "$stage/site"; done
done
# What the loop never loads: the packages' tests and type stubs.
find "$stage/site" -depth -type d -name tests -path "$stage/site/numpy/*" -exec rm -rf {} +
find "$stage/site" -type f -name '*.pyi' -delete
# The shared libraries go to lib/ (LD_LIBRARY_PATH), not to site/.
cudart=$(find "$stage/site" -name 'libcudart.so.12*' -type f | head -n 1)
[ -n "$cudart" ] || die "nvidia-cuda-runtime-cu12's wheel holds no libcudart.so.12"
mv "$cudart" "$stage/lib/libcudart.so.12"
rm -rf "$stage/site/nvidia"
tmp=$dir/curand.tmp
rm -rf "$tmp"
if [ "$CURAND_WHEEL" = stub ]; then
  core=$(find "$stage/site/pycolmap" -name '_core*.so' -type f | head -n 1)
  [ -n "$core" ] || die "pycolmap-cuda12's wheel holds no pycolmap/_core*.so"
  command -v nm >/dev/null 2>&1 || die "CURAND_WHEEL=stub needs nm (binutils) to check $core"
  syms=$(nm -D --undefined-only "$core") || die "nm -D $core failed: is it a shared library?"
  if printf '%s\n' "$syms" | grep -qi curand; then
    die "CURAND_WHEEL=stub: $(basename "$core") imports curand symbols; take a curand wheel (CURAND_WHEEL=nvidia-curand==10.4.5.76)"
  fi
  mkdir -p "$tmp"
  printf '/* libcurand.so.10 with no symbols: pycolmap _core lists it as NEEDED and imports none */\n' >"$tmp/stub.c"
  step "stub libcurand.so.10" "${CC:-cc}" -shared -fPIC -Wl,-soname,libcurand.so.10 -o "$stage/lib/libcurand.so.10" "$tmp/stub.c"
else
  name=${CURAND_WHEEL%%==*} version=${CURAND_WHEEL##*==}
  for f in "$dl/wheels/$(printf '%s' "$name" | tr '-' '_')-$version-"*.whl; do unzip_into "$f" "$tmp"; done
  curand=$(find "$tmp" -name 'libcurand.so.10*' -type f | head -n 1)
  [ -n "$curand" ] || die "$CURAND_WHEEL's wheel holds no libcurand.so.10"
  mv "$curand" "$stage/lib/libcurand.so.10"
fi
rm -rf "$tmp"
tmp=$dir/debs.tmp
rm -rf "$tmp"
for d in "${DEBS[@]}"; do dpkg -x "$(deb_of "${d%%=*}" "${d#*=}")" "$tmp"; done
found=0
for so in "$tmp"/usr/lib/x86_64-linux-gnu/*.so.*; do
  [ -e "$so" ] || continue
  cp -a "$so" "$stage/lib/"
  found=$((found + 1))
done
for want in libSM.so.6 libICE.so.6 libX11.so.6 libXext.so.6; do
  [ -e "$stage/lib/$want" ] || die "the Debian packages hold no $want"
done
rm -rf "$tmp"
cp "$HLR" "$stage/bin/hlr"
cp "$HERE/loop.py" "$HERE/hlr_loop.py" "$HERE/dense_check.py" "$HERE/cuda-loop.sh" "$stage/scripts/"

# --- sizes and the pack ----------------------------------------------------------------------------------------
say "downloads ($dl):"
total=0
for w in "${download_wheels[@]}"; do
  f=$(compgen -G "$dl/wheels/$(printf '%s' "${w%%==*}" | tr '-' '_')-${w##*==}-*.whl" | head -n 1)
  s=$(size "$f"); total=$((total + s)); show "$(basename "$f")" "$s"
done
for d in "${DEBS[@]}"; do
  f=$(deb_of "${d%%=*}" "${d#*=}")
  s=$(size "$f"); total=$((total + s)); show "$(basename "$f")" "$s"
done
show "all downloads" "$total"
unpacked=$(du -sb "$stage" | cut -f1)
say "the pack's tree ($stage):"
for f in "$stage/lib/libcudart.so.12" "$stage/lib/libcurand.so.10" "$stage/bin/hlr"; do show "${f#"$dir"/}" "$(size "$f")"; done
show "$NAME/site" "$(du -sb "$stage/site" | cut -f1)"
show "$NAME/lib (libcudart, libcurand, $found from the Debian packages)" "$(du -sb "$stage/lib" | cut -f1)"
show "$NAME (unpacked)" "$unpacked"
XZ_OPT=${XZ_OPT:--6 -T0} tar -C "$dir" -cJf "$dir/$NAME.tar.xz.tmp" "$NAME"
mv "$dir/$NAME.tar.xz.tmp" "$dir/$NAME.tar.xz"
packed=$(size "$dir/$NAME.tar.xz")
show "$NAME.tar.xz (xz -6)" "$packed"
rm -rf "$stage"
if [ "$packed" -gt $((64 * 1048576)) ]; then
  say "note: the pack is over 64 MiB"
fi
say "wrote $dir/$NAME.tar.xz; on the CUDA machine: scripts/cuda-loop.sh $dir"
