#!/usr/bin/env python3
"""What a perfect highlight removal would give the loop's second pass, on an `hlr synth` workspace.

    .venv/bin/python scripts/loop_oracle.py --loop W/loop [--threads N]

Beside the complete rounds of a loop folder (scripts/loop.sh or loop.py), runs the same COLMAP pass (a copy of
W/database.db with the features cleared, feature_extractor, exhaustive_matcher, point_triangulator with W's
poses, model_analyzer) on two oracles built from W's ground truth:
  - `oracle_noisy`: the input minus the true specular (linear, re-encoded to 8-bit sRGB): a perfect removal that,
    like hlr, leaves the camera's noise;
  - `oracle_noisefree`: the true diffuse images (noise-free, so better than any removal can be).
and prints one table: per pass the points (all, track length >= 3), mean track length, mean reprojection error,
SIFT keypoints and verified inlier matches, the colour spread (scripts/hlr_loop.py) in the pass's own images,
in the original images and in the true diffuse, and the points' distance to the true surface (median and 90th
percentile, in mm: synth workspaces are in metres). Then the loop's short table (scripts/hlr_loop.py summary)
with the two oracle passes' rows under the rounds': registered images, points, points with track length >= 3,
mean reprojection error, and `hlr eval`'s RMSE x100 and SSIM of the oracle's images (an oracle uses no mesh, so
its mesh cells are '-'). Writes L/oracle_noisy/ and L/oracle_noisefree/ (not rounds: loop.sh ignores them), each
with its stats.json (the record `hlr_loop.py summary --loop L` shows). Needs COLMAP, hlr (--hlr, $HLR_BIN, hlr on
PATH or this checkout's target/release/hlr), numpy, scipy, pycolmap and imageio (with FreeImage, for the EXR
ground truth).
"""

from __future__ import annotations

import argparse
import shutil
import sqlite3
import subprocess
import sys
from pathlib import Path

import numpy as np
import pycolmap

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))
sys.path.insert(0, str(HERE.parent / "tests"))
import hlr_loop  # noqa: E402
# The true mesh reader and the exact point-to-mesh distance, checked against brute force in tests/test_synth.py.
from test_synth import distance_to_mesh, read_ply  # noqa: E402


def srgb_decode(u8):
    c = u8 / 255.0
    return np.where(c <= 0.04045, c / 12.92, ((c + 0.055) / 1.055) ** 2.4)


def srgb_encode(lin):
    lin = np.clip(lin, 0.0, 1.0)
    return np.where(lin <= 0.0031308, 12.92 * lin, 1.055 * lin ** (1 / 2.4) - 0.055)


def noisy_oracle_images(ws: Path, out: Path) -> Path:
    """W's images minus the true specular, in linear, encoded back to 8-bit sRGB."""
    import imageio.v3 as iio
    from skimage.io import imread, imsave
    out.mkdir(parents=True)
    for p in sorted((ws / "images").iterdir()):
        spec = ws / "ground_truth/specular-linear" / f"{p.stem}.exr"
        if not spec.is_file():
            raise SystemExit(f"loop_oracle: {spec}: no such file (is {ws} an hlr synth workspace?)")
        img = imread(p)[..., :3].astype(np.float64)
        s = np.asarray(iio.imread(spec), dtype=np.float64)[..., :3]
        imsave(out / p.name, np.round(srgb_encode(srgb_decode(img) - s) * 255).astype(np.uint8), check_contrast=False)
    return out


