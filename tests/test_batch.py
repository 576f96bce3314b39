"""scripts/batch.sh and scripts/batch-summary.py: a batch of three `hlr synth` captures, one broken on purpose (a
truncated sparse/0/images.bin), run on a one-node Slurm cluster on localhost (tests/slurm_cluster.py) and with
--local 2. The two good captures land whole, the broken one is reported with its error (batch.sh exits 1 naming
it), and after it is fixed a rerun of the same command runs it alone, leaving the good ones' outputs as they were.
"""

from __future__ import annotations

import json
import math
import os
import re
import shutil
import subprocess
from pathlib import Path

import pytest

import slurm_cluster
from conftest import REPO, run_hlr

BATCH = REPO / "scripts" / "batch.sh"
SUMMARY = REPO / "scripts" / "batch-summary.py"
NAMES = ("alpha", "beta", "broken")


@pytest.fixture(scope="module")
def pristine(hlr, tmp_path_factory):
    """Three small captures, made once; each test works on its own copies."""
    root = tmp_path_factory.mktemp("captures")
    for seed, name in enumerate(NAMES, start=1):
        run_hlr(hlr, "synth", "--out", root / name, "--views", 4, "--width", 200, "--height", 150, "--seed", seed,
                "--quiet")
    return root


def make_batch(pristine: Path, root: Path) -> Path:
    """Copies of the captures under `root`, the third broken, and their manifest (with a comment, a blank line,
    a named line)."""
    caps = root / "captures"
    for name in NAMES:
        shutil.copytree(pristine / name, caps / name)
    images_bin = caps / "broken" / "sparse" / "0" / "images.bin"
    images_bin.write_bytes(images_bin.read_bytes()[:100])
    manifest = root / "manifest.txt"
    manifest.write_text("# three captures\ncaptures/alpha\n\ncaptures/beta   # the second\n"
                        "broken captures/broken\n")
    return manifest


def fix(pristine: Path, manifest: Path) -> None:
    shutil.copy(pristine / "broken" / "sparse" / "0" / "images.bin",
                manifest.parent / "captures" / "broken" / "sparse" / "0" / "images.bin")


def batch(hlr, *args, env=None, timeout=300) -> subprocess.CompletedProcess:
    return subprocess.run([str(BATCH), *map(str, args)], capture_output=True, text=True, timeout=timeout,
                          env={**(env or os.environ), "HLR_BIN": str(hlr)})


def record(out: Path, name: str) -> dict:
    return json.loads((out / "batch" / "status" / f"{name}.json").read_text())


def mtimes(folder: Path) -> dict:
    return {str(p.relative_to(folder)): p.stat().st_mtime_ns for p in folder.rglob("*")}


def check_first_pass(p: subprocess.CompletedProcess, out: Path) -> None:
    assert p.returncode == 1, p.stderr
    # batch.sh names the failed capture and its error: the damaged file.
    failed_lines = [x for x in p.stderr.splitlines() if x.startswith("batch.sh: broken: failed")]
    assert failed_lines and "images.bin" in failed_lines[0], p.stderr
    for name in ("alpha", "beta"):
        r = record(out, name)
        assert r["status"] == "ok" and r["exit_code"] == 0, r
        assert (out / name / "hlr" / "report.html").is_file()
        assert not (out / f"{name}.partial").exists()
        assert r["images"] == 4 and r["pixels"] == 4 * 200 * 150 and r["mesh_vertices"] > 100
        assert r["peak_memory_bytes"] > 10 * 2**20 and r["wall_seconds"] > 0
        assert r["rmse_x100"] is not None and 0 < r["rmse_x100"] < 20
        assert r["hlr_version"].startswith("hlr ")
        assert r["start"] <= r["end"]
    r = record(out, "broken")
    assert r["status"] == "failed" and r["exit_code"] != 0
    assert "images.bin" in r["error"], r["error"]
    assert not (out / "broken").exists() and not (out / "broken.partial").exists()
    log = (out / r["log"]).read_text()
    assert "images.bin" in log


