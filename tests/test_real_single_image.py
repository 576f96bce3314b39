"""The single-image peers on the standard real test with polarisation ground truth (issue 31, item 4).

`../shared/real/shen_zheng_lab` holds Shen & Zheng 2013's four photographs and their diffuse ground truth
(taken through a polariser). Each is run through `hlr run --method yang2010|shen2013` as a one-image workspace,
under white light and on the 8-bit values as they are (`--input-encoding linear`), as SIHR's
`utils/automated_testing.m` runs them, and scored by PSNR over the whole image. Asserted: every result is within
0.5 dB of SIHR's own reproduction of the method (its published table, in the data's README) or better, and on the
three images whose input is not already close to the ground truth the method gains on the input. Skipped, saying
so, where ../shared/real is absent.
"""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from conftest import REPO, run_hlr

DATA = REPO.parent / "shared" / "real" / "shen_zheng_lab"
NAMES = ("animals", "cups", "fruit", "masks")
# SIHR's reproduction of each method, PSNR in dB (shared/real/README.md).
SIHR = {
    "yang2010": {"animals": 36.5, "cups": 37.5, "fruit": 36.2, "masks": 33.5},
    "shen2013": {"animals": 37.5, "cups": 38.3, "fruit": 38.2, "masks": 32.7},
}


def psnr(a: np.ndarray, b: np.ndarray) -> float:
    return float(10 * np.log10(255.0 ** 2 / np.mean((a - b) ** 2)))


def rgb(path: Path) -> np.ndarray:
    return np.asarray(Image.open(path).convert("RGB"), dtype=float)


def one_image_workspace(ws: Path, image: Path) -> None:
    """A workspace of one image and a text model with one PINHOLE camera (the single-image methods use no pose)."""
    (ws / "images").mkdir(parents=True)
    shutil.copy(image, ws / "images" / image.name)
    w, h = Image.open(image).size
    model = ws / "sparse" / "0"
    model.mkdir(parents=True)
    f = 1.2 * max(w, h)
    (model / "cameras.txt").write_text(f"1 PINHOLE {w} {h} {f} {f} {w / 2} {h / 2}\n")
    (model / "images.txt").write_text(f"1 1 0 0 0 0 0 0 1 {image.name}\n\n")
    (model / "points3D.txt").write_text("")


@pytest.mark.skipif(not DATA.is_dir(), reason=f"{DATA} is absent (the real captures are not in this checkout)")
@pytest.mark.parametrize("method", sorted(SIHR))
def test_single_image_methods_keep_their_psnr_on_the_polarised_pairs(hlr, tmp_path, method):
    scores = {}
    for name in NAMES:
        image = DATA / "images" / f"{name}.png"
        ws, out = tmp_path / name, tmp_path / f"{name}-out"
        one_image_workspace(ws, image)
        run_hlr(hlr, "run", "--workspace", ws, "--out", out, "--method", method, "--light-chroma", "1,1,1",
                "--input-encoding", "linear", "--quiet")
        truth = rgb(DATA / "gt" / f"{name}.png")
        scores[name] = (psnr(rgb(image), truth), psnr(rgb(out / "images" / f"{name}.png"), truth))
    print(f"\n{method}: " + ", ".join(f"{n} {i:.2f} -> {o:.2f} dB" for n, (i, o) in scores.items()))
    for name, (before, after) in scores.items():
        assert after >= SIHR[method][name] - 0.5, (name, after, SIHR[method][name])
        if name != "masks":  # its input is already 34.3 dB from the truth; no method gains there
            assert after > before + 1.5, (name, before, after)
