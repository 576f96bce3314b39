#!/usr/bin/env bash
# The benchmark table of BENCHMARKS.md: builds hlr (release), runs the criterion benches of hlr-solver
# (rasterizer and energy+gradient throughput in Mpixel/s), makes `hlr synth` workspaces and times `hlr run` on
# them end to end (wall time, CPU time, peak resident memory from /usr/bin/time -v), for each variant, thread
# count and (when `hlr run` has `--optimizer`) optimizer; prints one markdown section and appends it to
# BENCHMARKS.md with the machine (nproc, CPU model, memory), the date, the load average and this command.
#
#   scripts/bench.sh [--sizes paper,3000x2000,6000x4000] [--runs 5] [--big-runs 1] [--threads 1,2]
#                    [--variants robust,coarse,paper] [--timeout 3600] [--mem-limit-gib G] [--no-criterion]
#                    [--no-runs] [--no-race] [--race-only] [--no-append]
#
# Run `scripts/bench.sh --help` for the flags. Workspaces are cached under ${HLR_BENCH_DIR:-/tmp/hlr-bench}/<size>/
# and reused while their synth arguments are unchanged (delete the folder to make a size again).
set -euo pipefail
cd "$(dirname "$0")/.."
repo=$PWD

usage() {
  cat <<'EOF'
Usage: scripts/bench.sh [OPTIONS]

Benchmarks hlr (release build) and prints a markdown table; appends it to BENCHMARKS.md unless --no-append.

Options:
  --sizes LIST       comma-separated sizes (default: paper)
                       paper      12 views 800x400, rough mesh of 50,000 vertices (~100k triangles)
                       3000x2000  12 views 3000x2000, 200,000 vertices (~400k triangles)
                       6000x4000  12 views 6000x4000, 500,000 vertices (~1M triangles)
                       WxH:V      12 views WxH, V rough-mesh vertices
  --runs N           runs of each `hlr run` configuration at sizes of at most 10 Mpixel in all (paper); the
                     median is reported (default 5)
  --big-runs N       runs of each configuration at larger sizes (3000x2000, 6000x4000) (default 1)
  --threads LIST     `hlr run --threads` values and RAYON_NUM_THREADS of the criterion benches (default 1,2)
  --variants LIST    what to run (default robust,paper):
                       robust     the default, `--variant robust` (the diffuse on the subdivided mesh)
                       coarse     `--variant robust --diffuse-resolution 0`: the diffuse on the input mesh,
                                  what the subdivision is measured against
                       paper      `--variant paper`
  --timeout S        limit of each synth and each run in seconds; past it the row says so (default 3600)
  --mem-limit-gib G  address-space limit of each synth and run (ulimit -v), so that a size too big for the
                     machine fails alone instead of pushing the machine out of memory
                     (default: 80% of MemTotal; 0: none)
  --no-criterion     skip `cargo bench -p hlr-solver`
  --no-runs          skip the workspaces and `hlr run` (criterion only)
  --no-race          skip the stage-1 race (`--model mirror`, --optimizer adam against fast)
  --race-only        only the workspaces and the stage-1 race (no criterion, no end-to-end table)
  --no-append        print the table only, leave BENCHMARKS.md as it is
  -h, --help         this help

When `hlr run --help` lists --optimizer, every configuration runs with the default optimizer and with
`--optimizer adam`, and the table shows the objective each reached (report.json: stages[].final.total).

Exit status: 0 when every measurement ran; 3 when one failed, timed out or ran out of memory (the table says
which, and is printed and appended all the same); 1 on a usage or setup error.

Environment: HLR_BENCH_DIR (cache of workspaces, outputs, criterion data; default /tmp/hlr-bench),
CARGO_TARGET_DIR (as cargo).
EOF
}

die() { printf 'bench.sh: %s\n' "$*" >&2; exit 1; }
log() { printf '[bench] %s\n' "$*" >&2; }

sizes=paper
runs=5
big_runs=1
threads_list=1,2
variants=robust,paper
timeout_s=3600
mem_limit_gib=""
do_criterion=1
do_runs=1
do_race=1
do_end_to_end=1
append=1
cmdline="scripts/bench.sh${*:+ $*}"

