"""`hlr eval` against independent references: scikit-image's SSIM and numpy's RMSE, on images the test makes."""

from __future__ import annotations

import json

import numpy as np
import pytest
from skimage.metrics import structural_similarity

from conftest import run_hlr
from scenes import write_png


def smooth_image(rng, h, w):
    base = rng.random((h // 8 + 2, w // 8 + 2, 3))
    img = np.kron(base, np.ones((8, 8, 1)))[:h, :w]
    return np.clip(img * 0.8 + 0.1, 0, 1)


@pytest.fixture
def pair(tmp_path):
    rng = np.random.default_rng(3)
    h, w = 96, 120
    gt = smooth_image(rng, h, w)
    pred = np.clip(gt + rng.normal(0, 0.05, gt.shape), 0, 1)
    mask = np.zeros((h, w, 3))
    mask[20:80, 15:100] = 1
    for d in ("pred", "gt/diffuse", "gt/mask"):
        (tmp_path / d).mkdir(parents=True)
    q = lambda x: np.round(x * 255)  # noqa: E731  the values as stored in 8 bits
    write_png(tmp_path / "pred/a.png", q(pred))
    write_png(tmp_path / "gt/diffuse/a.png", q(gt))
    write_png(tmp_path / "gt/mask/a.png", q(mask))
    return tmp_path, q(pred) / 255, q(gt) / 255


def test_ssim_and_rmse_match_references(hlr, pair):
    root, pred, gt = pair
    rep = json.loads(run_hlr(hlr, "eval", "--pred", root / "pred", "--gt", root / "gt", "--json").stdout)
    v = rep["views"][0]
    box = (slice(20, 80), slice(15, 100))
    ref_ssim = structural_similarity(pred[box], gt[box], gaussian_weights=True, sigma=1.5,
                                     use_sample_covariance=False, data_range=1.0, channel_axis=-1)
    ref_rmse = np.sqrt(np.mean((pred[box] - gt[box]) ** 2)) * 100
    assert abs(v["ssim"] - ref_ssim) < 1e-3, (v["ssim"], ref_ssim)
    assert abs(v["rmse_x100"] - ref_rmse) < 1e-3, (v["rmse_x100"], ref_rmse)
    assert 0.3 < v["ssim"] < 0.99 and v["rmse_x100"] > 1


def test_identical_images_score_perfectly(hlr, pair):
    root, _, _ = pair
    rep = json.loads(run_hlr(hlr, "eval", "--pred", root / "gt/diffuse", "--gt", root / "gt", "--json").stdout)
    assert rep["views"][0]["ssim"] == pytest.approx(1.0, abs=1e-12)
    assert rep["views"][0]["rmse_x100"] == 0.0
    assert rep["rmse_x100"]["sd"] == 0.0


def test_missing_prediction_is_a_clear_error(hlr, pair):
    root, _, _ = pair
    (root / "pred/a.png").unlink()
    p = run_hlr(hlr, "eval", "--pred", root / "pred", "--gt", root / "gt", check=False)
    assert p.returncode != 0 and "a.png" in p.stderr and "prediction missing" in p.stderr
