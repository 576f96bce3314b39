"""O/hlr/report.html in a real headless browser (Debian's chromium): every picture loads, one row per view.

The page's own inline script counts, after the window's 'load' event, the <img> elements and those with
naturalWidth > 0, and writes the counts as JSON into #load-status's data-status attribute; `chromium --dump-dom`
prints the DOM after that script ran, so no driver or debugging protocol is needed. A screenshot is taken too (it
must be a non-empty PNG of the window's size). `hlr report O` must rebuild the same page from the finished run.
"""

from __future__ import annotations

import html
import json
import re
import shutil
import struct
import subprocess
from pathlib import Path

import pytest

from conftest import run_hlr

CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")
pytestmark = pytest.mark.skipif(
    CHROMIUM is None,
    reason="chromium is not installed (Debian: apt-get install chromium, or HLR_APT_EXTRA=chromium scripts/install-deps.sh)",
)

VIEWS = 4
WINDOW = (1400, 2000)


def chromium(user_data: Path, *args: str) -> subprocess.CompletedProcess:
    """Runs headless chromium with no network, no GPU, no profile state outside `user_data`."""
    cmd = [
        CHROMIUM,
        "--headless",
        "--no-sandbox",
        "--disable-gpu",
        "--disable-quic",
        "--no-first-run",
        "--disable-background-networking",
        "--disable-component-update",
        "--disable-sync",
        f"--user-data-dir={user_data}",
        *args,
    ]
    p = subprocess.run(cmd, capture_output=True, text=True, timeout=180)
    if p.returncode != 0:
        pytest.fail(f"chromium failed ({p.returncode}):\n{p.stderr[-3000:]}")
    return p


def load_status(dom: str) -> dict:
    m = re.search(r'id="load-status"[^>]*data-status="([^"]*)"', dom)
    assert m, "the page's load script did not report (no data-status on #load-status)"
    return json.loads(html.unescape(m.group(1)))


def png_size(path: Path) -> tuple[int, int]:
    data = path.read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n", f"{path} is not a PNG"
    return struct.unpack(">II", data[16:24])


@pytest.fixture(scope="module")
def finished_run(hlr, tmp_path_factory) -> Path:
    t = tmp_path_factory.mktemp("report")
    run_hlr(hlr, "synth", "--out", t / "ws", "--views", VIEWS, "--width", 240, "--height", 320, "--quiet")
    run_hlr(hlr, "run", "--workspace", t / "ws", "--out", t / "o", "--max-iters", 50, "--quiet")
    return t / "o"


def check_page(page: Path, tmp: Path) -> dict:
    url = page.resolve().as_uri()
    dom = chromium(tmp / "profile", "--virtual-time-budget=10000", "--dump-dom", url).stdout
    status = load_status(dom)
    assert status["rows"] == VIEWS, status
    # per view: input, highlight-free, specular, GT diffuse, error; then 4 lighting spheres
    assert status["imgs"] == VIEWS * 5 + 4, status
    assert status["loaded"] == status["imgs"], f"some pictures did not load: {status}"
    assert len(re.findall(r'class="view"', dom)) == VIEWS
    assert "<svg" in dom, "no objective plot"
    assert not re.search(r'(src|href)="(https?:)?//', dom), "the page refers to the network"
    return status


def test_report_of_a_run_loads_every_picture_in_chromium(finished_run, tmp_path):
    page = finished_run / "hlr" / "report.html"
    assert page.is_file(), "hlr run wrote no report.html"
    check_page(page, tmp_path)
    shot = tmp_path / "shot.png"
    chromium(
        tmp_path / "profile",
        f"--screenshot={shot}",
        f"--window-size={WINDOW[0]},{WINDOW[1]}",
        page.resolve().as_uri(),
    )
    assert shot.is_file() and shot.stat().st_size > 10_000
    assert png_size(shot) == WINDOW


def test_hlr_report_rebuilds_the_page_whole(hlr, finished_run, tmp_path):
    out = tmp_path / "o"
    shutil.copytree(finished_run, out)
    (out / "hlr" / "report").joinpath("stale.png").write_bytes(b"x")
    p = run_hlr(hlr, "report", out)
    assert p.stdout.strip() == str(out / "hlr" / "report.html")
    assert not (out / "hlr" / "report" / "stale.png").exists(), "the old pictures folder was not replaced"
    assert not list((out / "hlr").glob("*.partial")) and not (out / "hlr" / "report.old").exists()
    check_page(out / "hlr" / "report.html", tmp_path)


def test_thumbnails_made_in_memory_match_those_made_from_the_files(hlr, finished_run, tmp_path):
    """`hlr run` makes the input, highlight-free and specular thumbnails from the images it holds; `hlr report`
    makes them from the files. Both average linear light, so they may differ only by the files' 8-bit rounding."""
    from skimage.io import imread

    out = tmp_path / "o"
    shutil.copytree(finished_run, out)
    run_hlr(hlr, "report", out)
    for view in range(VIEWS):
        for slot in ("input", "highlight-free", "specular"):
            name = f"view{view:03d}-{slot}.png"
            made_in_run = imread(finished_run / "hlr" / "report" / name).astype(int)
            rebuilt = imread(out / "hlr" / "report" / name).astype(int)
            assert made_in_run.shape == rebuilt.shape, name
            diff = abs(made_in_run - rebuilt)
            # One code of the stored file's rounding, doubled on the specular's display gain of 2.
            assert diff.max() <= 3, f"{name}: thumbnails differ by up to {diff.max()} codes"
            assert diff.mean() < 0.5, f"{name}: mean difference {diff.mean():.2f} codes"
            assert made_in_run.max() > 0, f"{name} is black"


def test_hlr_report_refuses_a_folder_that_is_not_a_run(hlr, tmp_path):
    p = run_hlr(hlr, "report", tmp_path, check=False)
    assert p.returncode != 0 and "report.json" in p.stderr
    assert not (tmp_path / "hlr").exists()