def check_summary(out: Path, statuses: dict) -> dict:
    p = subprocess.run([str(SUMMARY), str(out), "--json"], capture_output=True, text=True, timeout=60)
    assert p.returncode == (0 if set(statuses.values()) == {"ok"} else 1), p.stderr
    rows = {r["name"]: r for r in json.loads(p.stdout)["captures"]}
    assert {n: r["status"] for n, r in rows.items()} == statuses
    page = (out / "index.html").read_text()
    for name, status in statuses.items():
        link = f'href="{name}/hlr/report.html"'
        assert (link in page) == (status == "ok"), (name, status)
        if status == "ok":
            assert rows[name]["rmse_x100"] is not None
    text = subprocess.run([str(SUMMARY), str(out), "--no-html"], capture_output=True, text=True, timeout=60).stdout
    for name, status in statuses.items():
        assert re.search(rf"^{name}\s+{status}\b", text, re.M), text
    return rows


def check_rerun(hlr, pristine: Path, manifest: Path, out: Path, args: list, env=None) -> subprocess.CompletedProcess:
    """Fixes the broken capture and reruns: only it runs, and the good outputs keep every file's mtime."""
    fix(pristine, manifest)
    before = {name: mtimes(out / name) for name in ("alpha", "beta")}
    records_before = {name: record(out, name) for name in ("alpha", "beta")}
    todo_before = set((out / "batch" / "todo").iterdir())
    p = batch(hlr, "--manifest", manifest, "--out", out, *args, env=env)
    assert p.returncode == 0, p.stderr
    for name in ("alpha", "beta"):
        assert mtimes(out / name) == before[name], f"{name}'s output was touched by the rerun"
        assert record(out, name) == records_before[name]
        assert f"{name}: ok, left as it is" in p.stderr
    assert record(out, "broken")["status"] == "ok"
    assert (out / "broken" / "hlr" / "report.html").is_file()
    new = set((out / "batch" / "todo").iterdir()) - todo_before
    assert len(new) == 1
    assert [e["name"] for e in json.loads(new.pop().read_text())["entries"]] == ["broken"]
    check_summary(out, {"alpha": "ok", "beta": "ok", "broken": "ok"})
    # A third run has nothing to do.
    p = batch(hlr, "--manifest", manifest, "--out", out, *args, env=env)
    assert p.returncode == 0 and "nothing to run" in p.stderr, p.stderr
    return p


