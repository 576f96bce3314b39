"""Reliability: runs killed mid-way, a full disk, determinism across threads and runs, hostile names and
counts, a locked database, degenerate meshes. Each case: a clear error or a whole result, never a half output,
never a change to the input."""

from __future__ import annotations

import os
import random
import shutil
import signal
import sqlite3
import struct
import subprocess
import time
from pathlib import Path

import numpy as np
import pycolmap
import pytest

from conftest import run_hlr
from test_run import copy_ws, refused, tree_hash


@pytest.fixture(scope="module")
def tiny_ws(hlr, tmp_path_factory):
    ws = tmp_path_factory.mktemp("rel") / "ws"
    run_hlr(hlr, "synth", "--out", ws, "--views", 4, "--width", 160, "--height", 200, "--seed", 5,
            "--triangles", 20000, "--quiet")
    return ws


RUN = ("--max-iters", "60", "--quiet")


def output_is_whole_or_absent(out: Path, names: list[str]) -> bool:
    if not out.exists():
        return True
    return all((out / "images" / n).is_file() for n in names) and (out / "hlr/report.json").is_file()


def test_killed_runs_leave_whole_output_or_none(hlr, tiny_ws, tmp_path):
    names = sorted(p.name for p in (tiny_ws / "images").iterdir())
    before = tree_hash(tiny_ws)
    t0 = time.time()
    run_hlr(hlr, "run", "--workspace", tiny_ws, "--out", tmp_path / "probe", *RUN)
    full = time.time() - t0
    rng = random.Random(11)
    outcomes = {"complete": 0, "absent": 0}
    for i in range(20):
        out = tmp_path / f"o{i}"
        p = subprocess.Popen([str(hlr), "run", "--workspace", str(tiny_ws), "--out", str(out), *RUN],
                             stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        time.sleep(rng.uniform(0.0, full * 1.1))
        p.send_signal(signal.SIGINT if i % 2 else signal.SIGKILL)
        p.wait(timeout=60)
        assert output_is_whole_or_absent(out, names), f"try {i}: half an output in {out}"
        outcomes["complete" if out.exists() else "absent"] += 1
        # The next run cleans up the .partial a killed run left and completes.
        if i % 5 == 0:
            run_hlr(hlr, "run", "--workspace", tiny_ws, "--out", out, "--overwrite", *RUN)
            assert output_is_whole_or_absent(out, names) and out.exists()
            assert not out.with_name(out.name + ".partial").exists()
    assert tree_hash(tiny_ws) == before
    print(f"\nkilled runs: {outcomes}")
    assert outcomes["absent"] > 0


@pytest.mark.skipif(os.geteuid() != 0, reason="mounting a tmpfs needs root")
def test_full_disk_gives_a_clear_error_and_no_output(hlr, tiny_ws, tmp_path):
    disk = tmp_path / "small"
    disk.mkdir()
    if subprocess.run(["mount", "-t", "tmpfs", "-o", "size=600k", "tmpfs", str(disk)]).returncode != 0:
        pytest.skip("cannot mount a tmpfs here")
    try:
        p = run_hlr(hlr, "run", "--workspace", tiny_ws, "--out", disk / "o", *RUN, check=False)
        assert p.returncode != 0
        assert "No space left" in p.stderr, p.stderr
        assert list(disk.iterdir()) == [], "a half output was left on the full disk"
    finally:
        subprocess.run(["umount", str(disk)])


def test_same_output_with_one_and_two_threads_and_across_runs(hlr, tiny_ws, tmp_path):
    outs = []
    for k, threads in enumerate((1, 2, 2)):
        out = tmp_path / f"t{k}"
        run_hlr(hlr, "run", "--workspace", tiny_ws, "--out", out, "--threads", threads, *RUN)
        outs.append(out)
    files = sorted(str(p.relative_to(outs[0])) for p in (outs[0] / "images").rglob("*") if p.is_file())
    files += sorted(str(p.relative_to(outs[0])) for p in (outs[0] / "hlr").rglob("*.exr"))
    assert files
    for f in files:
        a = (outs[0] / f).read_bytes()
        assert a == (outs[1] / f).read_bytes(), f"{f}: 1 vs 2 threads differ"
        assert a == (outs[2] / f).read_bytes(), f"{f}: two runs differ"


@pytest.mark.parametrize("bad", ["../escape.png", "/tmp/abs.png"])
def test_unsafe_image_names_are_refused(hlr, tiny_ws, tmp_path, bad):
    ws = copy_ws(tiny_ws, tmp_path / "ws")
    rec = pycolmap.Reconstruction(str(ws / "sparse/0"))
    im = next(iter(rec.images.values()))
    im.name = bad
    rec.write(str(ws / "sparse/0"))
    refused(hlr, ws, tmp_path / "o", ("unsafe name",))
    assert not (tmp_path / "escape.png").exists()


def test_output_link_pointing_outside_is_refused(hlr, tiny_ws, tmp_path):
    """A link planted where the run will write (a folder of the .partial tree) must not redirect writes."""
    outside = tmp_path / "outside"
    outside.mkdir()
    out = tmp_path / "o"
    partial = tmp_path / "o.partial"
    # A stale .partial with a link inside: the run removes the stale tree (not the link's target) and goes on.
    partial.mkdir()
    (partial / "images").symlink_to(outside)
    run_hlr(hlr, "run", "--workspace", tiny_ws, "--out", out, *RUN)
    assert list(outside.iterdir()) == []
    assert (out / "images").is_dir() and not (out / "images").is_symlink()


def test_huge_count_fails_fast_under_a_memory_limit(hlr, tiny_ws, tmp_path):
    ws = copy_ws(tiny_ws, tmp_path / "ws")
    (ws / "sparse/0/images.bin").write_bytes(struct.pack("<Q", 1 << 40) + b"\x00" * 92)
    t = time.time()
    p = subprocess.run(f"ulimit -v 400000; exec {hlr} inspect --workspace {ws} --json", shell=True,
                       capture_output=True, text=True, timeout=60)
    assert p.returncode != 0 and "images.bin" in p.stderr and "panicked" not in p.stderr, p.stderr
    assert time.time() - t < 5


def test_locked_database_is_retried_then_a_clear_error(hlr, tiny_ws, tmp_path):
    ws = copy_ws(tiny_ws, tmp_path / "ws")
    con = sqlite3.connect(ws / "database.db", isolation_level=None)
    con.execute("PRAGMA locking_mode=EXCLUSIVE")
    con.execute("BEGIN EXCLUSIVE")
    try:
        t = time.time()
        p = run_hlr(hlr, "inspect", "--workspace", ws, "--json", check=False)
        waited = time.time() - t
    finally:
        con.execute("ROLLBACK")
        con.close()
    assert p.returncode != 0 and "database.db" in p.stderr and "locked" in p.stderr, p.stderr
    assert waited > 1.0  # retried for a while before giving up
    run_hlr(hlr, "inspect", "--workspace", ws, "--json")  # and fine once COLMAP lets go


def read_exr_values(path: Path) -> np.ndarray:
    # imageio (brought by scikit-image) reads EXR through the system's FreeImage, which Debian's COLMAP package
    # depends on (libfreeimage3), so this reader is independent of hlr's own EXR code.
    import imageio.v3 as iio
    return np.asarray(iio.imread(path))


def test_degenerate_mesh_gives_no_nan(hlr, tiny_ws, tmp_path):
    """Zero-area and duplicate faces, unreferenced vertices, flipped faces: handled, never NaN in an output."""
    from test_synth import read_ply
    ws = copy_ws(tiny_ws, tmp_path / "ws")
    v, f = read_ply(ws / "dense/meshed-poisson.ply")
    extra_v = np.vstack([v, v[:3], [[50.0, 50.0, 50.0]]])  # duplicates and an unreferenced far vertex
    n = len(v)
    faces = np.vstack([
        f,
        f[:200],                                  # duplicate faces
        f[200:400][:, ::-1],                      # flipped copies (non-manifold edges)
        np.array([[0, 0, 1], [n, n + 1, n + 2]]),  # zero-area faces
    ])
    faces = np.delete(faces, range(1000, 1100), axis=0)  # a hole
    lines = ["ply", "format ascii 1.0", f"element vertex {len(extra_v)}", "property float x", "property float y",
             "property float z", f"element face {len(faces)}", "property list uchar int vertex_indices", "end_header"]
    lines += [" ".join(f"{c:.7g}" for c in p) for p in extra_v] + [f"3 {a} {b} {c}" for a, b, c in faces]
    (ws / "dense/meshed-poisson.ply").write_text("\n".join(lines) + "\n")
    out = tmp_path / "o"
    run_hlr(hlr, "run", "--workspace", ws, "--out", out, *RUN)
    exrs = list((out / "hlr").rglob("*.exr"))
    assert exrs
    for e in exrs:
        assert np.isfinite(read_exr_values(e)).all(), e
