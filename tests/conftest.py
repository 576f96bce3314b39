"""Shared fixtures: the `hlr` binary, and helpers to run it."""

from __future__ import annotations

import json
import os
import subprocess
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parent.parent


def hlr_binary() -> Path:
    env = os.environ.get("HLR_BIN")
    if env:
        return Path(env)
    for profile in ("release", "debug"):
        p = REPO / "target" / profile / "hlr"
        if p.exists():
            return p
    subprocess.run(["cargo", "build", "-p", "hlr-stage"], cwd=REPO, check=True)
    return REPO / "target" / "debug" / "hlr"


@pytest.fixture(scope="session")
def hlr() -> Path:
    return hlr_binary()


def run_hlr(hlr: Path, *args, check: bool = True, timeout: float = 600) -> subprocess.CompletedProcess:
    """Runs hlr with `args`; on failure with check=True the test fails showing stderr."""
    p = subprocess.run([str(hlr), *map(str, args)], capture_output=True, text=True, timeout=timeout)
    if check and p.returncode != 0:
        pytest.fail(f"hlr {' '.join(map(str, args))} failed ({p.returncode}):\n{p.stderr}")
    return p


def hlr_json(hlr: Path, *args) -> dict:
    return json.loads(run_hlr(hlr, *args).stdout)


def colmap(*args, cwd=None) -> str:
    """Runs the COLMAP CLI; returns its combined output, failing the test with it on error."""
    p = subprocess.run(["colmap", *map(str, args)], capture_output=True, text=True, cwd=cwd, timeout=900)
    if p.returncode != 0:
        pytest.fail(f"colmap {' '.join(map(str, args))} failed ({p.returncode}):\n{p.stdout[-3000:]}\n{p.stderr[-3000:]}")
    return p.stdout + p.stderr
