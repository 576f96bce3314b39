"""`scripts/evaluate.py --suite` on a reduced suite (one tiny capture per family): every family produces its row and
its per-capture figures, and the removable share is right where it is known (the perfect removal itself removes
100 % of the removable error, the input itself 0 %, and changes nothing)."""

from __future__ import annotations

import importlib.util
import json
import os
import subprocess
import sys

import pytest

from conftest import REPO


def evaluate_module(hlr):
    spec = importlib.util.spec_from_file_location("evaluate", REPO / "scripts/evaluate.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    module.HLR = hlr
    return module


@pytest.fixture(scope="module")
def suite(hlr, tmp_path_factory):
    out = tmp_path_factory.mktemp("suite")
    p = subprocess.run(
        [sys.executable, str(REPO / "scripts/evaluate.py"), "--suite", "--suite-seeds", "1", "--suite-size", "tiny",
         "--out", str(out), "--json", str(out / "suite.json")],
        capture_output=True, text=True, timeout=900, env=os.environ | {"HLR_BIN": str(hlr)})
    assert p.returncode == 0, p.stderr[-3000:]
    print(p.stdout)
    return out, p.stdout, json.loads((out / "suite.json").read_text())


def test_every_family_has_its_row_and_its_capture(suite, hlr):
    _, markdown, report = suite
    families = list(evaluate_module(hlr).SUITE_FAMILIES)
    assert len(families) >= 6
    assert list(report["families"]) == families
    assert [c["family"] for c in report["captures"]] == families
    rows = [line.split("|")[1].strip() for line in markdown.splitlines() if line.startswith("| ")]
    for fam in families:
        assert fam in rows, fam
        r = report["families"][fam]
        assert r["captures"] == 1
        assert 0 < r["input_rmse_x100"] < 30 and 0 < r["ssim"] <= 1 and 0 < r["input_ssim"] <= 1
        assert r["perfect_rmse_x100"] <= r["input_rmse_x100"] + 1e-9
        assert 0 <= r["changed_percent"] <= 100 and r["mean_abs_change_codes"] >= 0
    # The matte family has nothing to remove: its perfect removal is its input, its share is left out.
    matte = report["families"]["matte"]
    assert abs(matte["perfect_rmse_x100"] - matte["input_rmse_x100"]) < 1e-9
    assert matte["removable_share"] is None
    # The studio family has highlights to remove.
    assert report["families"]["studio"]["removable_share"] is not None


def test_the_removable_share_is_right_where_it_is_known(suite, hlr):
    root, _, report = suite
    ev = evaluate_module(hlr)
    from pathlib import Path
    ws = Path(next(c for c in report["captures"] if c["family"] == "studio")["workspace"])
    perfect = ev.capture_figures(ws, ws / "ground_truth/perfect")
    assert perfect["removable_share"] == pytest.approx(1.0)
    assert perfect["rmse_x100"] == pytest.approx(perfect["perfect_rmse_x100"])
    assert perfect["changed_percent"] > 0  # the highlights it takes away
    nothing = ev.capture_figures(ws, ws / "images")
    assert nothing["removable_share"] == pytest.approx(0.0)
    assert nothing["changed_percent"] == 0 and nothing["mean_abs_change_codes"] == 0
    assert ev.removable_share(5.0, 2.0, 1.0) == pytest.approx(0.75)
    assert ev.removable_share(1.02, 1.0, 1.0) is None
