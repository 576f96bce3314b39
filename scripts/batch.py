"""Many captures through hlr: a manifest of captures run as a Slurm job array, or N at a time on this machine.

scripts/batch.sh is the command (it finds the hlr binary and runs this file); `scripts/batch.sh --help` is the
user's documentation, and scripts/batch_records.py describes the batch folder and the status records. Standard
library only, any python3.

Internal command line, for the tasks the batch starts (a Slurm array task, or one of the local pool):
  python3 batch.py task --todo DIR/batch/todo/STAMP.json --index I
runs the chain of the I-th capture (1-based) of that list and writes its status record.
"""

from __future__ import annotations

import argparse
import concurrent.futures
import datetime as dt
import json
import math
import os
import re
import resource
import shlex
import shutil
import socket
import subprocess
import sys
import time
import traceback
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
import batch_records as rec  # noqa: E402

HERE = Path(__file__).resolve().parent
GNU_TIME = "/usr/bin/time"
# What the sbatch request adds to the plan's estimate (BENCHMARKS.md, "Planning a run": the estimate is within
# 30 % of the measured peak on the sizes measured): memory x1.5 and 256 MiB more (the python task, the eval, a
# filesystem's page cache the cgroup counts), time x2 and 5 minutes more (a busy node, the eval, the copy).
MEM_FACTOR, MEM_EXTRA_MIB = 1.5, 256
TIME_FACTOR, TIME_EXTRA_S = 2.0, 300
# With --loop, each round also runs COLMAP's passes (SIFT, matching, triangulation, a mesh), which the plan does
# not model: the time asked is the rounds' hlr estimate x4, and 30 minutes more.
LOOP_TIME_FACTOR, LOOP_TIME_EXTRA_S = 4.0, 1800
# Captures that are still folders of photographs have no workspace to plan: without --mem / --time they are
# asked for this (or for the largest planned capture's request, where it is larger).
PHOTOS_MEM_MIB, PHOTOS_TIME_S = 8192, 4 * 3600
HLR_FLAGS_REFUSED = {"--workspace", "--workspace_path", "--out", "--output_path", "--plan"}

USAGE = """\
scripts/batch.sh --manifest FILE --out DIR [--slurm | --local N] [--loop K] [options] [-- HLR_RUN_FLAGS...]

Runs every capture of FILE through hlr, each into DIR/<name>/, as a Slurm job array (--slurm) or N at a time on
this machine (--local N, the default with N = 1). Rerunning the same command runs only the captures that are
missing, failed or were interrupted; the others are left as they are.
"""

