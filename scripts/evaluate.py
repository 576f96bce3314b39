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
  --suite: instead of the tables, the suite of captures that look like real ones (see SUITE_DOC below): per
  family of `hlr synth` captures, the default's (or `--hlr-args`') RMSEx100 and SSIM against the input's and a
  perfect removal's that keeps the noise, the share of the removable error removed, and the do-no-harm figures.
Usage: scripts/evaluate.sh [--out DIR] [--seeds 1,2,3] [--lights warm,cool] [--ppv 4] [--views-table]
       [--variant paper|robust] [--cues] [--paper-rows] [--coarse-row]
       [--oracle] [--denoised-rows] [--noise-scale S] [--width W --height H]
       scripts/evaluate.sh --suite [--suite-seeds 4] [--suite-size tiny|small|medium] [--suite-families a,b]
       [--hlr-args "--specular-prior 0.05"] [--json OUT.json] [--out DIR]
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import shlex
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


SUITE_DOC = """\
The suite: `hlr synth` captures in families, each family one departure of real photographs from the studio
capture, every family on the same seeds (so the same heads and lights: the families are paired):
  studio         today's generator, none of the flags below
  exposure-wb    per-view exposure jitter 0.2 stops (SD) and white balance 0.04 (SD of each channel's log gain)
  misregistered  the workspace's mesh misregistered by 3 px (`--mesh-shift-px 3`) on top of the rough mesh
  matte-props    4 matte white and grey objects in the frame (collar, sphere, box, panel behind the head)
  sheen          a broad rough lobe over the whole face: GGX roughness 0.3-0.5, Fresnel F0 0.028 (Schlick)
  matte          no specular anywhere (`--specular-scale 0`) with 4 matte props, exposure 0.15 / WB 0.03 jitter
                 and a 2 px misregistration: the do-no-harm family (the analogue of a matte real capture)
Seed i of every family (i = 1, 2, ...) takes arc, light count and light colour from the i-th entry of SUITE_ARCS,
SUITE_LIGHTS and SUITE_COLORS (cycled): arcs from +-30 to +-90 degrees, 1-3 lights plus the SH environment. The
rough mesh is synth's default (about 17 covered pixels per vertex, Poisson-like), the noise a native pixel's.
Figures per capture (the views' mean): RMSEx100 and SSIM of the output, the input and the perfect removal with the
noise kept (`ground_truth/perfect`, written by synth: input minus the true specular before the 8-bit encode,
the true diffuse where the input clips); removable share = (input - output) / (input - perfect) on RMSEx100, left
out where the input is within 0.05 of the perfect (nothing to remove: the matte family); do-no-harm: share of the
frame's pixels whose 8-bit output differs from the input by more than 8 codes in a channel, and the mean
absolute change (codes, over every pixel and channel of the frame)."""

SUITE_FAMILIES = {
    "studio": [],
    "exposure-wb": ["--exposure-jitter", "0.2", "--wb-jitter", "0.04"],
    "misregistered": ["--mesh-shift-px", "3"],
    "matte-props": ["--matte-props", "4"],
    "sheen": ["--roughness", "0.3,0.5"],
    "matte": ["--specular-scale", "0", "--matte-props", "4", "--exposure-jitter", "0.15", "--wb-jitter", "0.03",
              "--mesh-shift-px", "2"],
}
SUITE_ARCS = [60, 100, 140, 180]
SUITE_LIGHTS = [1, 2, 3, 2]
SUITE_COLORS = ["warm", "cool", "white", "warm"]
# views, width, height
SUITE_SIZES = {"tiny": (4, 120, 160), "small": (10, 300, 400), "medium": (12, 450, 600)}
# Codes of change (8-bit) above which a pixel counts as changed, and the floor of the removable error.
HARM_CODES = 8
MIN_REMOVABLE_X100 = 0.05


def removable_share(input_x100: float, output_x100: float, perfect_x100: float) -> float | None:
    """(input - output) / (input - perfect): 1 for a perfect removal, 0 for doing nothing; None where the input is
    within MIN_REMOVABLE_X100 of the perfect removal (nothing to remove)."""
    room = input_x100 - perfect_x100
    if room < MIN_REMOVABLE_X100:
        return None
    return (input_x100 - output_x100) / room


