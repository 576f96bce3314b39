#!/usr/bin/env python3
"""The multi-view method against the single-image peers on hlr synth workspaces, laid out as the paper's
Tables 1-2 (RMSEx100 and SSIM mean and median; SD and RSD across views), with the do-nothing input as a row.

Every number comes from `hlr synth`, `hlr run --method M` and `hlr eval --json` run here.
Usage: scripts/compare.sh [--out DIR] [--seeds 1,2,3] [--lights warm,cool] [--ppv 17] [--width W --height H]
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from evaluate import REPO, hlr, mean, run, score, synth  # noqa: E402

METHODS = [
    ("multi-view (hlr default)", []),
    ("Yang 2010, illuminant from the multi-view solver", ["--method", "yang2010", "--light-chroma", "multiview"]),
    ("Yang 2010, illuminant estimated (IIC)", ["--method", "yang2010"]),
    ("Shen 2013, illuminant from the multi-view solver", ["--method", "shen2013", "--light-chroma", "multiview"]),
    ("Shen 2013, illuminant estimated (IIC)", ["--method", "shen2013"]),
    ("Souza 2018, illuminant from the multi-view solver", ["--method", "souza2018", "--light-chroma", "multiview"]),
    ("Souza 2018, illuminant estimated (IIC)", ["--method", "souza2018"]),
]


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--out", type=Path, default=REPO / "compare-out")
    ap.add_argument("--seeds", default="1,2,3")
    ap.add_argument("--lights", default="warm,cool")
    ap.add_argument("--ppv", type=float, default=17.0)
    ap.add_argument("--width", type=int, default=600)
    ap.add_argument("--height", type=int, default=800)
    a = ap.parse_args()
    a.out.mkdir(parents=True, exist_ok=True)
    rows = {"do-nothing (input)": []} | {name: [] for name, _ in METHODS}
    cases = [(int(s), light) for s in a.seeds.split(",") for light in a.lights.split(",")]
    for seed, light in cases:
        ws = synth(a.out, seed, light, a.ppv, 12, a.width, a.height)
        rows["do-nothing (input)"].append(score(ws / "images", ws))
        for k, (name, flags) in enumerate(METHODS):
            rows[name].append(run(ws, f"m{k}", *flags)[0])
        print(f"done seed {seed} {light}", file=sys.stderr)
    print(f"\n{len(cases)} workspaces (seeds {a.seeds}; light {a.lights}), 12 views {a.width}x{a.height}, "
          f"rough mesh at {a.ppv:g} covered pixels per vertex; per-workspace scores averaged\n")
    print("| method | RMSEx100 mean | RMSEx100 median | SSIM mean | SSIM median | SD RMSEx100 | RSD RMSE % | SD SSIM | RSD SSIM % |")
    print("| --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: |")
    for name, reps in rows.items():
        f = lambda k, s: mean([r[k][s] for r in reps])  # noqa: E731
        print(f"| {name} | {f('rmse_x100','mean'):.3f} | {f('rmse_x100','median'):.3f} | {f('ssim','mean'):.4f} | "
              f"{f('ssim','median'):.4f} | {f('rmse_x100','sd'):.3f} | {f('rmse_x100','rsd'):.2f} | "
              f"{f('ssim','sd'):.4f} | {f('ssim','rsd'):.3f} |")


if __name__ == "__main__":
    main()