while [ $# -gt 0 ]; do
  case "$1" in
    --sizes) [ $# -ge 2 ] || die "--sizes needs a value"; sizes=$2; shift 2 ;;
    --runs) [ $# -ge 2 ] || die "--runs needs a value"; runs=$2; shift 2 ;;
    --big-runs) [ $# -ge 2 ] || die "--big-runs needs a value"; big_runs=$2; shift 2 ;;
    --threads) [ $# -ge 2 ] || die "--threads needs a value"; threads_list=$2; shift 2 ;;
    --variants) [ $# -ge 2 ] || die "--variants needs a value"; variants=$2; shift 2 ;;
    --timeout) [ $# -ge 2 ] || die "--timeout needs a value"; timeout_s=$2; shift 2 ;;
    --mem-limit-gib) [ $# -ge 2 ] || die "--mem-limit-gib needs a value"; mem_limit_gib=$2; shift 2 ;;
    --no-criterion) do_criterion=0; shift ;;
    --no-runs) do_runs=0; shift ;;
    --no-race) do_race=0; shift ;;
    --race-only) do_criterion=0; do_end_to_end=0; shift ;;
    --no-append) append=0; shift ;;
    -h|--help) usage; exit 0 ;;
    *) die "unknown argument '$1' (see --help)" ;;
  esac
done