def harm(input_images: Path, output_images: Path) -> dict:
    """Do-no-harm figures of an output against its input, on the 8-bit images, the whole frame of every view:
    share (%) of pixels with a channel changed by more than HARM_CODES, and the mean absolute change (codes)."""
    import numpy as np
    from PIL import Image
    changed, total, abs_sum, values = 0, 0, 0.0, 0
    for src in sorted(p for p in input_images.rglob("*") if p.is_file()):
        a = np.asarray(Image.open(src).convert("RGB")).astype(np.int32)
        b = np.asarray(Image.open(output_images / src.relative_to(input_images)).convert("RGB")).astype(np.int32)
        d = np.abs(a - b)
        changed += int((d.max(axis=-1) > HARM_CODES).sum())
        total += d.shape[0] * d.shape[1]
        abs_sum += float(d.sum())
        values += d.size
    return {"changed_percent": 100.0 * changed / max(total, 1), "mean_abs_change_codes": abs_sum / max(values, 1)}


def suite_synth(out: Path, family: str, index: int, size: str) -> Path:
    """The capture `index` (1-based) of `family` at `size`; regenerated when its flags changed."""
    views, w, h = SUITE_SIZES[size]
    k = (index - 1) % len(SUITE_ARCS)
    args = ["--seed", index, "--views", views, "--width", w, "--height", h, "--arc-deg", SUITE_ARCS[k],
            "--lights", SUITE_LIGHTS[k], "--light-color", SUITE_COLORS[k], *SUITE_FAMILIES[family]]
    ws = out / f"{family}-s{index}-{size}"
    stamp = out / f"{ws.name}.synth-args"
    text = " ".join(map(str, args))
    if not ((ws / "ground_truth/meta.json").exists() and stamp.exists() and stamp.read_text() == text):
        hlr("synth", "--out", ws, *args, "--quiet", "--overwrite")
        stamp.write_text(text)
    return ws


def capture_figures(ws: Path, output_images: Path) -> dict:
    """Every figure of one capture for the output images in `output_images` (see SUITE_DOC)."""
    inp, out = score(ws / "images", ws), score(output_images, ws)
    perf = score(ws / "ground_truth/perfect", ws)
    f = {"rmse_x100": out["rmse_x100"]["mean"], "ssim": out["ssim"]["mean"],
         "input_rmse_x100": inp["rmse_x100"]["mean"], "input_ssim": inp["ssim"]["mean"],
         "perfect_rmse_x100": perf["rmse_x100"]["mean"], "perfect_ssim": perf["ssim"]["mean"],
         "min_view_ssim_gain": min(o["ssim"] - i["ssim"] for o, i in zip(out["views"], inp["views"]))}
    f["removable_share"] = removable_share(f["input_rmse_x100"], f["rmse_x100"], f["perfect_rmse_x100"])
    f |= harm(ws / "images", output_images)
    return f


