#!/usr/bin/env python3
"""The analogues of the paper's Tables 1-4 on hlr synth workspaces, as markdown.

Every number comes from `hlr synth`, `hlr run` and `hlr eval --json` run here; nothing is typed in.
  Table 1: RMSEx100 and SSIM (mean, median) of the do-nothing input, Ours M. (stage 1), Ours D. (stage 2).
  Table 2: SD and RSD across views of the same.
  Table 3: ablations: full loss, mirror init only (stage 1 output), without mirror init, without OSP, without NN.
  Table 4: 2 to 12 views.
  --cues (default variant): two more rows, the default's cross-view cue alone (`--ratio-weight 0`) and the
  intensity ratio alone under the multi-view light (`--method shen2013 --light-chroma multiview`).
  --paper-rows (default variant): the paper's method beside it (`--variant paper`: stage 1 alone, both stages
  to the stopping rule, and both stages stopped at 20 iterations).
  --coarse-row (default variant): the default with its diffuse on the input mesh (`--diffuse-resolution 0`),
  what resolving the diffuse at about a pixel (the subdivided mesh) gains.
  --oracle: a perfect removal that keeps the camera's noise (scripts/oracle.py), the floor of any removal.
  --denoised-rows: the input and the default's output after a non-local-means denoise (scikit-image, σ =
  DENOISE_SIGMA, h = 0.8 σ), which removes no highlight: how much of the SSIM the sensor noise decides.
  --noise-scale S: `hlr synth --noise-scale S`, the sensor noise of a capture resized 1/S times down (the
  paper's 800x400 crops of 24-Mpixel photographs were; 1, the default, is a native sensor pixel's).
Usage: scripts/evaluate.sh [--out DIR] [--seeds 1,2,3] [--lights warm,cool] [--ppv 4] [--views-table]
       [--variant paper|robust] [--cues] [--paper-rows] [--coarse-row]
       [--oracle] [--denoised-rows] [--noise-scale S] [--width W --height H]
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
HLR = Path(os.environ.get("HLR_BIN", REPO / "target/release/hlr"))


def hlr(*args) -> str:
    p = subprocess.run([str(HLR), *map(str, args)], capture_output=True, text=True)
    if p.returncode != 0:
        sys.exit(f"hlr {' '.join(map(str, args))} failed:\n{p.stderr}")
    return p.stdout


def synth(out: Path, seed: int, light: str, ppv: float, views: int, w: int, h: int, noise: float) -> Path:
    ws = out / (f"ws-s{seed}-{light}-ppv{ppv:g}-v{views}" + (f"-n{noise:g}" if noise != 1.0 else ""))
    if not (ws / "ground_truth/meta.json").exists():
        hlr("synth", "--out", ws, "--seed", seed, "--light-color", light, "--pixels-per-vertex", ppv,
            "--views", views, "--width", w, "--height", h, "--noise-scale", noise, "--quiet", "--overwrite")
    return ws


def oracle(ws: Path) -> dict:
    out = ws.parent / f"{ws.name}-oracle"
    p = subprocess.run([sys.executable, str(REPO / "scripts/oracle.py"), str(ws), str(out)], capture_output=True,
                       text=True)
    if p.returncode != 0:
        sys.exit(f"scripts/oracle.py {ws} failed:\n{p.stderr}")
    return score(out, ws)


# The noise of a mid-tone native `hlr synth` pixel on the 0-1 sRGB scale is about 0.01: NL-means with σ = 0.01 and
# h = 0.8 σ (scikit-image's documentation advises an h below σ once σ is given; 5×5 patches, 13×13 search) removes
# most of the noise and little of the skin texture.
DENOISE_SIGMA = 0.01


def denoised(images: Path, out: Path) -> Path:
    """`out/images/<name>`: every image of `images` after scikit-image's NL-means, re-encoded to 8 bits."""
    import numpy as np
    from PIL import Image
    from skimage.restoration import denoise_nl_means
    for src in sorted(p for p in images.rglob("*") if p.is_file()):
        a = np.asarray(Image.open(src).convert("RGB")).astype(np.float64) / 255.0
        b = denoise_nl_means(a, h=0.8 * DENOISE_SIGMA, sigma=DENOISE_SIGMA, patch_size=5, patch_distance=6,
                             channel_axis=-1, fast_mode=True)
        dst = out / "images" / src.relative_to(images)
        dst.parent.mkdir(parents=True, exist_ok=True)
        Image.fromarray((np.clip(b, 0.0, 1.0) * 255.0 + 0.5).astype(np.uint8)).save(dst)
    return out


