"""`hlr run --plan`: it reads the workspace as the run does and writes nothing, it counts what the run reads, and
its peak-memory estimate is within 30 % of the peak the run then takes (the maximum resident set of that one
process, from wait4), on three sizes small enough for CI."""

from __future__ import annotations

import hashlib
import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from conftest import run_hlr

# (views, width, height): about 0.1, 2.5 and 5.8 Mpixel, within the sizes BENCHMARKS.md's fit was measured on.
# 6 × 400×300 is left out: its measured peak moves by a fifth from run to run (the estimate 0.75-0.94 of it), more
# than at the larger sizes, where the fixed part weighs less.
SIZES = [(4, 200, 150), (8, 640, 480), (12, 800, 600)]
THREADS = min(4, os.cpu_count() or 1)


def tree(root: Path) -> dict:
    return {str(p.relative_to(root)): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(root.rglob("*")) if p.is_file()}


# Run by a fresh, small interpreter: Linux starts a child's maximum resident set at its parent's at the fork
# (the copied page tables count, and exec keeps the high-water mark), so a child of pytest, grown to hundreds of
# MiB by the tests before, would report pytest's size instead of its own.
_PEAK_OF_CHILD = (
    "import os, subprocess, sys\n"
    "p = subprocess.Popen(sys.argv[1:], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)\n"
    "_, status, usage = os.wait4(p.pid, 0)\n"
    "print(os.waitstatus_to_exitcode(status), usage.ru_maxrss)\n"
)


def peak_rss_bytes(cmd: list[str]) -> tuple[int, int]:
    """(exit status, maximum resident set in bytes) of `cmd` alone (wait4's rusage of that child only, forked
    by a small interpreter so that its count starts from that interpreter's size, not pytest's)."""
    out = subprocess.run([sys.executable, "-c", _PEAK_OF_CHILD, *cmd], capture_output=True, text=True, check=True)
    rc, kib = out.stdout.split()
    return int(rc), int(kib) * 1024


@pytest.mark.parametrize("views,width,height", SIZES)
def test_memory_estimate_within_30_percent(hlr, tmp_path, views, width, height):
    ws = tmp_path / "ws"
    run_hlr(hlr, "synth", "--out", ws, "--views", views, "--width", width, "--height", height, "--quiet")
    before = tree(ws)
    plan = json.loads(run_hlr(hlr, "run", "--plan", "--json", "--workspace", ws, "--threads", THREADS).stdout)
    assert tree(ws) == before and sorted(p.name for p in tmp_path.iterdir()) == ["ws"], "the plan wrote something"
    inspect = json.loads(run_hlr(hlr, "inspect", "--workspace", ws, "--json").stdout)
    assert plan["images"] == views and plan["pixels"] == views * width * height
    assert plan["largest_image"] == [width, height] and plan["threads"] == THREADS
    assert plan["mesh_vertices"] == inspect["mesh"]["num_vertices"]
    assert plan["mesh_triangles"] == inspect["mesh"]["num_faces"]
    assert plan["image_bytes"] == sum(p.stat().st_size for p in (ws / "images").iterdir())
    est = plan["estimate"]
    assert est["cpu_seconds"] > 0 and est["wall_seconds"] <= est["cpu_seconds"]
    rc, peak = peak_rss_bytes([str(hlr), "run", "--workspace", str(ws), "--out", str(tmp_path / "out"),
                               "--threads", str(THREADS), "--quiet"])
    assert rc == 0
    ratio = est["peak_memory_bytes"] / peak
    print(f"\n{views} x {width}x{height}, {THREADS} threads: estimated {est['peak_memory_bytes'] / 2**20:.0f} MiB, "
          f"measured {peak / 2**20:.0f} MiB ({ratio:.2f}x)")
    assert 0.7 <= ratio <= 1.3, f"estimate {est['peak_memory_bytes']} B against a measured peak of {peak} B"


def test_plan_refuses_what_the_run_refuses(hlr, tmp_path):
    ws = tmp_path / "ws"
    run_hlr(hlr, "synth", "--out", ws, "--views", 3, "--width", 120, "--height", 90, "--quiet")
    text = run_hlr(hlr, "run", "--plan", "--workspace", ws).stdout
    assert "expected" in text and "peak memory" in text
    # A single-image method needs no mesh; the fit does not cover it and says so.
    p = run_hlr(hlr, "run", "--plan", "--json", "--workspace", ws, "--method", "yang2010")
    single = json.loads(p.stdout)
    assert single["mesh"] is None and single["mesh_vertices"] == 0
    assert any("yang2010" in c for c in single["model"]["caveats"]) and "yang2010" in p.stderr
    # A missing image and a truncated model fail the plan naming the file, as they fail the run.
    (ws / "images" / "cam01.png").rename(tmp_path / "aside.png")
    p = run_hlr(hlr, "run", "--plan", "--workspace", ws, check=False)
    assert p.returncode == 1 and "cam01.png: image file does not exist" in p.stderr
    (tmp_path / "aside.png").rename(ws / "images" / "cam01.png")
    images_bin = ws / "sparse" / "0" / "images.bin"
    images_bin.write_bytes(images_bin.read_bytes()[:50])
    p = run_hlr(hlr, "run", "--plan", "--workspace", ws, check=False)
    assert p.returncode == 1 and "images.bin" in p.stderr
    # Without --plan the run needs --out.
    p = run_hlr(hlr, "run", "--workspace", ws, check=False)
    assert p.returncode != 0 and "--out" in p.stderr