def suite(a) -> None:
    start = time.time()
    families = a.suite_families.split(",") if a.suite_families else list(SUITE_FAMILIES)
    for fam in families:
        if fam not in SUITE_FAMILIES:
            sys.exit(f"--suite-families: unknown family {fam!r} (known: {', '.join(SUITE_FAMILIES)})")
    flags = shlex.split(a.hlr_args)
    tag = "run-" + (hashlib.sha1(" ".join(flags).encode()).hexdigest()[:8] if flags else "default")
    root = a.out / "suite"
    root.mkdir(parents=True, exist_ok=True)
    captures = []
    for fam in families:
        for i in range(1, a.suite_seeds + 1):
            t = time.time()
            ws = suite_synth(root, fam, i, a.suite_size)
            synth_s = time.time() - t
            out = root / f"{ws.name}-{tag}"
            t = time.time()
            rep = json.loads(hlr("run", "--workspace", ws, "--out", out, "--overwrite", "--quiet", "--json", *flags))
            run_s = time.time() - t
            meta = json.loads((ws / "ground_truth/meta.json").read_text())["settings"]
            c = {"family": fam, "seed": i, "workspace": str(ws), "arc_deg": meta["arc_deg"], "lights": meta["lights"],
                 "light_color": meta["light_color"], "synth_s": synth_s, "run_s": run_s,
                 "chroma_error_deg": chroma_error_deg(rep, ws)} | capture_figures(ws, out / "images")
            captures.append(c)
            share = c["removable_share"]
            print(f"done {fam} seed {i}: RMSEx100 {c['input_rmse_x100']:.3f} -> {c['rmse_x100']:.3f} "
                  f"(perfect {c['perfect_rmse_x100']:.3f}), removable share "
                  f"{'n/a' if share is None else f'{100 * share:.1f} %'}, changed {c['changed_percent']:.1f} %, "
                  f"run {run_s:.1f} s", file=sys.stderr)
    fam_rows = {}
    for fam in families:
        cs = [c for c in captures if c["family"] == fam]
        shares = [c["removable_share"] for c in cs if c["removable_share"] is not None]
        row = {k: mean([c[k] for c in cs]) for k in ("rmse_x100", "ssim", "input_rmse_x100", "input_ssim",
                                                     "perfect_rmse_x100", "perfect_ssim", "changed_percent",
                                                     "mean_abs_change_codes")}
        row |= {"captures": len(cs), "removable_share": mean(shares) if shares else None,
                "rmse_ratio": row["rmse_x100"] / row["input_rmse_x100"],
                "min_view_ssim_gain": min(c["min_view_ssim_gain"] for c in cs),
                "captures_ssim_below_input": sum(c["ssim"] < c["input_ssim"] for c in cs),
                "max_changed_percent": max(c["changed_percent"] for c in cs)}
        fam_rows[fam] = row
    wall = time.time() - start
    views, w, h = SUITE_SIZES[a.suite_size]
    print(f"\nSuite: {len(captures)} captures ({len(families)} families x {a.suite_seeds} seeds), {views} views "
          f"{w}x{h}; hlr run {' '.join(flags) or '(default flags)'}; {wall:.0f} s\n")
    print("| family | RMSEx100 | input RMSEx100 | perfect RMSEx100 | out/in RMSE | SSIM | input SSIM | perfect SSIM "
          "| captures with SSIM below input | removable error removed | changed > 8/255 | mean abs change /255 |")
    print("| --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: |")
    for fam, r in fam_rows.items():
        share = "n/a" if r["removable_share"] is None else f"{100 * r['removable_share']:.1f} %"
        print(f"| {fam} | {r['rmse_x100']:.3f} | {r['input_rmse_x100']:.3f} | {r['perfect_rmse_x100']:.3f} | "
              f"{100 * r['rmse_ratio']:.0f} % | {r['ssim']:.4f} | {r['input_ssim']:.4f} | {r['perfect_ssim']:.4f} | "
              f"{r['captures_ssim_below_input']}/{r['captures']} | {share} | {r['changed_percent']:.1f} % "
              f"(max {r['max_changed_percent']:.1f} %) | {r['mean_abs_change_codes']:.2f} |")
    if a.json:
        a.json.parent.mkdir(parents=True, exist_ok=True)
        a.json.write_text(json.dumps({
            "command": " ".join(shlex.quote(x) for x in sys.argv), "hlr": str(HLR), "hlr_args": flags,
            "size": {"name": a.suite_size, "views": views, "width": w, "height": h}, "seeds": a.suite_seeds,
            "wall_s": wall, "families": fam_rows, "captures": captures, "definitions": SUITE_DOC,
        }, indent=1) + "\n")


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
    ap.add_argument("--suite", action="store_true", help="the suite of real-photograph-like families instead")
    ap.add_argument("--suite-seeds", type=int, default=4, help="captures per family")
    ap.add_argument("--suite-size", choices=list(SUITE_SIZES), default="small",
                    help="tiny: 4 views 120x160; small: 10 views 300x400; medium: 12 views 450x600")
    ap.add_argument("--suite-families", default=None, help=f"comma-separated subset of {','.join(SUITE_FAMILIES)}")
    ap.add_argument("--hlr-args", default="", help="flags passed to every hlr run of the suite, one string")
    ap.add_argument("--json", type=Path, default=None, help="write the suite's per-capture and per-family figures")
    a = ap.parse_args()
    a.out.mkdir(parents=True, exist_ok=True)
    if a.suite:
        if a.suite_seeds < 1:
            sys.exit("--suite-seeds: at least 1")
        suite(a)
        return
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
