"""A batch folder's records: the manifest as parsed, each capture's status record, and whether it must run again.

Shared by scripts/batch.py (which writes them) and scripts/batch-summary.py (which reads them). Standard library
only, any python3.

Layout of a batch folder DIR (scripts/batch.sh --out DIR):
  DIR/<name>/                 the capture's output: `hlr run`'s workspace (or, with --loop, scripts/loop.sh's loop
                              folder), which appears whole or not at all
  DIR/batch/status/<name>.json  the capture's status record (below), replaced whole (written beside, renamed)
  DIR/batch/logs/<name>.log   every command of the capture's chain and its output, one attempt after another
  DIR/batch/work/<name>/      what the chain makes on the way: the workspace reconstruct.sh makes from a folder of
                              photographs, the loop folder while the loop runs
  DIR/batch/slurm/            the sbatch array scripts, their task lists and Slurm's own output per task
  DIR/index.html              scripts/batch-summary.py's page of every capture, linking their report pages
A capture may therefore not be named `batch` or `index.html`.

A status record is one JSON object: name, capture (the manifest's path), kind (workspace|photos), status (queued,
running, ok or failed; a record left `running` or `queued` by a task that is no longer alive reads as
`interrupted`), exit_code, error (the failing step and the tail of its output), start and end (UTC, ISO 8601),
wall_seconds, cpu_seconds, peak_memory_bytes (the largest of the chain's steps: /usr/bin/time -v where present,
else getrusage), images, pixels, mesh_vertices, mesh_triangles and the estimate (from `hlr run --plan --json`),
rmse_x100 (mean over the views, where the workspace holds ground_truth/), report (the report page, relative to
DIR), hlr_version, host, pid, slurm_job (JOB_TASK under Slurm), steps (each step's command, exit code, wall
seconds and peak memory).
"""

from __future__ import annotations

import json
import os
import re
import shutil
import socket
import subprocess
from pathlib import Path

NAME_RE = re.compile(r"^[A-Za-z0-9][A-Za-z0-9._-]*$")
RESERVED = {"batch", "index.html"}
# A comment starts with `#` at the start of a line or after a blank (a `#` inside a path is kept).
COMMENT_RE = re.compile(r"(^|\s)#.*$")
PHOTO_SUFFIXES = {".jpg", ".jpeg", ".png", ".tif", ".tiff"}


class ManifestError(Exception):
    """A manifest line that cannot be a capture; the message names the file, the line and what is wrong."""


def kind_of(path: Path) -> str | None:
    """`workspace` for a COLMAP workspace (a sparse/ or dense/sparse/ folder), `photos` for a folder of
    photographs (image files directly inside, no sparse model), None otherwise."""
    if (path / "sparse").is_dir() or (path / "dense" / "sparse").is_dir():
        return "workspace"
    if any(p.suffix.lower() in PHOTO_SUFFIXES and p.is_file() for p in path.iterdir()):
        return "photos"
    return None


def parse_manifest(manifest: Path) -> list[dict]:
    """The captures of `manifest`: one a line, `PATH` or `NAME PATH` (whitespace between them; a tab where the
    path holds spaces: `NAME<TAB>PATH`). Blank lines and `#` comments are skipped; relative paths are relative
    to the manifest's folder; NAME defaults to the path's last component. Raises ManifestError."""
    try:
        text = manifest.read_text()
    except OSError as e:
        raise ManifestError(f"{manifest}: cannot read the manifest: {e.strerror}") from None
    captures: list[dict] = []
    seen: dict[str, int] = {}
    for number, raw in enumerate(text.splitlines(), start=1):
        line = COMMENT_RE.sub("", raw).strip()
        if not line:
            continue
        where = f"{manifest}:{number}"
        if "\t" in line:
            name, _, path_text = (part.strip() for part in line.partition("\t"))
        else:
            fields = line.split()
            if len(fields) == 1:
                name, path_text = "", fields[0]
            elif len(fields) == 2:
                name, path_text = fields
            else:
                raise ManifestError(f"{where}: expected `PATH` or `NAME PATH`, got {len(fields)} fields "
                                    "(separate NAME and a path with spaces by a tab)")
        path = Path(path_text).expanduser()
        if not path.is_absolute():
            path = manifest.parent.resolve() / path
        path = Path(os.path.normpath(path))
        name = name or path.name
        if not NAME_RE.match(name) or name in RESERVED:
            raise ManifestError(f"{where}: `{name}` cannot name a capture's output folder (letters, digits, `.`, "
                                "`_`, `-`, not starting with `.`; not `batch` or `index.html`): give a NAME "
                                "before the path")
        if name in seen:
            raise ManifestError(f"{where}: the name `{name}` is already line {seen[name]}'s: give one of them "
                                "a NAME before its path")
        seen[name] = number
        if not path.is_dir():
            raise ManifestError(f"{where}: {path}: no such folder")
        kind = kind_of(path)
        if kind is None:
            raise ManifestError(f"{where}: {path} is neither a COLMAP workspace (no sparse/ or dense/sparse/) "
                                "nor a folder of photographs (no .jpg, .png or .tif inside)")
        captures.append({"name": name, "path": str(path), "kind": kind, "line": number})
    if not captures:
        raise ManifestError(f"{manifest}: no capture in the manifest (one path a line)")
    return captures