is_count() { [[ $1 =~ ^[1-9][0-9]*$ ]]; }
is_count "$runs" || die "--runs '$runs': expected a positive integer"
is_count "$big_runs" || die "--big-runs '$big_runs': expected a positive integer"
is_count "$timeout_s" || die "--timeout '$timeout_s': expected a positive number of seconds"
IFS=, read -r -a threads <<<"$threads_list"
[ ${#threads[@]} -gt 0 ] || die "--threads: empty list"
for t in "${threads[@]}"; do is_count "$t" || die "--threads '$threads_list': '$t' is not a positive integer"; done
IFS=, read -r -a variant_names <<<"$variants"
[ ${#variant_names[@]} -gt 0 ] || die "--variants: empty list"
for v in "${variant_names[@]}"; do
  case "$v" in robust|coarse|paper) ;; *) die "--variants '$variants': '$v' is not robust, coarse or paper" ;; esac
done
mem_total_kib=$(awk '/^MemTotal:/ {print $2}' /proc/meminfo)
if [ -z "$mem_limit_gib" ]; then
  mem_limit_kib=$((mem_total_kib * 8 / 10))
elif [[ $mem_limit_gib =~ ^[0-9]+(\.[0-9]+)?$ ]]; then
  mem_limit_kib=$(awk -v g="$mem_limit_gib" 'BEGIN {printf "%d", g * 1048576}')
else
  die "--mem-limit-gib '$mem_limit_gib': expected a number of GiB (0: no limit)"
fi

# One size: "label views width height rough_vertices".
size_spec() {
  case "$1" in
    paper) echo "paper 12 800 400 50000" ;;
    3000x2000) echo "3000x2000 12 3000 2000 200000" ;;
    6000x4000) echo "6000x4000 12 6000 4000 500000" ;;
    *)
      if [[ $1 =~ ^([1-9][0-9]*)x([1-9][0-9]*):([1-9][0-9]*)$ ]]; then
        echo "${BASH_REMATCH[1]}x${BASH_REMATCH[2]}-${BASH_REMATCH[3]}v 12 ${BASH_REMATCH[1]} ${BASH_REMATCH[2]} ${BASH_REMATCH[3]}"
      else
        return 1
      fi ;;
  esac
}
IFS=, read -r -a size_names <<<"$sizes"
[ ${#size_names[@]} -gt 0 ] || die "--sizes: empty list"
for s in "${size_names[@]}"; do
  size_spec "$s" >/dev/null || die "--sizes '$sizes': '$s' is not paper, 3000x2000, 6000x4000 or WxH:V"
done

# GNU time for the peak resident memory (Debian package `time`).
if ! /usr/bin/time -v true >/dev/null 2>&1; then
  if [ "$(id -u)" = 0 ] && command -v apt-get >/dev/null 2>&1; then
    log "/usr/bin/time is missing: installing Debian's time package"
    apt-get update -qq
    DEBIAN_FRONTEND=noninteractive apt-get install -y -qq --no-install-recommends time >/dev/null
  fi
  /usr/bin/time -v true >/dev/null 2>&1 || die "/usr/bin/time (GNU time, Debian package 'time') is needed for the peak memory; install it"
fi
command -v python3 >/dev/null 2>&1 || die "python3 is needed to read report.json and criterion's estimates"

bench_dir=${HLR_BENCH_DIR:-/tmp/hlr-bench}
mkdir -p "$bench_dir" || die "cannot create the bench folder $bench_dir (HLR_BENCH_DIR)"
target_dir=${CARGO_TARGET_DIR:-$repo/target}

log "cargo build --release --locked -p hlr-stage"
cargo build --release --locked -p hlr-stage
hlr=$target_dir/release/hlr
[ -x "$hlr" ] || die "$hlr: not built (cargo build --release -p hlr-stage did not leave it there)"

# What the machine is and what it is doing.
cpu_model=$(awk -F': ' '/^model name/ {print $2; exit}' /proc/cpuinfo)
[ -n "$cpu_model" ] || cpu_model=$(uname -m)
ncpu=$(nproc)
mem_gib=$(awk -v k="$mem_total_kib" 'BEGIN {printf "%.1f", k / 1048576}')
load_now() { cut -d' ' -f1 /proc/loadavg; }
loads=("$(load_now)")
date_iso=$(date +%Y-%m-%d)
commit=$(git rev-parse --short HEAD 2>/dev/null || echo unknown)
# Uncommitted changes to tracked files, BENCHMARKS.md aside (this script appends to it).
if [ -n "$(git status --porcelain --untracked-files=no -- . ':!BENCHMARKS.md' 2>/dev/null)" ]; then
  commit="$commit+changes"
fi

fmt() { awk -v x="$1" -v d="${2:-2}" 'BEGIN {printf "%.*f", d, x}'; }
median() { printf '%s\n' "$@" | sort -g | awk '{a[NR] = $1} END {if (NR % 2) print a[(NR + 1) / 2]; else print (a[NR / 2] + a[NR / 2 + 1]) / 2}'; }
minimum() { printf '%s\n' "$@" | sort -g | head -n1; }
maximum() { printf '%s\n' "$@" | sort -g | tail -n1; }
human_kib() { awk -v k="$1" 'BEGIN {if (k >= 1048576) printf "%.2f GiB", k / 1048576; else printf "%.0f MiB", k / 1024}'; }
# The field of /usr/bin/time -v's report named $2 (file $1).
time_field() { awk -F': ' -v f="$2" 'index($0, f) {print $2}' "$1" | tail -n1; }

# Runs a command under the timeout, the memory limit and /usr/bin/time -v.
#   measured TIMEFILE LOGFILE CMD...   -> sets m_rc, m_wall (s), m_cpu (s), m_rss (KiB)
measured() {
  local tf=$1 lf=$2; shift 2
  local t0 t1
  t0=$EPOCHREALTIME
  set +e
  (
    if [ "$mem_limit_kib" -gt 0 ]; then ulimit -v "$mem_limit_kib"; fi
    exec /usr/bin/time -v -o "$tf" timeout -k 30 "$timeout_s" "$@"
  ) >"$lf.out" 2>"$lf"
  m_rc=$?
  set -e
  t1=$EPOCHREALTIME
  m_wall=$(awk -v a="$t0" -v b="$t1" 'BEGIN {printf "%.3f", b - a}')
  local user sys
  user=$(time_field "$tf" "User time (seconds)")
  sys=$(time_field "$tf" "System time (seconds)")
  m_cpu=$(awk -v u="${user:-0}" -v s="${sys:-0}" 'BEGIN {printf "%.2f", u + s}')
  m_rss=$(time_field "$tf" "Maximum resident set size (kbytes)")
  m_rss=${m_rss:-0}
  loads+=("$(load_now)")
}

# Why a measured command failed, in words, from m_rc and its log.
failure() {
  local lf=$1 last
  # The error's own line (an allocation failure, a panic, anyhow's "Error:"), else the last line.
  last=$(grep -m1 -E 'memory allocation|panicked|^Error|^error' "$lf" 2>/dev/null \
    || grep -v '^\s*$' "$lf" 2>/dev/null | tail -n1 || true)
  last=$(printf '%s' "$last" | tr '|' '/' | cut -c1-160)
  case "$m_rc" in
    124) echo "timed out after ${timeout_s} s (--timeout)" ;;
    137) echo "killed (SIGKILL: out of memory or the timeout's kill), peak RSS $(human_kib "$m_rss")" ;;
    134) if grep -q 'memory allocation' "$lf" 2>/dev/null; then
           echo "out of memory under the $(human_kib "$mem_limit_kib") address-space limit: $last"
         else
           echo "aborted (exit 134): $last"
         fi ;;
    *) echo "failed (exit $m_rc): $last" ;;
  esac
}

