"""What `hlr run` prints for a person to read: no terminal escape codes when stderr is not a terminal (a pipe, a
log file), and without `-v` only its one-line start, the progress bar (drawn on terminals only) and the summary;
the solver's INFO lines are shown with `-v`."""

from __future__ import annotations

import os
import re
import subprocess

import pytest

from conftest import run_hlr

# A tracing line: "2026-12-24T15:00:00.123456Z  INFO message" (level after the timestamp).
LOG_LINE = re.compile(r"^\S+Z\s+(TRACE|DEBUG|INFO|WARN|ERROR)\s")


@pytest.fixture(scope="module")
def tiny_ws(hlr, tmp_path_factory):
    ws = tmp_path_factory.mktemp("logs") / "ws"
    run_hlr(hlr, "synth", "--out", ws, "--views", 4, "--width", 160, "--height", 200, "--seed", 5, "--quiet")
    return ws


def run_piped(hlr, ws, out, *flags) -> bytes:
    """`hlr run ... 2>&1 | cat`: stdout and stderr into one pipe, with NO_COLOR unset."""
    env = {k: v for k, v in os.environ.items() if k not in ("NO_COLOR", "RUST_LOG")}
    p = subprocess.run([str(hlr), *flags, "run", "--workspace", str(ws), "--out", str(out), "--max-iters", "100"],
                       stdout=subprocess.PIPE, stderr=subprocess.STDOUT, env=env, timeout=300)
    assert p.returncode == 0, p.stdout.decode(errors="replace")
    return p.stdout


def test_run_through_a_pipe_is_plain_text_and_quiet_without_v(hlr, tiny_ws, tmp_path):
    plain = run_piped(hlr, tiny_ws, tmp_path / "a")
    assert b"\x1b" not in plain, plain[:2000]
    lines = plain.decode().splitlines()
    assert [l for l in lines if LOG_LINE.match(l)] == [], plain.decode()
    assert lines[0].startswith("hlr: sparse layout: 4 images"), lines[0]
    assert lines[-1].split() == ["output", str(tmp_path / "a")], lines  # the summary ends the output

    verbose = run_piped(hlr, tiny_ws, tmp_path / "b", "-v")
    assert b"\x1b" not in verbose, verbose[:2000]
    levels = {m.group(1) for l in verbose.decode().splitlines() if (m := LOG_LINE.match(l))}
    assert {"INFO", "DEBUG"} <= levels, verbose.decode()[:3000]
    # -v adds the log lines and nothing else: the same start line and summary, line by line.
    rest = [l for l in verbose.decode().splitlines() if not LOG_LINE.match(l)]
    assert [l.split()[0] for l in rest] == [l.split()[0] for l in lines], (rest, lines)
