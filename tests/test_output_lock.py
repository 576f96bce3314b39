"""One writer per output: two `hlr run` on one O, a killed run's partial taken over, `hlr report` and
`scripts/loop.sh` under the same kind of lock. Each case: exactly one command writes, the other stops at once
naming it, and what is at O is whole and the writer's."""

from __future__ import annotations

import fcntl
import json
import os
import random
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from conftest import REPO, run_hlr
from test_run import tree_hash


@pytest.fixture(scope="module")
def tiny_ws(hlr, tmp_path_factory):
    ws = tmp_path_factory.mktemp("lock") / "ws"
    run_hlr(hlr, "synth", "--out", ws, "--views", 4, "--width", 120, "--height", 160, "--seed", 8,
            "--triangles", 8000, "--quiet")
    return ws


RUN = ("--max-iters", "40", "--quiet")
# Two flag sets whose outputs differ: which run's output is at O shows in its settings and its images.
FLAGS = {"default": (), "ratio0": ("--ratio-weight", "0")}


def run_cmd(hlr, ws, out, flags, *extra):
    return [str(hlr), "run", "--workspace", str(ws), "--out", str(out), *RUN, *FLAGS[flags], *extra]


def images_hash(out: Path) -> dict:
    return tree_hash(out / "images")


def leftovers(out: Path) -> list[str]:
    """What a run may leave beside O: nothing but O itself."""
    return sorted(p.name for p in out.parent.iterdir() if p.name.startswith(out.name + "."))


@pytest.fixture(scope="module")
def references(hlr, tiny_ws, tmp_path_factory):
    """Each flag set's output made alone, and how long a run takes."""
    root = tmp_path_factory.mktemp("refs")
    refs, took = {}, []
    for name in FLAGS:
        t0 = time.time()
        subprocess.run(run_cmd(hlr, tiny_ws, root / name, name), check=True)
        took.append(time.time() - t0)
        refs[name] = images_hash(root / name)
    assert refs["default"] != refs["ratio0"], "the two flag sets must give different images"
    return refs, min(took)


def wait_both(procs):
    """Waits for every process; returns each one's exit time."""
    ended = [None] * len(procs)
    deadline = time.time() + 120
    while any(e is None for e in ended):
        for i, p in enumerate(procs):
            if ended[i] is None and p.poll() is not None:
                ended[i] = time.time()
        assert time.time() < deadline, "a run did not end in 120 s"
        time.sleep(0.005)
    return ended


def test_two_runs_on_one_output_one_writes_the_other_stops_naming_it(hlr, tiny_ws, references, tmp_path):
    refs, full = references
    rng = random.Random(36)
    before = tree_hash(tiny_ws)
    winners = {"first": 0, "second": 0}
    for i in range(20):
        out = tmp_path / f"o{i}"
        flags = [rng.choice(list(FLAGS)), rng.choice(list(FLAGS))] if i % 2 else ["default", "default"]
        extra = ()
        if i % 3 == 0:
            # An O already there and both runs asked to replace it.
            subprocess.run(run_cmd(hlr, tiny_ws, out, "ratio0"), check=True)
            extra = ("--overwrite",)
        offset = rng.uniform(0.0, 0.4 * full)
        procs, started = [], []
        for k in range(2):
            if k == 1:
                time.sleep(offset)
            started.append(time.time())
            procs.append(subprocess.Popen(run_cmd(hlr, tiny_ws, out, flags[k], *extra),
                                          stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True))
        ended = wait_both(procs)
        codes = [p.returncode for p in procs]
        errs = [p.stderr.read() for p in procs]
        for p in procs:
            p.stdout.close()
            p.stderr.close()
        assert sorted(codes) == [0, 1], f"try {i} (offset {offset:.2f} s): exit codes {codes}\n{errs}"
        w = codes.index(0)
        loser = 1 - w
        msg = errs[loser]
        assert f"pid {procs[w].pid}," in msg and "started 20" in msg and str(out) in msg, f"try {i}: {msg}"
        assert "another command is writing this output" in msg, msg
        assert ended[loser] - started[loser] < 1.0, f"try {i}: the refused run took {ended[loser] - started[loser]:.2f} s"
        # O is whole and the winner's: its settings and its images.
        report = json.loads((out / "hlr/report.json").read_text())
        ratio = report["settings"]["ratio_weight"]
        assert (ratio == 0) == (flags[w] == "ratio0"), f"try {i}: ratio_weight {ratio} for {flags[w]}"
        assert images_hash(out) == refs[flags[w]], f"try {i}: O's images are not the winner's"
        assert leftovers(out) == [], f"try {i}: left beside O: {leftovers(out)}"
        winners["first" if w == 0 else "second"] += 1
    assert tree_hash(tiny_ws) == before
    print(f"\nwinners: {winners}")