EPILOG = """\
The manifest: one capture a line, `PATH` or `NAME PATH` (a tab between them where the path holds blanks).
  PATH is a COLMAP workspace (a folder with sparse/ or dense/sparse/, as hlr run takes it) or a folder of
  photographs (.jpg/.png/.tif directly inside, no sparse model), which scripts/reconstruct.sh first turns into
  the workspace DIR/batch/work/<name>/workspace. Relative paths are relative to the manifest's folder. NAME (the
  output folder's name; letters, digits, `.`, `_`, `-`) defaults to PATH's last component, and must be unique.
  Blank lines and `#` comments (at a line's start or after a blank) are skipped.

What each capture's task does (its chain), every step logged to DIR/batch/logs/<name>.log:
  [photographs: scripts/reconstruct.sh --images PATH --workspace DIR/batch/work/<name>/workspace]
  hlr run --plan --json (images, pixels, mesh, the expected peak memory and time; a workspace hlr cannot read
    fails here, naming the file)
  hlr run --workspace W --out DIR/<name> HLR_RUN_FLAGS   (atomic: DIR/<name>.partial, renamed when complete)
    or, with --loop K, scripts/loop.sh --workspace W --iterations K into DIR/batch/work/<name>/loop, renamed to
    DIR/<name> when every round is complete (a rerun goes on from the last complete round)
  hlr eval against W/ground_truth where it exists (RMSE x100 in the record; hlr synth workspaces have one)
and then its status record DIR/batch/status/<name>.json: status ok/failed, exit code, the error's tail, start
and end, wall and CPU seconds, peak memory (/usr/bin/time -v where present, else getrusage), images, pixels,
mesh vertices, the plan's estimate, RMSE, hlr version, host, Slurm job. One capture's failure leaves the others
as they are; the command exits 1 when any capture of the batch failed, naming them.
scripts/batch-summary.py DIR prints the table of every capture and writes DIR/index.html.

Choices the batch makes (override them with the options above):
  * The Slurm request is one for the whole array (Slurm asks the same of every task of an array): --mem is the
    largest capture's `hlr run --plan` peak memory x1.5 + 256 MiB, --time the longest plan's wall time at --cpus
    cores (CPU seconds / (cores x 0.85)) x2 + 5 min (with --loop K: K x that wall time x4 + 30 min, for COLMAP's
    passes, which the plan does not model);
    captures that are still photograph folders are asked 8 GiB and 4 h unless a planned capture needs more.
  * Each task runs hlr with --threads equal to its cores (--cpus under Slurm, the machine's cores over N
    locally), unless HLR_RUN_FLAGS holds --threads.
  * A capture is run again when its record is missing, failed or interrupted (a task killed by Slurm for its
    memory or time leaves a `running` record whose job squeue no longer knows: sacct's state is added where
    accounting is on), or says ok while DIR/<name> is gone. An ok capture is never redone: remove DIR/<name>
    (or its record) to redo it, also after changing HLR_RUN_FLAGS or --loop.
  * --slurm submits the array held, writes every capture's `queued` record, then releases it, so that a rerun
    while the array is queued or running leaves those captures to it. Without --wait batch.sh returns at once;
    with it, it waits for the array to end and reports like --local.
"""


def now_iso() -> str:
    return dt.datetime.now(dt.timezone.utc).strftime("%Y-%m-%dT%H:%M:%SZ")


def say(msg: str) -> None:
    print(f"[batch] {msg}", file=sys.stderr, flush=True)


def die(msg: str) -> None:
    print(f"batch.sh: error: {msg}", file=sys.stderr)
    sys.exit(2)