def colmap(log, *args):
    argv = ["colmap", *map(str, args)]
    print("+ " + " ".join(argv), file=sys.stderr, flush=True)
    p = subprocess.run(argv, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    log.write(p.stdout)
    if p.returncode != 0:
        raise SystemExit(f"loop_oracle: colmap {args[0]} failed ({p.returncode}):\n{p.stdout[-3000:]}")
    return p.stdout


def cli_pass(database: Path, model: Path, images: Path, out: Path, threads: int) -> dict:
    """loop.sh's second pass on `images`, into `out`; returns model_analyzer's figures."""
    db = out / "database.db"
    shutil.copyfile(database, db)
    th = ["--SiftExtraction.num_threads", threads] if threads > 0 else []
    tm = ["--SiftMatching.num_threads", threads] if threads > 0 else []
    with open(out / "colmap.log", "w") as log:
        colmap(log, "database_cleaner", "--type", "features", "--database_path", db)
        colmap(log, "feature_extractor", "--database_path", db, "--image_path", images, "--SiftExtraction.use_gpu", 0, *th)
        colmap(log, "exhaustive_matcher", "--database_path", db, "--SiftMatching.use_gpu", 0, *tm)
        (out / "sparse").mkdir()
        colmap(log, "point_triangulator", "--database_path", db, "--image_path", images, "--input_path", model,
               "--output_path", out / "sparse", "--clear_points", 1)
        text = colmap(log, "model_analyzer", "--path", out / "sparse")
    (out / "model_analyzer.txt").write_text(text)
    return hlr_loop.parse_model_analyzer(text, str(out / "model_analyzer.txt"))


def find_hlr(explicit: str | None) -> Path:
    import os
    for c in (explicit, os.environ.get("HLR_BIN"), shutil.which("hlr"), str(HERE.parent / "target/release/hlr")):
        if c and Path(c).is_file() and os.access(c, os.X_OK):
            return Path(c)
        if c and c == explicit:
            raise SystemExit(f"loop_oracle: --hlr {c}: does not exist or is not executable")
    raise SystemExit("loop_oracle: hlr not found: pass --hlr, set HLR_BIN, or build it (cargo build --release)")


def oracle_record(name: str, folder: Path, images: Path, gt: Path, stats: dict, hlr: Path) -> dict:
    """The oracle pass's record, in the loop's record layout (`hlr_loop.summary_table` reads it), with `hlr eval`
    of the oracle's images against the ground truth; written to folder/stats.json."""
    import json
    rec = pycolmap.Reconstruction(str(folder / "sparse"))
    p = subprocess.run([str(hlr), "eval", "--pred", str(images), "--gt", str(gt), "--json", "--quiet"],
                       capture_output=True, text=True)
    if p.returncode != 0:
        raise SystemExit(f"loop_oracle: hlr eval --pred {images} failed ({p.returncode}):\n{p.stderr[-3000:]}")
    what = {"oracle_noisy": "oracle: input - true specular", "oracle_noisefree": "oracle: true diffuse"}[name]
    r = {"round": None, "pass": what, "images": str(images), **stats,
         "points_track3": hlr_loop.model_stats(rec)["points_track3"], "mesh": None, "mesh_vertices": None,
         "mesh_distance_mm": None, "eval": hlr_loop.eval_summary(json.loads(p.stdout))}
    hlr_loop.write_atomic(folder / "stats.json", json.dumps(r, indent=1) + "\n")
    return r


def db_counts(db: Path) -> tuple[int, int]:
    con = sqlite3.connect(db)
    try:
        kp = con.execute("select coalesce(sum(rows), 0) from keypoints").fetchone()[0]
        inl = con.execute("select coalesce(sum(rows), 0) from two_view_geometries where rows > 0").fetchone()[0]
    finally:
        con.close()
    return int(kp), int(inl)


def row(name: str, folder: Path, own: Path, ws: Path, mesh) -> list[str]:
    rec = pycolmap.Reconstruction(str(folder / "sparse"))
    st = hlr_loop.model_stats(rec)
    sp = hlr_loop.spread_parts(rec, own, ws / "images", ws / "ground_truth/diffuse")
    kp, inl = db_counts(folder / "database.db")
    pts = np.array([p.xyz for p in rec.points3D.values()])
    d = distance_to_mesh(pts, *mesh) * 1e3
    return [name, str(st["points"]), str(st["points_track3"]), f"{st['mean_track_length']:.3f}",
            f"{st['mean_reprojection_error_px']:.4f}", str(kp), str(inl), f"{sp['colour_spread']:.3f}",
            f"{sp['colour_spread_original']:.3f}", f"{sp['colour_spread_gt']:.3f}", f"{np.median(d):.3f}",
            f"{np.percentile(d, 90):.3f}"]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="loop_oracle.py", description=__doc__.split("\n")[0])
    ap.add_argument("--loop", type=Path, required=True)
    ap.add_argument("--threads", type=int, default=-1)
    ap.add_argument("--hlr", help="the hlr binary (for hlr eval of the oracles' images)")
    a = ap.parse_args(argv)
    hlr = find_hlr(a.hlr)
    loop = a.loop.resolve()
    ws = hlr_loop.loop_workspace(loop)
    settings = dict(l.split("=", 1) for l in (loop / "settings.txt").read_text().splitlines() if "=" in l)
    if not (ws / "ground_truth/mesh.ply").is_file():
        raise SystemExit(f"loop_oracle: {ws}/ground_truth/mesh.ply: no such file (an hlr synth workspace is needed)")
    mesh = read_ply(ws / "ground_truth/mesh.ply")
    rounds = hlr_loop.complete_rounds(loop)
    if not rounds:
        raise SystemExit(f"loop_oracle: {loop}: no complete round")
    oracles = {}
    for name in ("oracle_noisy", "oracle_noisefree"):
        d = loop / name
        if d.exists():
            shutil.rmtree(d)
        d.mkdir()
        imgs = noisy_oracle_images(ws, d / "images") if name == "oracle_noisy" else ws / "ground_truth/diffuse"
        stats = cli_pass(Path(settings["database"]), Path(settings["model"]), imgs, d, a.threads)
        oracle_record(name, d, imgs, ws / "ground_truth", stats, hlr)
        oracles[name] = (d, imgs)
    head = ["pass", "points", "track >= 3", "mean track length", "mean reproj. error (px)", "SIFT keypoints",
            "inlier matches", "spread, own images", "spread, original images", "spread, true diffuse",
            "distance to surface, median (mm)", "distance, p90 (mm)"]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for r in rounds:
        n = r["round"]
        lines.append("| " + " | ".join(row(f"round {n} ({r['pass']})", loop / f"round_{n}", Path(r["images"]), ws,
                                            mesh)) + " |")
    for name, (d, imgs) in oracles.items():
        lines.append("| " + " | ".join(row(name, d, imgs, ws, mesh)) + " |")
    print("\n".join(lines))
    print("\nthe loop's table with the oracle passes (hlr_loop.py summary):\n")
    print(hlr_loop.summary_table(hlr_loop.complete_rounds(loop), hlr_loop.oracle_records(loop)), end="")
    return 0


if __name__ == "__main__":
    sys.exit(main())