failures=0
out_md=$(mktemp)
trap 'rm -f "$out_md"' EXIT
emit() { printf '%s\n' "$*" >>"$out_md"; }

# ---------------------------------------------------------------------------------------------- criterion
crit_rows=()
if [ "$do_criterion" = 1 ]; then
  crit_home=$bench_dir/criterion
  rm -rf "$crit_home"
  crit_args=(--warm-up-time 1 --measurement-time 3 --sample-size 10)
  for t in "${threads[@]}"; do
    log "cargo bench -p hlr-solver (RAYON_NUM_THREADS=$t) -- ${crit_args[*]}"
    set +e
    CRITERION_HOME=$crit_home RAYON_NUM_THREADS=$t \
      cargo bench --locked -p hlr-solver -- "${crit_args[@]}" >"$bench_dir/criterion-$t.log" 2>&1
    rc=$?
    set -e
    loads+=("$(load_now)")
    if [ $rc != 0 ]; then
      crit_rows+=("| cargo bench -p hlr-solver | $t | | | | failed (exit $rc), see $bench_dir/criterion-$t.log |")
      failures=$((failures + 1))
      log "cargo bench failed (exit $rc): $(tail -n3 "$bench_dir/criterion-$t.log" | tr '\n' ' ')"
      continue
    fi
    # group/function/<t>t/new/{estimates,benchmark}.json: median time in ns, throughput in pixels.
    if ! parsed=$(python3 - "$crit_home" "$t" <<'PY'
import json, pathlib, sys
home, t = pathlib.Path(sys.argv[1]), sys.argv[2]
rows = []
for est in sorted(home.glob(f"*/*/{t}t/new/estimates.json")):
    bench = json.loads((est.parent / "benchmark.json").read_text())
    thr = bench.get("throughput") or {}
    pixels = thr.get("Elements") or thr.get("elements")
    if pixels is None:
        sys.exit(f"{est.parent / 'benchmark.json'}: no Elements throughput")
    ns = json.loads(est.read_text())["median"]["point_estimate"]
    rows.append(f"{bench['group_id']}/{bench['function_id']}\t{ns}\t{pixels}")
if not rows:
    sys.exit(f"{home}: no criterion estimates for {t}t (did the benches run?)")
print("\n".join(rows))
PY
    ); then
      crit_rows+=("| cargo bench -p hlr-solver | $t | | | | its estimates under $crit_home could not be read |")
      failures=$((failures + 1))
      continue
    fi
    while IFS=$'\t' read -r id ns pixels; do
      ms=$(awk -v n="$ns" 'BEGIN {printf "%.2f", n / 1e6}')
      mpx=$(awk -v p="$pixels" -v n="$ns" 'BEGIN {printf "%.2f", p * 1e3 / n}')
      per_core=$(awk -v m="$mpx" -v t="$t" 'BEGIN {printf "%.2f", m / t}')
      crit_rows+=("| \`$id\` | $t | $ms ms | $(fmt "$pixels" 0) | $mpx | $per_core |")
    done <<<"$parsed"
  done
fi