def parse_args(argv: list[str]) -> argparse.Namespace:
    if "--" in argv:
        cut = argv.index("--")
        argv, hlr_flags = argv[:cut], argv[cut + 1:]
    else:
        hlr_flags = []
    p = argparse.ArgumentParser(prog="scripts/batch.sh", usage=USAGE, epilog=EPILOG,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--manifest", required=True, type=Path, help="the captures, one a line (below)")
    p.add_argument("--out", required=True, type=Path, help="the batch folder: DIR/<name>/ per capture, DIR/batch/")
    mode = p.add_mutually_exclusive_group()
    mode.add_argument("--slurm", action="store_true", help="submit the captures to run as one sbatch job array")
    mode.add_argument("--local", type=int, metavar="N", help="run N captures at a time on this machine (default 1)")
    p.add_argument("--loop", type=int, metavar="K", help="run scripts/loop.sh --iterations K instead of one hlr run")
    p.add_argument("--cpus", type=int, default=4, metavar="C", help="Slurm: --cpus-per-task (default 4)")
    p.add_argument("--max-running", type=int, default=10, metavar="K",
                   help="Slurm: at most K tasks of the array at once (--array=1-N%%K; default 10)")
    p.add_argument("--mem", type=int, metavar="MiB", help="Slurm: --mem per task instead of the plan's")
    p.add_argument("--time", type=int, metavar="MIN", help="Slurm: --time per task, minutes, instead of the plan's")
    p.add_argument("--sbatch-arg", action="append", default=[], metavar="ARG",
                   help="Slurm: one more sbatch option for the array (repeat: --sbatch-arg=--partition=gpu)")
    p.add_argument("--wait", action="store_true", help="Slurm: wait for the array to end and report as --local")
    p.add_argument("--no-submit", action="store_true", help="Slurm: write the array script, do not submit it")
    p.add_argument("--hlr", type=Path, help="the hlr binary (batch.sh passes the one it finds)")
    args = p.parse_args(argv)
    args.hlr_flags = hlr_flags
    for f in hlr_flags:
        if f.split("=", 1)[0] in HLR_FLAGS_REFUSED:
            die(f"{f} among the hlr run flags: the batch sets the workspace and the output of every capture")
    if args.local is not None and args.local < 1:
        die(f"--local {args.local}: expected a whole number >= 1")
    if args.loop is not None and args.loop < 1:
        die(f"--loop {args.loop}: expected a whole number >= 1")
    for name in ("cpus", "max_running", "mem", "time"):
        v = getattr(args, name)
        if v is not None and v < 1:
            die(f"--{name.replace('_', '-')} {v}: expected a whole number >= 1")
    if args.hlr is None:
        die("no hlr binary: run this through scripts/batch.sh, or pass --hlr PATH")
    if not os.access(args.hlr, os.X_OK):
        die(f"--hlr {args.hlr}: not an executable file")
    return args


def main(argv: list[str]) -> int:
    if argv[:1] == ["task"]:
        return task_main(argv[1:])
    args = parse_args(argv)
    try:
        captures = rec.parse_manifest(args.manifest)
    except rec.ManifestError as e:
        die(str(e))
    out = args.out.resolve()
    (out / "batch" / "todo").mkdir(parents=True, exist_ok=True)
    (out / "batch" / "captures.json").write_text(json.dumps(captures, indent=2) + "\n")
    todo, kept = [], []
    for c in captures:
        run, why = rec.needs_run(out, c)
        (todo if run else kept).append((c, why))
    for c, why in kept:
        say(f"{c['name']}: {why}, left as it is")
    for c, why in todo:
        say(f"{c['name']}: to run ({why})")
    if not todo:
        say(f"nothing to run: all {len(captures)} captures are ok (or still queued or running)")
        return 0
    threads = None
    if not any(f.split("=", 1)[0] == "--threads" for f in args.hlr_flags):
        threads = args.cpus if args.slurm else max(1, (os.cpu_count() or 1) // (args.local or 1))
    stamp = dt.datetime.now(dt.timezone.utc).strftime("%Y%m%dT%H%M%S") + f"-{os.getpid()}"
    todo_file = out / "batch" / "todo" / f"{stamp}.json"
    todo_file.write_text(json.dumps({
        "out": str(out),
        "hlr": str(args.hlr.resolve()),
        "scripts": str(HERE),
        "loop": args.loop,
        "hlr_flags": args.hlr_flags,
        "threads": threads,
        "entries": [c for c, _ in todo],
    }, indent=2) + "\n")
    names = [c["name"] for c, _ in todo]
    if args.slurm:
        job = submit_slurm(args, out, todo_file, [c for c, _ in todo])
        if job is None:
            return 0
        if not args.wait:
            say(f"submitted Slurm array job {job}: {len(todo)} tasks. Rerun this command when it has ended to run "
                f"again what failed; scripts/batch-summary.py {out} shows where every capture stands")
            return 0
        wait_slurm(job)
    else:
        run_local(args.local or 1, todo_file, names)
    return report(out, names)


def run_local(n: int, todo_file: Path, names: list[str]) -> None:
    """Runs the listed captures N at a time, each as its own `batch.py task` process (one capture's crash is
    only that capture's)."""
    say(f"running {len(names)} captures, {n} at a time")

    def one(index: int) -> None:
        subprocess.run([sys.executable, str(HERE / "batch.py"), "task", "--todo", str(todo_file), "--index",
                        str(index)], stdin=subprocess.DEVNULL, check=False)
        r = rec.read_status(Path(json.loads(todo_file.read_text())["out"]), names[index - 1]) or {}
        say(f"{names[index - 1]}: {r.get('status', 'no record')}"
            + (f" in {r['wall_seconds']:.1f} s" if r.get("wall_seconds") is not None else ""))

    with concurrent.futures.ThreadPoolExecutor(max_workers=n) as pool:
        list(pool.map(one, range(1, len(names) + 1)))


def plan_capture(hlr: Path, capture: dict, hlr_flags: list[str], threads: int) -> dict | None:
    """`hlr run --plan --json` of a workspace capture; None (with a warning) where it fails: the capture's own
    task then fails on the same error, in its record."""
    cmd = [str(hlr), "run", "--plan", "--json", "--workspace", capture["path"], *hlr_flags]
    if threads and "--threads" not in hlr_flags:
        cmd += ["--threads", str(threads)]
    p = subprocess.run(cmd, capture_output=True, text=True)
    if p.returncode != 0:
        tail = p.stderr.strip().splitlines()[-1:] or ["no output"]
        say(f"{capture['name']}: hlr run --plan failed ({tail[0]}); its task will fail with this error")
        return None
    return json.loads(p.stdout)


def slurm_request(args: argparse.Namespace, captures: list[dict]) -> tuple[int, int, list[str]]:
    """(--mem in MiB, --time in seconds, how each was found) for the array."""
    mem_mib = time_s = 0
    why: list[str] = []
    photos = [c for c in captures if c["kind"] == "photos"]
    for c in captures:
        if c["kind"] != "workspace":
            continue
        plan = plan_capture(args.hlr, c, args.hlr_flags, args.cpus)
        if plan is None:
            continue
        est = plan["estimate"]
        m = math.ceil(est["peak_memory_bytes"] * MEM_FACTOR / 2**20) + MEM_EXTRA_MIB
        cores = min(args.cpus, plan["threads"])
        wall = est["cpu_seconds"] / max(1.0, cores * plan["model"]["parallel_efficiency"])
        t = (wall * LOOP_TIME_FACTOR * args.loop + LOOP_TIME_EXTRA_S if args.loop
             else wall * TIME_FACTOR + TIME_EXTRA_S)
        if m > mem_mib:
            mem_mib = m
            why.append(f"memory from {c['name']}: {est['peak_memory_bytes'] / 2**30:.2f} GiB expected")
        time_s = max(time_s, math.ceil(t))
    if photos:
        mem_mib, time_s = max(mem_mib, PHOTOS_MEM_MIB), max(time_s, PHOTOS_TIME_S)
        why.append(f"{len(photos)} photograph folders: at least {PHOTOS_MEM_MIB} MiB, {PHOTOS_TIME_S // 3600} h")
    if mem_mib == 0:
        mem_mib, time_s = PHOTOS_MEM_MIB, PHOTOS_TIME_S
        why.append("no capture could be planned: the photographs' default request")
    if args.mem:
        mem_mib = args.mem
        why.append("memory from --mem")
    if args.time:
        time_s = args.time * 60
        why.append("time from --time")
    return mem_mib, time_s, why


def slurm_time(seconds: int) -> str:
    minutes = max(1, math.ceil(seconds / 60))
    d, rest = divmod(minutes, 24 * 60)
    return f"{d}-{rest // 60:02d}:{rest % 60:02d}:00"


def submit_slurm(args: argparse.Namespace, out: Path, todo_file: Path, captures: list[dict]) -> str | None:
    """Writes the array script beside the task list, submits it held, writes every capture's `queued` record
    and releases it. Returns the job id (None with --no-submit)."""
    if re.search(r"\s", str(out)):
        die(f"--out {out}: Slurm's #SBATCH lines cannot hold a path with blanks; choose another folder")
    slurm_dir = out / "batch" / "slurm"
    slurm_dir.mkdir(parents=True, exist_ok=True)
    mem_mib, time_s, why = slurm_request(args, captures)
    n = len(captures)
    script = slurm_dir / f"{todo_file.stem}.sbatch"
    lines = [
        "#!/bin/bash",
        f"# scripts/batch.sh's array for {n} captures of {args.manifest.resolve()} ({now_iso()}).",
        *(f"# {w}" for w in why),
        "#SBATCH --job-name=hlr-batch",
        f"#SBATCH --array=1-{n}%{min(args.max_running, n)}",
        "#SBATCH --ntasks=1",
        f"#SBATCH --cpus-per-task={args.cpus}",
        f"#SBATCH --mem={mem_mib}M",
        f"#SBATCH --time={slurm_time(time_s)}",
        f"#SBATCH --output={slurm_dir}/%A_%a.out",
        *(f"#SBATCH {a}" for a in args.sbatch_arg),
        "# Each task is one line of the list: the SLURM_ARRAY_TASK_ID-th capture.",
        f"exec {shlex.quote(sys.executable)} {shlex.quote(str(HERE / 'batch.py'))} task "
        f"--todo {shlex.quote(str(todo_file))} --index \"$SLURM_ARRAY_TASK_ID\"",
    ]
    script.write_text("\n".join(lines) + "\n")
    say(f"wrote {script}: {n} tasks, --mem={mem_mib}M --time={slurm_time(time_s)} --cpus-per-task={args.cpus}")
    if args.no_submit:
        say(f"not submitted (--no-submit): sbatch {script}")
        return None
    if not shutil.which("sbatch"):
        die("sbatch not found: install Slurm's client (Debian: slurm-client) or use --local N")
    p = subprocess.run(["sbatch", "--parsable", "--hold", str(script)], capture_output=True, text=True)
    if p.returncode != 0:
        die(f"sbatch {script} failed ({p.returncode}): {p.stderr.strip()}")
    job = p.stdout.strip().split(";")[0]
    for i, c in enumerate(captures, start=1):
        old = rec.read_status(out, c["name"]) or {}
        rec.write_status(out, {
            "name": c["name"], "capture": c["path"], "kind": c["kind"], "status": "queued",
            "slurm_job": f"{job}_{i}", "submitted": now_iso(), "previous_status": old.get("status"),
        })
    r = subprocess.run(["scontrol", "release", job], capture_output=True, text=True)
    if r.returncode != 0:
        die(f"scontrol release {job} failed ({r.returncode}): {r.stderr.strip()}; the array is held: "
            f"release it with `scontrol release {job}` or cancel it with `scancel {job}`")
    return job


def wait_slurm(job: str) -> None:
    say(f"waiting for Slurm array job {job}")
    misses = 0
    while True:
        p = subprocess.run(["squeue", "-h", "-j", job, "-o", "%i %T"], capture_output=True, text=True)
        if p.returncode == 0 and not p.stdout.strip():
            return
        if p.returncode != 0:
            if "Invalid job id" in p.stderr:
                return
            misses += 1
            if misses > 30:
                die(f"squeue -j {job} keeps failing: {p.stderr.strip()}")
        time.sleep(2)


def report(out: Path, names: list[str]) -> int:
    """Prints where each capture of this batch stands; 1 when any of them failed."""
    failed = []
    for name in names:
        status, why = rec.effective_status(rec.read_status(out, name))
        if status != "ok":
            failed.append((name, status, why))
    ok = len(names) - len(failed)
    say(f"{ok} of {len(names)} captures ok")
    for name, status, why in failed:
        print(f"batch.sh: {name}: {status}: {why} (log: {rec.log_path(out, name)})", file=sys.stderr)
    return 1 if failed else 0


# ---- one capture's task ----------------------------------------------------------------------------------


class StepFailed(Exception):
    """A step of the chain exited non-zero; the message is the step, its exit code and its output's tail."""

    def __init__(self, message: str, exit_code: int):
        super().__init__(message)
        self.exit_code = exit_code


class Chain:
    """Runs a capture's steps one after another, each logged with its command line and measured."""

    def __init__(self, log: Path):
        self.log = log
        self.steps: list[dict] = []
        self.rusage_cpu = 0.0

    def run(self, name: str, cmd: list[str], capture_stdout: bool = False) -> str:
        timing = self.log.with_name(f".{self.log.stem}.time")
        wrapped = [GNU_TIME, "-v", "-o", str(timing), *cmd] if os.access(GNU_TIME, os.X_OK) else cmd
        with self.log.open("a") as log:
            log.write(f"+ {shlex.join(cmd)}\n")
            log.flush()
            before = resource.getrusage(resource.RUSAGE_CHILDREN)
            t0 = time.monotonic()
            p = subprocess.run(wrapped, stdin=subprocess.DEVNULL, stderr=log,
                               stdout=subprocess.PIPE if capture_stdout else log, text=True)
            wall = time.monotonic() - t0
            after = resource.getrusage(resource.RUSAGE_CHILDREN)
            if capture_stdout and p.stdout:
                log.write(p.stdout if p.stdout.endswith("\n") else p.stdout + "\n")
        peak, cpu = None, None
        if wrapped is not cmd and timing.exists():
            text = timing.read_text()
            timing.unlink()
            m = re.search(r"Maximum resident set size \(kbytes\): (\d+)", text)
            peak = int(m.group(1)) * 1024 if m else None
            u = re.search(r"User time \(seconds\): ([\d.]+)", text)
            s = re.search(r"System time \(seconds\): ([\d.]+)", text)
            cpu = float(u.group(1)) + float(s.group(1)) if u and s else None
            with self.log.open("a") as log:
                log.writelines(line for line in text.splitlines(keepends=True) if "Command exited" in line
                               or "terminated by signal" in line)
        if peak is None:
            # Without GNU time: the largest resident set of any child waited for so far (Linux: kB).
            peak = after.ru_maxrss * 1024
        if cpu is None:
            cpu = (after.ru_utime + after.ru_stime) - (before.ru_utime + before.ru_stime)
        self.steps.append({"step": name, "command": cmd, "exit_code": p.returncode, "wall_seconds": wall,
                           "cpu_seconds": cpu, "peak_memory_bytes": peak})
        with self.log.open("a") as log:
            log.write(f"# {name}: exit {p.returncode} in {wall:.1f} s\n")
        if p.returncode != 0:
            raise StepFailed(f"step {name} failed (exit {p.returncode}): {self.error_tail()}", p.returncode)
        return p.stdout if capture_stdout else ""

    def error_tail(self) -> str:
        """The failing step's lines that say what failed (`error`, `failed`, `fatal`: hlr's `error: ...`, a
        script's `step X failed`, glog's `Check failed`) where it printed some, else its last lines."""
        text = self.log.read_text(errors="replace").splitlines()
        start = max(i for i, line in enumerate(text) if line.startswith("+ "))
        out = [line.strip() for line in text[start + 1:]
               if not line.startswith("# ") and "Command exited with non-zero status" not in line]
        errors = [line for line in out if re.search(r"error|failed|fatal", line, re.I)]
        return " | ".join((errors or out)[-3:])[-2000:] or "no output"


def task_main(argv: list[str]) -> int:
    p = argparse.ArgumentParser(prog="batch.py task")
    p.add_argument("--todo", required=True, type=Path)
    p.add_argument("--index", required=True, type=int)
    a = p.parse_args(argv)
    todo = json.loads(a.todo.read_text())
    if not 1 <= a.index <= len(todo["entries"]):
        print(f"batch.py task: --index {a.index}: {a.todo} lists {len(todo['entries'])} captures", file=sys.stderr)
        return 2
    capture = todo["entries"][a.index - 1]
    out = Path(todo["out"])
    name = capture["name"]
    log = rec.log_path(out, name)
    log.parent.mkdir(parents=True, exist_ok=True)
    job = os.environ.get("SLURM_ARRAY_JOB_ID")
    record = {
        "name": name, "capture": capture["path"], "kind": capture["kind"], "status": "running",
        "start": now_iso(), "host": socket.gethostname(), "pid": os.getpid(),
        "slurm_job": f"{job}_{os.environ.get('SLURM_ARRAY_TASK_ID')}" if job else None,
        "mode": f"loop {todo['loop']}" if todo["loop"] else "run", "log": str(log.relative_to(out)),
    }
    rec.write_status(out, record)
    with log.open("a") as f:
        f.write(f"=== {name}: {record['start']} on {record['host']}"
                + (f", Slurm job {record['slurm_job']}" if job else "") + "\n")
    chain = Chain(log)
    t0 = time.monotonic()
    try:
        run_chain(chain, todo, capture, record)
        record.update(status="ok", exit_code=0, error=None)
    except StepFailed as e:
        record.update(status="failed", exit_code=e.exit_code, error=str(e))
    except Exception as e:  # the task's own failure (a disk full, a bug) is the capture's, never silent
        with log.open("a") as f:
            f.write(traceback.format_exc())
        record.update(status="failed", exit_code=1, error=f"batch.py: {type(e).__name__}: {e}")
    record.update(
        end=now_iso(), wall_seconds=time.monotonic() - t0,
        cpu_seconds=sum(s["cpu_seconds"] or 0 for s in chain.steps),
        peak_memory_bytes=max((s["peak_memory_bytes"] or 0 for s in chain.steps), default=None),
        steps=chain.steps,
    )
    rec.write_status(out, record)
    return 0 if record["status"] == "ok" else 1


def run_chain(chain: Chain, todo: dict, capture: dict, record: dict) -> None:
    """The capture's steps (batch.sh --help, "What each capture's task does"), filling `record` on the way."""
    out, hlr, scripts = Path(todo["out"]), todo["hlr"], Path(todo["scripts"])
    name = capture["name"]
    threads = os.environ.get("SLURM_CPUS_PER_TASK") if todo["threads"] and os.environ.get(
        "SLURM_ARRAY_JOB_ID") else todo["threads"]
    thread_flags = ["--threads", str(threads)] if threads else []
    flags = list(todo["hlr_flags"])
    work = out / "batch" / "work" / name
    record["hlr_version"] = subprocess.run([hlr, "--version"], capture_output=True, text=True).stdout.strip()
    ws = Path(capture["path"])
    if capture["kind"] == "photos":
        ws = work / "workspace"
        ws.parent.mkdir(parents=True, exist_ok=True)
        chain.run("reconstruct", [str(scripts / "reconstruct.sh"), "--images", capture["path"], "--workspace",
                                  str(ws), "--hlr", hlr, *thread_flags])
    record["workspace"] = str(ws)
    plan = json.loads(chain.run("plan", [hlr, "run", "--plan", "--json", "--quiet", "--workspace", str(ws),
                                         *flags, *thread_flags], capture_stdout=True))
    record.update({k: plan[k] for k in ("images", "pixels", "mesh_vertices", "mesh_triangles")})
    record["estimate"] = plan["estimate"]
    dest = out / name
    if todo["loop"]:
        loop = work / "loop"
        chain.run("loop", [str(scripts / "loop.sh"), "--workspace", str(ws), "--iterations", str(todo["loop"]),
                           "--out", str(loop), "--hlr", hlr, *thread_flags, "--", *flags])
        last = loop / f"round_{todo['loop']}"
        if dest.exists():
            # An output without an ok record (its record lost): moved aside, then the new one put in its place.
            aside = work / f"previous-{int(time.time())}"
            os.rename(dest, aside)
            os.rename(loop, dest)
            shutil.rmtree(aside)
        else:
            os.rename(loop, dest)
        last = dest / last.name
        record["report"] = str((last / "clean" / "hlr" / "report.html").relative_to(out))
        scores = last / "eval.json"
        if scores.is_file():
            record["rmse_x100"] = json.loads(scores.read_text())["rmse_x100"]["mean"]
    else:
        overwrite = ["--overwrite"] if dest.exists() else []
        chain.run("hlr run", [hlr, "run", "--workspace", str(ws), "--out", str(dest), *overwrite, *flags,
                              *thread_flags])
        record["report"] = str((dest / "hlr" / "report.html").relative_to(out))
        gt = ws / "ground_truth"
        if (gt / "diffuse").is_dir():
            try:
                scores = json.loads(chain.run("eval", [hlr, "eval", "--pred", str(dest), "--gt", str(gt), "--json"],
                                              capture_stdout=True))
                record["rmse_x100"] = scores["rmse_x100"]["mean"]
            except StepFailed as e:
                # The output is whole; only its score is missing.
                record["eval_error"] = str(e)


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
