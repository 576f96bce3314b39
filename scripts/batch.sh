#!/usr/bin/env bash
# Many captures through hlr: every capture of a manifest into DIR/<name>/, as a Slurm job array (--slurm) or N at a
# time on this machine (--local N); a rerun runs only what is missing or failed. `scripts/batch.sh --help` says
# everything; the work is scripts/batch.py (standard library python3), the batch folder's records
# scripts/batch_records.py, the table and index page scripts/batch-summary.py.
set -euo pipefail
SCRIPT=batch.sh
HERE=$(cd "$(dirname "$0")" && pwd)
# shellcheck source=scripts/colmap-lib.sh
. "$HERE/colmap-lib.sh"
PY=${PYTHON:-python3}
command -v "$PY" >/dev/null 2>&1 || die "python3 not found (set PYTHON=/path/to/python3)"

# The hlr binary as the other scripts find it ($HLR_BIN, hlr on PATH, this checkout's build), or --hlr PATH
# (only before `--`: what follows belongs to hlr run).
help=0
for a in "$@"; do
  case $a in
    --) break ;;
    --hlr|--hlr=*) HLR=set ;;
    -h|--help) help=1 ;;
  esac
done
if [ "$help" = 1 ] || [ "${HLR:-}" = set ]; then
  unset HLR
  exec "$PY" "$HERE/batch.py" "$@"
fi
find_hlr
exec "$PY" "$HERE/batch.py" --hlr "$HLR" "$@"