# ---------------------------------------------------------------------------------------------- hlr run
optimizer_default=""
if "$hlr" run --help 2>/dev/null | grep -q -- '--optimizer'; then
  optimizer_default=$("$hlr" run --help | awk '
    /^ *--optimizer/ {inside = 1; next}
    inside && /^ *--/ {inside = 0}
    inside && match($0, /\[default: [^]]+\]/) {print substr($0, RSTART + 10, RLENGTH - 11); exit}')
  optimizer_default=${optimizer_default:-default}
  log "hlr run has --optimizer (default: $optimizer_default): timing it against --optimizer adam"
fi
optimizers=("")
if [ -n "$optimizer_default" ] && [ "$optimizer_default" != adam ]; then optimizers=("" adam); fi

synth_rows=()
run_rows=()
if [ "$do_runs" = 1 ]; then
  for s in "${size_names[@]}"; do
    read -r label views width height rough <<<"$(size_spec "$s")"
    dir=$bench_dir/$label
    ws=$dir/workspace
    mkdir -p "$dir"
    mpx=$(awk -v v="$views" -v w="$width" -v h="$height" 'BEGIN {printf "%.3f", v * w * h / 1e6}')
    synth_args=(--views "$views" --width "$width" --height "$height" --rough-vertices "$rough" --seed 1)
    size_label="$label ($views × ${width}×${height}, $(fmt "$mpx" 1) Mpx)"
    if [ -d "$ws" ] && [ -f "$dir/synth.args" ] && [ "$(cat "$dir/synth.args")" = "${synth_args[*]}" ] \
      && [ -f "$dir/synth.result" ]; then
      log "$label: reusing the workspace $ws"
      synth_rows+=("$(cat "$dir/synth.result") (cached) |")
    else
      log "$label: hlr synth --out $ws ${synth_args[*]} (timeout ${timeout_s} s)"
      rm -rf "$ws" "$ws.partial" "$dir/synth.args" "$dir/synth.result"
      measured "$dir/synth.time" "$dir/synth.log" "$hlr" synth --out "$ws" -q "${synth_args[@]}"
      if [ "$m_rc" != 0 ]; then
        why=$(failure "$dir/synth.log")
        log "$label: synth $why"
        rm -rf "$ws" "$ws.partial"
        synth_rows+=("| $size_label | | $(fmt "$m_wall" 1) s | | $(human_kib "$m_rss") | synth $why |")
        run_rows+=("| $size_label | | | | | | | | | | | | not run: synth $why |")
        failures=$((failures + 1))
        continue
      fi
      printf '%s' "${synth_args[*]}" >"$dir/synth.args"
    fi
    if ! tris=$("$hlr" inspect --workspace "$ws" --json 2>"$dir/inspect.log" \
      | python3 -c 'import json, sys; print(json.load(sys.stdin)["mesh"]["num_faces"])' 2>>"$dir/inspect.log"); then
      why="hlr inspect could not read $ws: $(grep -v '^\s*$' "$dir/inspect.log" | tail -n1 | tr '|' '/' | cut -c1-160)"
      log "$label: $why"
      run_rows+=("| $size_label | | | | | | | | | | | | not run: $why |")
      failures=$((failures + 1))
      continue
    fi
    if [ ! -f "$dir/synth.result" ]; then
      printf '| %s | %s | %s s | %s s | %s | %s' "$size_label" "$tris" "$(fmt "$m_wall" 1)" \
        "$(fmt "$m_cpu" 1)" "$(human_kib "$m_rss")" "$date_iso" >"$dir/synth.result"
      synth_rows+=("$(cat "$dir/synth.result") |")
    fi
    n=$runs
    if awk -v m="$mpx" 'BEGIN {exit !(m > 10)}'; then n=$big_runs; fi

    [ "$do_end_to_end" = 1 ] || continue
    for variant in "${variant_names[@]}"; do
      for t in "${threads[@]}"; do
        for opt in "${optimizers[@]}"; do
          opt_label=${opt:-${optimizer_default:+default ($optimizer_default)}}
          opt_label=${opt_label:-"no flag"}
          cmd=("$hlr" run --workspace "$ws" --out "$dir/out" --overwrite -q --threads "$t")
          case "$variant" in
            coarse) cmd+=(--variant robust --diffuse-resolution 0) ;;
            *) cmd+=(--variant "$variant") ;;
          esac
          [ -z "$opt" ] || cmd+=(--optimizer "$opt")
          walls=(); solves=(); cpus=(); rss_max=0; status=ok
          for ((k = 1; k <= n; k++)); do
            log "$label: run $k/$n --variant $variant --threads $t${opt:+ --optimizer $opt}"
            rm -rf "$dir/out" "$dir/out.partial"
            measured "$dir/run.time" "$dir/run.log" "${cmd[@]}"
            if [ "$m_rss" -gt "$rss_max" ]; then rss_max=$m_rss; fi
            if [ "$m_rc" != 0 ]; then
              status="run $k of $n $(failure "$dir/run.log")"
              failures=$((failures + 1))
              log "$label: $status"
              break
            fi
            report=$dir/out/hlr/report.json
            if [ ! -f "$report" ]; then
              status="run $k of $n: $report was not written"
              failures=$((failures + 1))
              break
            fi
            walls+=("$m_wall"); cpus+=("$m_cpu")
            solves+=("$(python3 -c 'import json, sys; print(json.load(open(sys.argv[1]))["timings_s"]["solve"])' "$report")")
            cp "$report" "$dir/report-$variant-${t}t${opt:+-$opt}.json"
          done
          rm -rf "$dir/out" "$dir/out.partial"
          if [ ${#walls[@]} = 0 ]; then
            run_rows+=("| $size_label | $tris | $variant | $opt_label | $t | 0 | | | | | $(human_kib "$rss_max") | | $status |")
            continue
          fi
          med=$(median "${walls[@]}")
          spread="$(fmt "$(minimum "${walls[@]}")" 1)-$(fmt "$(maximum "${walls[@]}")" 1)"
          stages=$(python3 - "$dir/report-$variant-${t}t${opt:+-$opt}.json" <<'PY'
import json, sys
r = json.load(open(sys.argv[1]))
its = "+".join(str(s["iterations"]) for s in r["stages"])
obj = " / ".join(f"{s['final']['total']:.4e}" for s in r["stages"])
print(f"{its}\t{obj}")
PY
          )
          its=${stages%%$'\t'*}; obj=${stages#*$'\t'}
          run_rows+=("| $size_label | $tris | $variant | $opt_label | $t | ${#walls[@]} | $(fmt "$med" 1) s ($spread) | $(fmt "$(median "${cpus[@]}")" 1) s | $(fmt "$(median "${solves[@]}")" 1) s | $(fmt "$(awk -v a="$med" -v b="$mpx" 'BEGIN {print a / b}')" 2) | $(human_kib "$rss_max") | $its: $obj | $status |")
        done
      done
    done
  done
fi

# ------------------------------------------------------------------------ stage 1: fast against Adam
# The same stage-1 objective (`--model mirror`) by both optimisers on every size's workspace: Adam's final
# objective and the stage's wall time; the fast optimiser's time to first reach an objective no higher
# (lighting.json: stages[0].history and .seconds) and where it ends; and hlr eval of both outputs.
race_rows=()
if [ "$do_runs" = 1 ] && [ "$do_race" = 1 ] && [ -n "$optimizer_default" ]; then
  for s in "${size_names[@]}"; do
    read -r label views width height rough <<<"$(size_spec "$s")"
    dir=$bench_dir/$label
    ws=$dir/workspace
    [ -d "$ws" ] || continue
    mpx=$(awk -v v="$views" -v w="$width" -v h="$height" 'BEGIN {printf "%.3f", v * w * h / 1e6}')
    n=$runs
    if awk -v m="$mpx" 'BEGIN {exit !(m > 10)}'; then n=$big_runs; fi
    size_label="$label ($views × ${width}×${height})"
    for t in "${threads[@]}"; do
      rows=()
      for ((k = 1; k <= n; k++)); do
        ok=1
        for opt in adam fast; do
          log "$label: stage-1 race $k/$n --optimizer $opt --threads $t"
          # An untimed run of the same command just before the timed one (hyperfine's --warmup, per
          # run): on this VM memory left free for two seconds goes back to the host (free page
          # reporting), and the next process to touch it pays a host fault per page, which puts up to
          # 0.3 s on a run under a second (BENCHMARKS.md, "Warm runs"). Both optimisers get the same.
          rm -rf "$dir/race-$opt" "$dir/race-$opt.partial"
          "$hlr" run --workspace "$ws" --out "$dir/race-$opt" -q --model mirror --optimizer "$opt" \
            --threads "$t" >/dev/null 2>&1 || true
          rm -rf "$dir/race-$opt" "$dir/race-$opt.partial"
          if ! measured "$dir/race.time" "$dir/race-$opt.log" "$hlr" run --workspace "$ws" --out "$dir/race-$opt" \
            -q --model mirror --optimizer "$opt" --threads "$t" || [ "$m_rc" != 0 ]; then
            race_rows+=("| $size_label | $t | | | | | | | $opt: $(failure "$dir/race-$opt.log") |")
            failures=$((failures + 1)); ok=0; break
          fi
          "$hlr" eval --pred "$dir/race-$opt" --gt "$ws/ground_truth" --json -q >"$dir/race-$opt.eval.json" 2>>"$dir/race-$opt.log" || ok=0
        done
        [ "$ok" = 1 ] || break
        rows+=("$(python3 - "$dir/race-adam" "$dir/race-fast" <<'PY'
import json, sys
def load(d):
    s = json.load(open(f"{d}/hlr/lighting.json"))["stages"][0]
    e = json.load(open(f"{d}.eval.json"))
    return s, e
(a, ea), (f, ef) = load(sys.argv[1]), load(sys.argv[2])
target = a["history"][-1]["total"]
t_adam = a["seconds"][-1]
hit = next((t for h, t in zip(f["history"], f["seconds"]) if h["total"] <= target), None)
def score(e, k):
    return e["summary"][k]["mean"] if "summary" in e else e[k]["mean"]
print("\t".join(str(x) for x in [target, t_adam, len(a["history"]) - 1, "nan" if hit is None else hit,
      f["history"][-1]["total"], f["seconds"][-1], len(f["history"]) - 1,
      score(ea, "rmse_x100"), score(ef, "rmse_x100"), score(ea, "ssim"), score(ef, "ssim")]))
PY
)")
      done
      rm -rf "$dir/race-adam" "$dir/race-fast"
      [ ${#rows[@]} -gt 0 ] || continue
      col() { for r in "${rows[@]}"; do cut -f"$1" <<<"$r"; done; }
      # Medians over the runs of each column.
      mapfile -t c1 < <(col 1); mapfile -t c2 < <(col 2); mapfile -t c3 < <(col 3); mapfile -t c4 < <(col 4)
      mapfile -t c5 < <(col 5); mapfile -t c6 < <(col 6); mapfile -t c7 < <(col 7)
      mapfile -t c8 < <(col 8); mapfile -t c9 < <(col 9); mapfile -t c10 < <(col 10); mapfile -t c11 < <(col 11)
      t_adam=$(median "${c2[@]}"); t_hit=$(median "${c4[@]}")
      ratio=$(awk -v a="$t_adam" -v b="$t_hit" 'BEGIN {if (b > 0) printf "%.1f×", a / b; else print "never"}')
      race_rows+=("| $size_label | $t | ${#rows[@]} | $(printf '%.4e' "$(median "${c1[@]}")") in $(median "${c3[@]}") steps, $(fmt "$t_adam" 2) s | $(fmt "$t_hit" 3) s ($ratio) | $(printf '%.4e' "$(median "${c5[@]}")") in $(median "${c7[@]}") sweeps, $(fmt "$(median "${c6[@]}")" 2) s | $(fmt "$(median "${c8[@]}")" 3) / $(fmt "$(median "${c10[@]}")" 4) | $(fmt "$(median "${c9[@]}")" 3) / $(fmt "$(median "${c11[@]}")" 4) | ok |")
    done
  done
fi

# ---------------------------------------------------------------------------------------------- table
load_min=$(minimum "${loads[@]}"); load_max=$(maximum "${loads[@]}")
emit "### $date_iso: \`$cmdline\`"
emit ""
emit "Machine: $ncpu × $cpu_model (\`nproc\` $ncpu), $mem_gib GiB memory; 1-minute load average $load_min to $load_max"
emit "during the run (sampled before and after each measurement; above 0 means other jobs shared the cores)."
emit "hlr at commit $commit, release build. Command: \`$cmdline\`."
if [ ${#crit_rows[@]} -gt 0 ]; then
  emit ""
  emit "Criterion benches (\`cargo bench -p hlr-solver -- ${crit_args[*]}\`, median of the samples; the scene of"
  emit "\`solver/benches/common/mod.rs\`: an icosphere seen by 1024² views; pixels are the view's for the rasterizer,"
  emit "the usable pixels of the data terms for the energies; Mpixel/s per core = Mpixel/s ÷ threads):"
  emit ""
  emit "| bench | threads | median time | pixels | Mpixel/s | Mpixel/s per core |"
  emit "| --- | --- | --- | --- | --- | --- |"
  for r in "${crit_rows[@]}"; do emit "$r"; done
fi
if [ ${#synth_rows[@]} -gt 0 ]; then
  emit ""
  emit "Workspaces (\`hlr synth --views V --width W --height H --rough-vertices N --seed 1\`, cached under"
  emit "\`\$HLR_BENCH_DIR\`; a cached one shows the figures of the run that made it):"
  emit ""
  emit "| size | mesh triangles | synth wall | synth CPU | synth peak RSS | made |"
  emit "| --- | --- | --- | --- | --- | --- |"
  for r in "${synth_rows[@]}"; do emit "$r"; done
fi
if [ ${#run_rows[@]} -gt 0 ]; then
  emit ""
  emit "\`hlr run --workspace W --out O --overwrite -q --variant V --threads T [--optimizer X]\` (variant coarse: \`--variant robust --diffuse-resolution 0\`), end to end: wall"
  emit "time median (min-max) of the runs, CPU time (user + sys) median, the solver's time (report.json timings_s.solve)"
  emit "median, wall seconds per Mpixel of input, peak resident memory (largest over the runs, /usr/bin/time -v), the"
  emit "iterations of each stage and the objective each reached (stages[].final.total):"
  emit ""
  emit "| size | mesh triangles | variant | optimizer | threads | runs | wall | CPU | solve | s / Mpx | peak RSS | iterations: objective | status |"
  emit "| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |"
  for r in "${run_rows[@]}"; do emit "$r"; done
fi

if [ ${#race_rows[@]} -gt 0 ]; then
  emit ""
  emit "Stage 1 alone (\`hlr run --model mirror --optimizer adam|fast --threads T\`), the same objective by both: Adam"
  emit "(the paper's, to its stopping rule) with its final objective, steps and stage wall time; the fast optimiser's"
  emit "wall time to first reach an objective no higher than Adam's final one (and Adam's time over it), and where it"
  emit "stops; \`hlr eval\` of the two mirror-removed outputs (RMSE×100 / SSIM, mean over views). Medians over the runs;"
  emit "times from lighting.json (stages[0].seconds), from the stage's start, its moments included; each timed run right"
  emit "after an untimed one of the same command (see \"Warm runs\"):"
  emit ""
  emit "| size | threads | runs | Adam: objective, steps, time | fast: time to Adam's objective | fast: final objective, sweeps, time | Adam RMSE×100 / SSIM | fast RMSE×100 / SSIM | status |"
  emit "| --- | --- | --- | --- | --- | --- | --- | --- | --- |"
  for r in "${race_rows[@]}"; do emit "$r"; done
fi

echo
cat "$out_md"
if [ "$append" = 1 ]; then
  { echo; cat "$out_md"; } >>"$repo/BENCHMARKS.md"
  log "appended to $repo/BENCHMARKS.md"
fi
if [ "$failures" -gt 0 ]; then
  log "$failures measurement(s) failed or timed out: see the status column"
  exit 3
fi
