#!/usr/bin/env bash
# On a CUDA machine without network: unpacks DIR/hlr-cuda.tar.xz (scripts/cuda-bundle.sh) into a venv and an
# LD_LIBRARY_PATH, then runs one short check of scripts/loop.py's dense branch: two rounds with --dense cuda on a
# 12 x 600x800 `hlr synth` capture, and writes the per-round table (scripts/dense_check.py) to a file.
set -euo pipefail
SCRIPT=cuda-loop.sh
say() { printf 'hlr: %s\n' "$*" >&2; }
die() { printf '%s: error: %s\n' "$SCRIPT" "$*" >&2; exit 2; }

usage() {
  cat <<'EOF'
Usage: scripts/cuda-loop.sh DIR [TABLE]

DIR holds hlr-cuda.tar.xz (scripts/cuda-bundle.sh DIR). Unpacks it into DIR/run (no network, no apt: a venv
without pip whose .pth names the pack's site/, and LD_LIBRARY_PATH for libcudart, libcurand and the X11 client
libraries), checks that pycolmap has CUDA, makes `hlr synth --views 12 --width 600 --height 800 --seed 1`, runs
`loop.py --iterations 2 --dense cuda` on it and writes the table to TABLE (default DIR/cuda-table.md), with
each phase's seconds. Bounded: the loop gets LOOP_SECONDS (default 360) and is stopped after them; the table of
the rounds complete by then is written either way (exit status 124 when it was stopped).
Environment: PYTHON (default python3: the minor version the pack was made for), LOOP_SECONDS, HLR_RUN_ARGS
(given to every hlr run; default none).
EOF
}

[ $# -ge 1 ] || die "DIR is required (see --help)"
case $1 in -h|--help) usage; exit 0 ;; -*) die "unknown argument '$1' (see --help)" ;; esac
[ $# -le 2 ] || die "DIR [TABLE] only (see --help)"
dir=$(cd "$1" 2>/dev/null && pwd) || die "$1: no such folder"
pack=$dir/hlr-cuda.tar.xz
[ -f "$pack" ] || die "$pack: no such file (make it with scripts/cuda-bundle.sh $1 where PyPI is reached)"
table=${2:-$dir/cuda-table.md}
budget=${LOOP_SECONDS:-360}
[[ $budget =~ ^[1-9][0-9]*$ ]] || die "LOOP_SECONDS=$budget: expected a positive whole number"
PY=${PYTHON:-python3}
command -v "$PY" >/dev/null 2>&1 || die "python3 not found (set PYTHON=/path/to/python3)"
t_all=$SECONDS
phase() { say "$1: ${2}s"; printf -- '- %s: %ss\n' "$1" "$2" >>"$dir/phases.txt"; }
: >"$dir/phases.txt"

# --- unpack, venv ---------------------------------------------------------------------------------------------
t=$SECONDS
run=$dir/run
rm -rf "$run"
mkdir -p "$run"
tar -C "$run" -xJf "$pack"
root=$run/hlr-cuda
want=$(sed -n 's/^python=//p' "$root/MANIFEST.txt")
have=$("$PY" -c 'import sys; print(f"cp{sys.version_info[0]}{sys.version_info[1]}")')
[ "$want" = "$have" ] || die "the pack's wheels are for $want, $PY is $have (set PYTHON to a $want python, or make the pack with that python: PYTHON=... scripts/cuda-bundle.sh)"
"$PY" -m venv --without-pip "$run/venv"
site=$("$run/venv/bin/python" -c 'import sysconfig; print(sysconfig.get_paths()["purelib"])')
printf '%s\n' "$root/site" >"$site/hlr-cuda.pth"
export LD_LIBRARY_PATH=$root/lib${LD_LIBRARY_PATH:+:$LD_LIBRARY_PATH}
vpy=$run/venv/bin/python
phase "unpack and venv" $((SECONDS - t))

if command -v nvidia-smi >/dev/null 2>&1; then nvidia-smi -L >&2 || true; fi
"$vpy" -c 'import pycolmap, sys; print(f"pycolmap {pycolmap.__version__}, has_cuda={pycolmap.has_cuda}"); sys.exit(0 if pycolmap.has_cuda else 3)' >&2 \
  || die "pycolmap from the pack did not load with CUDA (see above; ldd $root/site/pycolmap/_core*.so names a missing library)"

# --- the capture, the loop, the table -------------------------------------------------------------------------
t=$SECONDS
ws=$run/synth
"$root/bin/hlr" synth --out "$ws" --views 12 --width 600 --height 800 --seed 1 --quiet
phase "hlr synth 12 x 600x800" $((SECONDS - t))
t=$SECONDS
rc=0
# shellcheck disable=SC2086  # HLR_RUN_ARGS is a list of flags
timeout --kill-after=10 "$budget" "$vpy" "$root/scripts/loop.py" --workspace "$ws" --iterations 2 --dense cuda \
  --hlr "$root/bin/hlr" ${HLR_RUN_ARGS:+-- $HLR_RUN_ARGS} || rc=$?
phase "loop.py, 2 rounds, --dense cuda (limit ${budget}s, exit status $rc)" $((SECONDS - t))
t=$SECONDS
{
  printf '# loop.py --dense cuda, 2 rounds, hlr synth 12 x 600x800 (seed 1)\n\n'
  "$PY" -c 'import platform; print("host:", platform.node())'
  if command -v nvidia-smi >/dev/null 2>&1; then nvidia-smi -L || true; fi
  "$vpy" -c 'import pycolmap; print("pycolmap", pycolmap.__version__, "has_cuda", pycolmap.has_cuda)'
  printf '\n'
  if [ -f "$ws/loop/settings.txt" ]; then "$vpy" "$root/scripts/dense_check.py" --loop "$ws/loop"; fi
  printf '\n'
  cat "$dir/phases.txt"
} >"$table.tmp"
mv "$table.tmp" "$table"
phase "table" $((SECONDS - t))
say "total: $((SECONDS - t_all))s; table: $table"
cat "$table" >&2
if [ "$rc" = 124 ] || [ "$rc" = 137 ]; then
  say "loop.py was stopped after LOOP_SECONDS=$budget s; the table holds the rounds complete by then"; exit 124
fi
[ "$rc" = 0 ] || { say "loop.py failed (exit status $rc; its error is above)"; exit "$rc"; }
