"""`scripts/evaluate.py`, which makes the tables of EVALUATION.md, on one tiny capture: every row it is asked for
comes out with its scores, and the scores behave as the rows say (a denoise raises the input's SSIM and leaves its
highlights; the default beats its input)."""

from __future__ import annotations

import os
import subprocess
import sys

import pytest

from conftest import REPO


def table_rows(markdown: str) -> dict[str, list[float]]:
    """The first table's rows: method name -> its numbers (RMSEx100 mean, median, SSIM mean, ...)."""
    rows = {}
    for line in markdown.splitlines():
        cells = [c.strip() for c in line.strip().strip("|").split("|")]
        if len(cells) == 9 and cells[0] not in ("method", "---"):
            try:
                rows[cells[0]] = [float(c) for c in cells[1:]]
            except ValueError:
                continue
    return rows


@pytest.fixture(scope="module")
def tables(hlr, tmp_path_factory) -> dict[str, list[float]]:
    out = tmp_path_factory.mktemp("evaluate")
    p = subprocess.run(
        [sys.executable, str(REPO / "scripts/evaluate.py"), "--out", str(out), "--seeds", "1", "--lights", "warm",
         "--width", "150", "--height", "200", "--ppv", "17", "--coarse-row", "--denoised-rows", "--oracle"],
        capture_output=True, text=True, timeout=900, env=os.environ | {"HLR_BIN": str(hlr)})
    assert p.returncode == 0, p.stderr[-3000:]
    print(p.stdout)
    return table_rows(p.stdout)


def row(tables, prefix: str) -> list[float]:
    found = [v for k, v in tables.items() if k.startswith(prefix)]
    assert len(found) == 1, f"one row starting {prefix!r} in {list(tables)}"
    return found[0]


def test_every_row_asked_for_is_in_the_table(tables):
    for prefix in ("do-nothing (input)", "Ours M. (stage 1)", "Ours D. (stage 2)", "default, diffuse on the input mesh",
                   "input, NL-means denoised", "Ours D., NL-means denoised", "perfect removal, noise kept"):
        rmse, ssim = row(tables, prefix)[0], row(tables, prefix)[2]
        assert 0 < rmse < 20 and 0 < ssim <= 1, prefix


def test_the_rows_behave_as_they_say(tables):
    inp, default = row(tables, "do-nothing (input)"), row(tables, "Ours D. (stage 2)")
    denoised_input, oracle = row(tables, "input, NL-means denoised"), row(tables, "perfect removal, noise kept")
    assert default[0] < inp[0]
    # The denoise takes noise, not highlights: SSIM up, RMSE still far above a removal's.
    assert denoised_input[2] > inp[2]
    assert denoised_input[0] > default[0] and denoised_input[0] > 0.8 * inp[0]
    assert oracle[0] < default[0]