def score(pred: Path, ws: Path) -> dict:
    return json.loads(hlr("eval", "--pred", pred, "--gt", ws / "ground_truth", "--json"))


def run(ws: Path, name: str, *flags) -> tuple[dict, dict]:
    out = ws.parent / f"{ws.name}-{name}"
    t = time.time()
    rep = json.loads(hlr("run", "--workspace", ws, "--out", out, "--overwrite", "--quiet", "--json", *flags))
    rep["wall_s"] = time.time() - t
    return score(out, ws), rep


def chroma_error_deg(rep: dict, ws: Path) -> float:
    import math
    true = json.loads((ws / "ground_truth/meta.json").read_text())["lighting"]["chromaticity"]
    est = rep["chromaticity"]
    dot = sum(a * b for a, b in zip(true, est)) / (math.dist(true, [0, 0, 0]) * math.dist(est, [0, 0, 0]))
    return math.degrees(math.acos(max(-1.0, min(1.0, dot))))


def mean(xs):
    return sum(xs) / len(xs)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--out", type=Path, default=REPO / "eval-out")
    ap.add_argument("--seeds", default="1,2,3")
    ap.add_argument("--lights", default="warm,cool")
    ap.add_argument("--ppv", type=float, default=4.0, help="covered pixels per mesh vertex per view")
    ap.add_argument("--width", type=int, default=600)
    ap.add_argument("--height", type=int, default=800)
    ap.add_argument("--variant", default=None, help="passed to hlr run as --variant (paper rows)")
    ap.add_argument("--ablations", action="store_true", help="Table 3")
    ap.add_argument("--views-table", action="store_true", help="Table 4")
    ap.add_argument("--cues", action="store_true", help="rows for each cue of the default alone")
    ap.add_argument("--paper-rows", action="store_true", help="rows for the paper's method beside the default")
    ap.add_argument("--coarse-row", action="store_true",
                    help="a row for the default with the diffuse on the input mesh (--diffuse-resolution 0)")
    ap.add_argument("--oracle", action="store_true", help="a row for a perfect removal that keeps the noise")
    ap.add_argument("--denoised-rows", action="store_true",
                    help="rows for the input and the default's output after an NL-means denoise")
    ap.add_argument("--noise-scale", type=float, default=1.0, help="hlr synth --noise-scale")
    a = ap.parse_args()
    a.out.mkdir(parents=True, exist_ok=True)
    vflag = ["--variant", a.variant] if a.variant else []
    rows = {"do-nothing (input)": [], "Ours M. (stage 1)": [], "Ours D. (stage 2)": []}
    cross_only, ratio_only = "cross-view cue alone (--ratio-weight 0)", "intensity ratio alone (shen2013, multi-view C)"
    if a.cues:
        rows[cross_only], rows[ratio_only] = [], []
    paper_rows = {"paper stage 1 (--variant paper --model mirror)": ["--model", "mirror"],
                  "paper stage 2 (--variant paper)": [],
                  "paper, 20 iterations per stage (--max-iters 20)": ["--max-iters", "20"]}
    if a.paper_rows:
        rows |= {k: [] for k in paper_rows}
    coarse = "default, diffuse on the input mesh (--diffuse-resolution 0)"
    if a.coarse_row:
        rows[coarse] = []
    dn_input = f"input, NL-means denoised (sigma {DENOISE_SIGMA:g}, h 0.8 sigma; no highlight removed)"
    dn_default = "Ours D., NL-means denoised (the same)"
    if a.denoised_rows:
        rows[dn_input], rows[dn_default] = [], []
    perfect = "perfect removal, noise kept (scripts/oracle.py)"
    if a.oracle:
        rows[perfect] = []
    abl = {"full loss": [], "mirror init only": [], "w/o mirror init": [], "w/o OSP": [], "w/o NN": []}
    chroma, times = [], []
    cases = [(int(s), l) for s in a.seeds.split(",") for l in a.lights.split(",")]
    for seed, light in cases:
        ws = synth(a.out, seed, light, a.ppv, 12, a.width, a.height, a.noise_scale)
        rows["do-nothing (input)"].append(score(ws / "images", ws))
        m, _ = run(ws, "mirror", "--model", "mirror", *vflag)
        d, rep = run(ws, "full", *vflag)
        rows["Ours M. (stage 1)"].append(m)
        rows["Ours D. (stage 2)"].append(d)
        if a.cues:
            rows[cross_only].append(run(ws, "cross", "--ratio-weight", "0", *vflag)[0])
            rows[ratio_only].append(run(ws, "ratio", "--method", "shen2013", "--light-chroma", "multiview")[0])
        if a.paper_rows:
            for i, (name, flags) in enumerate(paper_rows.items()):
                rows[name].append(run(ws, f"paper{i}", "--variant", "paper", *flags)[0])
        if a.coarse_row:
            rows[coarse].append(run(ws, "coarse", "--diffuse-resolution", "0", *vflag)[0])
        if a.denoised_rows:
            rows[dn_input].append(score(denoised(ws / "images", ws.parent / f"{ws.name}-input-nlm"), ws))
            rows[dn_default].append(score(denoised(ws.parent / f"{ws.name}-full" / "images",
                                                   ws.parent / f"{ws.name}-full-nlm"), ws))
        if a.oracle:
            rows[perfect].append(oracle(ws))
        chroma.append(chroma_error_deg(rep, ws))
        times.append(rep["wall_s"])
        if a.ablations:
            abl["full loss"].append(d)
            abl["mirror init only"].append(m)
            abl["w/o mirror init"].append(run(ws, "nomi", "--no-mirror-init", *vflag)[0])
            abl["w/o OSP"].append(run(ws, "noosp", "--no-osp", *vflag)[0])
            abl["w/o NN"].append(run(ws, "nonn", "--no-nn", *vflag)[0])
        print(f"done seed {seed} {light}", file=sys.stderr)

    def table(title, data):
        print(f"\n{title}\n")
        print("| method | RMSEx100 mean | RMSEx100 median | SSIM mean | SSIM median | SD RMSEx100 | RSD RMSE % | SD SSIM | RSD SSIM % |")
        print("| --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: |")
        for name, reps in data.items():
            if not reps:
                continue
            f = lambda k, s: mean([r[k][s] for r in reps])  # noqa: E731
            print(f"| {name} | {f('rmse_x100','mean'):.3f} | {f('rmse_x100','median'):.3f} | {f('ssim','mean'):.4f} | "
                  f"{f('ssim','median'):.4f} | {f('rmse_x100','sd'):.3f} | {f('rmse_x100','rsd'):.2f} | "
                  f"{f('ssim','sd'):.4f} | {f('ssim','rsd'):.3f} |")

    where = (f"{len(cases)} workspaces (seeds {a.seeds}; light {a.lights}), 12 views {a.width}x{a.height}, "
             f"rough mesh at {a.ppv:g} covered pixels per vertex, sensor noise x{a.noise_scale:g}; "
             "per-workspace scores averaged")
    table(f"Tables 1-2 ({where}; variant {a.variant or 'default'})", rows)
    print(f"\nEstimated chromaticity error: mean {mean(chroma):.2f} deg, max {max(chroma):.2f} deg; "
          f"full run wall time mean {mean(times):.1f} s")
    if a.ablations:
        table(f"Table 3, ablations ({where})", abl)
    if a.views_table:
        print(f"\nTable 4, number of views (seed {cases[0][0]}, {cases[0][1]} light, {a.ppv:g} px/vertex)\n")
        print("| views | input RMSEx100 | Ours D. RMSEx100 | input SSIM | Ours D. SSIM |")
        print("| ---: | ---: | ---: | ---: | ---: |")
        for n in (2, 4, 6, 8, 12):
            ws = synth(a.out, cases[0][0], cases[0][1], a.ppv, n, a.width, a.height, a.noise_scale)
            i = score(ws / "images", ws)
            d, _ = run(ws, "full", *vflag)
            print(f"| {n} | {i['rmse_x100']['mean']:.3f} | {d['rmse_x100']['mean']:.3f} | {i['ssim']['mean']:.4f} | "
                  f"{d['ssim']['mean']:.4f} |")


if __name__ == "__main__":
    main()