def test_local_batch(hlr, pristine, tmp_path):
    manifest = make_batch(pristine, tmp_path)
    out = tmp_path / "out"
    p = batch(hlr, "--manifest", manifest, "--out", out, "--local", 2, "--", "--max-iters", 300)
    check_first_pass(p, out)
    # Two at a time on this machine: each task got half the cores.
    threads = max(1, (os.cpu_count() or 1) // 2)
    steps = record(out, "alpha")["steps"]
    run_step = next(s for s in steps if s["step"] == "hlr run")
    assert run_step["command"][-2:] == ["--threads", str(threads)] and "--max-iters" in run_step["command"]
    check_summary(out, {"alpha": "ok", "beta": "ok", "broken": "failed"})
    check_rerun(hlr, pristine, manifest, out, ["--local", 2, "--", "--max-iters", 300])


@pytest.fixture(scope="module")
def cluster(tmp_path_factory):
    missing = slurm_cluster.missing_binaries()
    if missing:
        pytest.skip(f"Slurm or munge not installed (missing: {', '.join(missing)}); scripts/install-deps.sh "
                    "installs Debian's slurm-wlm and munge")
    if os.geteuid() != 0:
        pytest.skip("the test cluster runs its daemons as SlurmUser=root: run the tests as root (as CI does)")
    c = slurm_cluster.Cluster(tmp_path_factory.mktemp("slurm"))
    try:
        c.start()
        yield c
    finally:
        c.stop()


def test_slurm_batch(hlr, pristine, tmp_path, cluster):
    manifest = make_batch(pristine, tmp_path)
    out = tmp_path / "out"
    args = ["--slurm", "--wait", "--cpus", 1, "--max-running", 2]
    p = batch(hlr, "--manifest", manifest, "--out", out, *args, env=cluster.env)
    if p.returncode not in (0, 1):
        pytest.fail(f"batch.sh --slurm failed ({p.returncode}):\n{p.stderr}\n{cluster.logs()}")
    check_first_pass(p, out)
    scripts = sorted((out / "batch" / "slurm").glob("*.sbatch"))
    assert len(scripts) == 1
    text = scripts[0].read_text()
    assert "#SBATCH --array=1-3%2" in text and "#SBATCH --cpus-per-task=1" in text
    assert "$SLURM_ARRAY_TASK_ID" in text
    mem = int(re.search(r"#SBATCH --mem=(\d+)M", text).group(1))
    # The request is the largest plan's peak memory with its margin (the broken capture cannot be planned).
    plans = [json.loads(run_hlr(hlr, "run", "--plan", "--json", "--workspace", tmp_path / "captures" / n,
                                "--threads", 1).stdout) for n in ("alpha", "beta")]
    largest = max(pl["estimate"]["peak_memory_bytes"] for pl in plans)
    assert mem == math.ceil(largest * 1.5 / 2**20) + 256
    assert re.search(r"#SBATCH --time=0-00:\d\d:00", text)
    jobs = {record(out, n)["slurm_job"] for n in NAMES}
    assert len(jobs) == 3 and all(re.fullmatch(r"\d+_[123]", j) for j in jobs), jobs
    # Each task ran on its own core count.
    run_step = next(s for s in record(out, "alpha")["steps"] if s["step"] == "hlr run")
    assert run_step["command"][-2:] == ["--threads", "1"]
    check_summary(out, {"alpha": "ok", "beta": "ok", "broken": "failed"})
    check_rerun(hlr, pristine, manifest, out, args, env=cluster.env)
    scripts = sorted((out / "batch" / "slurm").glob("*.sbatch"))
    assert len(scripts) == 2 and any("#SBATCH --array=1-1%1" in s.read_text() for s in scripts)


def test_manifest_errors_name_the_line(hlr, pristine, tmp_path):
    shutil.copytree(pristine / "alpha", tmp_path / "a" / "ws")
    shutil.copytree(pristine / "beta", tmp_path / "b" / "ws")
    (tmp_path / "empty").mkdir()
    cases = {
        "a/ws\nb/ws\n": "manifest.txt:2: the name `ws` is already line 1's",
        "a/ws\nnowhere\n": "manifest.txt:2: " + str(tmp_path / "nowhere") + ": no such folder",
        "empty\n": "manifest.txt:1: " + str(tmp_path / "empty") + " is neither a COLMAP workspace",
        "batch a/ws\n": "manifest.txt:1: `batch` cannot name",
        "x y z\n": "manifest.txt:1: expected `PATH` or `NAME PATH`, got 3 fields",
        "# nothing\n\n": "no capture in the manifest",
    }
    for text, message in cases.items():
        (tmp_path / "manifest.txt").write_text(text)
        p = batch(hlr, "--manifest", tmp_path / "manifest.txt", "--out", tmp_path / "out", "--local", 1)
        assert p.returncode == 2 and message in p.stderr, (text, p.stderr)
        assert not any((tmp_path / "out").glob("*/hlr")), "a refused manifest ran something"
    p = batch(hlr, "--manifest", tmp_path / "manifest.txt", "--out", tmp_path / "out", "--", "--out", "x")
    assert p.returncode == 2 and "--out among the hlr run flags" in p.stderr
