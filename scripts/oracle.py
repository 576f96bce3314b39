#!/usr/bin/env python3
"""A perfect highlight removal of an `hlr synth` workspace, as images `hlr eval` can score.

Writes `OUT/images/<name>`: the input minus the true specular (`ground_truth/specular`), re-encoded to 8-bit
sRGB, and the true diffuse where the input is saturated (the clipped value holds nothing to subtract from).
It keeps the camera's noise, as any removal that works on the input must, so its scores are the floor such a
removal can reach on the workspace (EVALUATION.md: the SSIM cap).

Usage: .venv/bin/python scripts/oracle.py W OUT && hlr eval --pred OUT --gt W/ground_truth
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
from PIL import Image

SATURATED_CODE = 250  # hlr synth's and hlr run's default: 0.98 of full scale


def unit(path: Path) -> np.ndarray:
    return np.asarray(Image.open(path).convert("RGB")).astype(np.float64) / 255.0


def linear_from_srgb(s: np.ndarray) -> np.ndarray:
    return np.where(s <= 0.04045, s / 12.92, ((s + 0.055) / 1.055) ** 2.4)


def srgb_from_linear(v: np.ndarray) -> np.ndarray:
    v = np.clip(v, 0.0, 1.0)
    return np.where(v <= 0.0031308, 12.92 * v, 1.055 * v ** (1 / 2.4) - 0.055)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("workspace", type=Path)
    ap.add_argument("out", type=Path)
    a = ap.parse_args()
    gt = a.workspace / "ground_truth"
    (a.out / "images").mkdir(parents=True, exist_ok=True)
    for path in sorted((a.workspace / "images").iterdir()):
        image = unit(path)
        removed = srgb_from_linear(linear_from_srgb(image) - linear_from_srgb(unit(gt / "specular" / path.name)))
        saturated = (np.round(image * 255) >= SATURATED_CODE).any(axis=-1)
        removed[saturated] = unit(gt / "diffuse" / path.name)[saturated]
        Image.fromarray(np.round(removed * 255).astype(np.uint8)).save(a.out / "images" / path.name)


if __name__ == "__main__":
    main()
