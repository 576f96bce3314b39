"""A workspace whose database pycolmap 4.x (or COLMAP 3.10 and later) wrote, driven by COLMAP 3.8's CLI:
scripts/loop.sh stops at once, before any COLMAP step, naming both versions and the way out (scripts/loop.py),
instead of dying inside COLMAP with "SQL logic error"."""

from __future__ import annotations

import os
import re
import shutil
import subprocess
import sys
import time

import pytest

from conftest import REPO, run_hlr

HAVE_COLMAP = shutil.which("colmap") is not None


def colmap_minor() -> tuple[int, int] | None:
    if not HAVE_COLMAP:
        return None
    p = subprocess.run(["colmap", "-h"], capture_output=True, text=True)
    m = re.match(r"COLMAP (\d+)\.(\d+)", p.stdout + p.stderr)
    return (int(m.group(1)), int(m.group(2))) if m else None


VERSION = colmap_minor()


@pytest.mark.skipif(VERSION is None or VERSION >= (3, 10), reason="needs COLMAP 3.8-3.9 (the 3.8 database schema)")
def test_loop_sh_on_a_colmap4_workspace_stops_before_colmap_naming_both_versions(hlr, tmp_path):
    ws = tmp_path / "ws4"
    run_hlr(hlr, "synth", "--out", ws, "--views", 4, "--width", 120, "--height", 160, "--format", "colmap4",
            "--quiet")
    info = run_hlr(hlr, "inspect", "--workspace", ws, "--json").stdout
    assert '"schema": "4.x"' in info
    env = dict(os.environ, HLR_BIN=str(hlr), PYTHON=sys.executable)
    # Twice, the faster counted: the refusal takes 0.3-0.7 s here, and a moment's load on the 2 shared cores
    # must not fail the test.
    seconds = []
    for _ in range(2):
        t0 = time.time()
        p = subprocess.run([str(REPO / "scripts/loop.sh"), "--workspace", str(ws), "--out", str(tmp_path / "L"),
                            "--iterations", "1"], capture_output=True, text=True, env=env, timeout=60)
        seconds.append(time.time() - t0)
        assert p.returncode == 2, p.stderr
    assert min(seconds) < 1.0, seconds
    assert "4.x database schema" in p.stderr and f"COLMAP {VERSION[0]}.{VERSION[1]}" in p.stderr, p.stderr
    assert f"scripts/loop.py --workspace {ws} --iterations 1" in p.stderr, p.stderr
    assert "+ colmap" not in p.stderr and "SQL logic error" not in p.stderr
    assert not list((tmp_path / "L").glob("round_*"))