def test_a_killed_runs_partial_is_taken_over_by_the_next_run(hlr, tiny_ws, references, tmp_path):
    refs, _ = references
    out = tmp_path / "o"
    partial = out.with_name("o.partial")
    p = subprocess.Popen(run_cmd(hlr, tiny_ws, out, "default"), stdout=subprocess.DEVNULL,
                         stderr=subprocess.DEVNULL)
    deadline = time.time() + 60
    while not (partial / "hlr").is_dir():
        assert p.poll() is None, "the run ended before it wrote anything"
        assert time.time() < deadline
        time.sleep(0.005)
    p.send_signal(signal.SIGKILL)
    p.wait(timeout=30)
    # The killed run left its partial and its lock file, but not the lock: the kernel released it.
    assert partial.is_dir() and out.with_name("o.lock").is_file() and not out.exists()
    r = run_hlr(hlr, "run", "--workspace", tiny_ws, "--out", out, *RUN[:2])
    assert "left by an interrupted run" in r.stderr, r.stderr
    assert images_hash(out) == refs["default"]
    assert leftovers(out) == []


def hold_lock(path: Path, line: str):
    """Takes the lock of an output as another program would (flock(2), what flock(1) takes too)."""
    f = open(path, "a+")
    fcntl.flock(f, fcntl.LOCK_EX | fcntl.LOCK_NB)
    f.truncate(0)
    f.write(line + "\n")
    f.flush()
    return f


def test_report_and_run_take_the_same_lock(hlr, tiny_ws, references, tmp_path):
    out = tmp_path / "o"
    run_hlr(hlr, "run", "--workspace", tiny_ws, "--out", out, *RUN)
    before = tree_hash(out)
    holder = hold_lock(tmp_path / "o.lock", f"test holder, pid {os.getpid()}, started 2026-12-24T00:00:00Z")
    try:
        t0 = time.time()
        rep = run_hlr(hlr, "report", str(out), check=False)
        assert rep.returncode != 0 and f"pid {os.getpid()}" in rep.stderr and str(out) in rep.stderr, rep.stderr
        again = run_hlr(hlr, "run", "--workspace", tiny_ws, "--out", out, "--overwrite", *RUN, check=False)
        assert again.returncode != 0 and "test holder" in again.stderr, again.stderr
        assert time.time() - t0 < 2.0
        assert tree_hash(out) == before
    finally:
        holder.close()
    run_hlr(hlr, "report", str(out))
    assert (out / "hlr/report.html").is_file() and leftovers(out) == []


def test_loop_sh_refuses_a_second_loop_on_one_folder_naming_it(hlr, tiny_ws, tmp_path):
    loop = tmp_path / "loop"
    loop.mkdir()
    holder = hold_lock(loop / ".lock", f"loop.sh, pid {os.getpid()}, started 2026-12-24T00:00:00Z")
    try:
        env = dict(os.environ, HLR_BIN=str(hlr), PYTHON=sys.executable)
        t0 = time.time()
        p = subprocess.run([str(REPO / "scripts/loop.sh"), "--workspace", str(tiny_ws), "--out", str(loop),
                            "--iterations", "1"], capture_output=True, text=True, env=env, timeout=60)
        assert p.returncode != 0, p.stderr
        assert "another loop.sh is running" in p.stderr and f"pid {os.getpid()}" in p.stderr, p.stderr
        assert time.time() - t0 < 5.0
        assert sorted(x.name for x in loop.iterdir()) == [".lock"]
    finally:
        holder.close()