def status_path(out: Path, name: str) -> Path:
    return out / "batch" / "status" / f"{name}.json"


def log_path(out: Path, name: str) -> Path:
    return out / "batch" / "logs" / f"{name}.log"


def read_status(out: Path, name: str) -> dict | None:
    """The capture's record, None where there is none (or it is unreadable: the capture then runs again)."""
    try:
        return json.loads(status_path(out, name).read_text())
    except (OSError, ValueError):
        return None


def write_status(out: Path, record: dict) -> None:
    """Writes the record beside its place and renames it there: a reader sees the old record or the new one."""
    path = status_path(out, record["name"])
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    tmp.write_text(json.dumps(record, indent=2) + "\n")
    os.replace(tmp, path)


def _slurm_alive(job: str) -> bool | None:
    """Whether Slurm still holds array task JOB_TASK (pending or running); None where squeue is missing or
    fails (the controller unreachable: the caller cannot tell)."""
    if not shutil.which("squeue"):
        return None
    try:
        p = subprocess.run(["squeue", "-h", "-j", job, "-o", "%T"], capture_output=True, text=True, timeout=30)
    except (OSError, subprocess.TimeoutExpired):
        return None
    if p.returncode != 0:
        # squeue -j of a job the controller has forgotten exits 1 with "Invalid job id specified".
        return False if "Invalid job id" in p.stderr else None
    return bool(p.stdout.strip())


def _slurm_state(job: str) -> str | None:
    """sacct's State of a finished task (OUT_OF_MEMORY, TIMEOUT, CANCELLED, ...), None without accounting."""
    if not shutil.which("sacct"):
        return None
    try:
        p = subprocess.run(["sacct", "-n", "-X", "-P", "-j", job, "-o", "State"], capture_output=True,
                           text=True, timeout=30)
    except (OSError, subprocess.TimeoutExpired):
        return None
    states = p.stdout.split()
    return states[0] if p.returncode == 0 and states else None


def _local_alive(record: dict) -> bool:
    if record.get("host") != socket.gethostname() or not record.get("pid"):
        return False
    try:
        cmdline = Path(f"/proc/{record['pid']}/cmdline").read_bytes()
    except OSError:
        return False
    return b"batch.py" in cmdline


def effective_status(record: dict | None) -> tuple[str, str]:
    """(status, why) of a record as it stands now: a `queued` or `running` record whose task is gone (killed:
    out of memory, past its time, cancelled, the node lost) reads `interrupted`, with sacct's state where
    accounting is on."""
    if record is None:
        return "missing", "no status record"
    status = record.get("status", "missing")
    if status not in ("queued", "running"):
        return status, record.get("error") or ""
    job = record.get("slurm_job")
    if job:
        alive = _slurm_alive(job)
        if alive is None:
            return status, f"Slurm job {job} (squeue cannot tell whether it is still there)"
        if alive:
            return status, f"Slurm job {job}"
        state = _slurm_state(job)
        return "interrupted", f"Slurm job {job} ended without a record" + (f" (sacct: {state})" if state else
                                                                            " (killed: out of memory or time?)")
    if status == "running" and _local_alive(record):
        return status, f"pid {record['pid']} on {record['host']}"
    return "interrupted", "the task ended without writing its record (killed?)"


def needs_run(out: Path, capture: dict) -> tuple[bool, str]:
    """Whether a rerun must run the capture: its record is missing, failed or interrupted, or says ok while its
    output is gone. A capture still queued or running is left to its task."""
    status, why = effective_status(read_status(out, capture["name"]))
    if status == "ok":
        if (out / capture["name"]).is_dir():
            return False, "ok"
        return True, "ok, but its output folder is gone"
    if status in ("queued", "running"):
        return False, f"{status}: {why}"
    return True, status if not why else f"{status}: {why}"
