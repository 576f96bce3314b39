"""The reconstruct -> remove -> reconstruct loop's shared pieces: round records, the table, and the measures.

Used by scripts/loop.sh (through the command line below, standard library only, any python3), by
scripts/loop.py (the same loop through pycolmap) and by tests/test_loop.py.

Layout of a loop folder L (W/loop unless --out): `L/round_N/` per complete round (`round_N.partial/` while it
runs), each with `stats.json` (the record below); `L/table.md` (the table of every complete round);
`L/settings.txt` (what the rounds were made with; a rerun with other settings is refused).

Round 0 is the original pass: SIFT, matching and triangulation with the workspace's poses on the original
images. Round N >= 1 runs `hlr run` on the original images with round N-1's model and mesh, then the same pass on
its cleaned images.

Command line (standard library only):
  python3 hlr_loop.py record --round N --images DIR --model DIR --analyzer FILE [--report FILE] [--eval FILE]
                             [--mesh PLY] [--mesh-source TEXT] --seconds S --out FILE
  python3 hlr_loop.py table --loop L [--out FILE]
  python3 hlr_loop.py get FILE KEY[.KEY...]          (a value of a JSON file, for shell scripts)
and, with numpy and pycolmap:
  python3 hlr_loop.py measure --loop L
      adds to every complete round's record the cross-view colour spread of its triangulated points and the
      number of points with track length >= 3 (`colour_spread`, `points_track3`; see `measure`), and prints
      the table and the colour spread's parts.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import sys
from pathlib import Path

# model_analyzer's lines (COLMAP 3.8 prints them plainly, 4.x through glog) -> record keys.
ANALYZER = {
    "Registered images": ("registered_images", int),
    "Points": ("points", int),
    "Observations": ("observations", int),
    "Mean track length": ("mean_track_length", float),
    "Mean observations per image": ("mean_observations_per_image", float),
    "Mean reprojection error": ("mean_reprojection_error_px", float),
}
GLOG_PREFIX = r"(?:[IWEF]\d{4,8} [\d:.]+\s+\d+ \S+\] )?"


def parse_model_analyzer(text: str, source: str = "model_analyzer output") -> dict:
    """The figures of `colmap model_analyzer --path P`; a missing one is an error naming it and `source`."""
    out = {}
    for label, (key, kind) in ANALYZER.items():
        m = re.search(rf"^{GLOG_PREFIX}{re.escape(label)}:\s*([-+0-9.eE]+)", text, re.M)
        if not m:
            raise ValueError(f"{source}: no '{label}:' line (is this model_analyzer's output?)")
        out[key] = kind(float(m.group(1)))
    return out


def hlr_objective(report: dict) -> dict:
    """The objective of an `hlr run` (its report.json): the final total of the last stage, and every stage's."""
    stages = report.get("stages")
    if not stages:
        raise ValueError("hlr report has no 'stages'")
    return {
        "objective": stages[-1]["final"]["total"],
        "stages": [{"model": s["model"], "iterations": s["iterations"], "initial": s["initial"]["total"],
                    "final": s["final"]["total"], "converged": s["converged"]} for s in stages],
    }


def eval_summary(ev: dict) -> dict:
    """The means across views of `hlr eval --json`."""
    out = {"views": ev["rmse_x100"]["count"], "rmse_x100": ev["rmse_x100"]["mean"], "ssim": ev["ssim"]["mean"]}
    if "specular_leak_x100" in ev:
        out["specular_leak_x100"] = ev["specular_leak_x100"]["mean"]
    return out


def read_json(path: Path) -> dict:
    try:
        return json.loads(Path(path).read_text())
    except FileNotFoundError:
        raise SystemExit(f"hlr_loop: {path}: no such file")
    except json.JSONDecodeError as e:
        raise SystemExit(f"hlr_loop: {path}: not JSON ({e})")


def write_atomic(path: Path, text: str) -> None:
    tmp = Path(f"{path}.tmp{os.getpid()}")
    tmp.write_text(text)
    os.replace(tmp, path)


def ply_count(path, element: str) -> int | None:
    """The count of `element` in a PLY file's header, None where there is no such file or header line."""
    if not path:
        return None
    try:
        with open(path, "rb") as f:
            for raw in f:
                line = raw.decode("ascii", "replace").strip()
                if line.startswith(f"element {element} "):
                    return int(line.split()[2])
                if line == "end_header":
                    return None
    except (OSError, ValueError):
        return None
    return None


def ply_vertices(path) -> int | None:
    """The vertex count in a PLY file's header (None: no file, or no such line)."""
    return ply_count(path, "vertex")


def make_record(round_: int, images: str, model: str, stats: dict, *, report: dict | None = None,
                ev: dict | None = None, mesh: str | None = None, mesh_source: str | None = None,
                seconds: float | None = None) -> dict:
    rec = {"round": round_, "pass": "original" if round_ == 0 else "cleaned", "images": str(images),
           "model": str(model), "mesh": mesh, "mesh_source": mesh_source, **stats}
    if report is not None:
        rec.update(hlr_objective(report))
        rec["mesh"] = report.get("mesh", mesh)
    else:
        rec["objective"] = None
    rec["mesh_vertices"] = ply_vertices(rec["mesh"])
    rec["eval"] = eval_summary(ev) if ev is not None else None
    rec["seconds"] = seconds
    return rec


def complete_rounds(loop: Path) -> list[dict]:
    """The records of the complete rounds of loop folder `loop`, in order (round_N.partial is not complete)."""
    out = []
    for d in Path(loop).glob("round_*"):
        m = re.fullmatch(r"round_(\d+)", d.name)
        if m and d.is_dir():
            rec = read_json(d / "stats.json")
            if rec.get("round") != int(m.group(1)):
                raise SystemExit(f"hlr_loop: {d / 'stats.json'}: says round {rec.get('round')}, folder is {d.name}")
            out.append(rec)
    return sorted(out, key=lambda r: r["round"])


def _f(x, fmt):
    return "-" if x is None else format(x, fmt)


def table(records: list[dict]) -> str:
    """Markdown table, one row per round. Columns colour_spread / points_track3 appear where measured."""
    spread = any("colour_spread" in r for r in records)
    head = ["round", "pass", "registered images", "points", "mean track length", "mean reproj. error (px)"]
    if spread:
        head += ["points, track >= 3", "colour spread (0-255)"]
    head += ["mesh (vertices, from)", "hlr objective", "RMSE x100", "SSIM", "leak x100"]
    rows = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for r in records:
        ev = r.get("eval") or {}
        cells = [str(r["round"]), r["pass"], str(r["registered_images"]), str(r["points"]),
                 _f(r["mean_track_length"], ".3f"), _f(r["mean_reprojection_error_px"], ".4f")]
        if spread:
            cells += [_f(r.get("points_track3"), "d"), _f(r.get("colour_spread"), ".3f")]
        mesh = "-" if r.get("mesh_vertices") is None else f"{r['mesh_vertices']}, {r.get('mesh_source') or '?'}"
        cells += [mesh, _f(r.get("objective"), ".6g"), _f(ev.get("rmse_x100"), ".3f"), _f(ev.get("ssim"), ".4f"),
                  _f(ev.get("specular_leak_x100"), ".3f")]
        rows.append("| " + " | ".join(cells) + " |")
    return "\n".join(rows) + "\n"


# --- measures that need numpy and pycolmap ----------------------------------------------------------------

def read_image_255(path: Path):
    """An image as float32 HxWx3 on the 0-255 scale of its sRGB-encoded values (16-bit scaled by 255/65535)."""
    import numpy as np
    try:
        from skimage.io import imread
        a = imread(str(path))
    except ImportError:
        from PIL import Image
        a = np.asarray(Image.open(path))
    if a.dtype == np.uint16:
        a = a.astype(np.float32) * (255.0 / 65535.0)
    elif a.dtype == np.uint8:
        a = a.astype(np.float32)
    else:
        raise ValueError(f"{path}: {a.dtype} pixels; the colour spread reads 8- or 16-bit images")
    if a.ndim == 2:
        a = np.repeat(a[..., None], 3, axis=2)
    return a[..., :3]


def bilinear(img, x: float, y: float):
    """The colour at COLMAP pixel coordinates (x, y) (the top-left pixel's centre is (0.5, 0.5)), bilinear."""
    import numpy as np
    h, w = img.shape[:2]
    u = min(max(x - 0.5, 0.0), w - 1.0)
    v = min(max(y - 0.5, 0.0), h - 1.0)
    x0, y0 = int(np.floor(u)), int(np.floor(v))
    x1, y1 = min(x0 + 1, w - 1), min(y0 + 1, h - 1)
    fx, fy = u - x0, v - y0
    return ((1 - fy) * ((1 - fx) * img[y0, x0] + fx * img[y0, x1]) + fy * ((1 - fx) * img[y1, x0] + fx * img[y1, x1]))


def colour_spreads(rec, image_dir: Path):
    """Per 3D point of the pycolmap Reconstruction `rec`: the standard deviation (population, over the images
    whose keypoints the point's track holds) of the point's colour, sampled bilinearly at each observation's
    keypoint in that image of `image_dir`, averaged over R, G, B; on the 0-255 scale of the sRGB-encoded images.
    Returns {point3D_id: spread}."""
    import numpy as np
    cache = {}
    out = {}
    for pid, p in rec.points3D.items():
        cols = []
        for el in p.track.elements:
            im = rec.images[el.image_id]
            if el.image_id not in cache:
                path = Path(image_dir) / im.name
                if not path.is_file():
                    raise FileNotFoundError(f"{path}: image {im.name} of the model is not in {image_dir}")
                cache[el.image_id] = read_image_255(path)
            x, y = im.points2D[el.point2D_idx].xy
            cols.append(bilinear(cache[el.image_id], float(x), float(y)))
        out[pid] = float(np.std(np.asarray(cols), axis=0).mean())
    return out


def colour_spread(rec, image_dir: Path) -> float:
    """The cross-view colour spread of a pass: the mean over its triangulated points of `colour_spreads`."""
    s = colour_spreads(rec, image_dir)
    if not s:
        raise ValueError("the model has no 3D points: no colour spread")
    return sum(s.values()) / len(s)


def model_stats(rec) -> dict:
    """model_analyzer's figures as pycolmap computes them, plus the points with track length >= 3."""
    pts = list(rec.points3D.values())
    return {
        "registered_images": rec.num_reg_images(),
        "points": len(pts),
        "observations": rec.compute_num_observations(),
        "mean_track_length": rec.compute_mean_track_length(),
        "mean_observations_per_image": rec.compute_mean_observations_per_reg_image(),
        "mean_reprojection_error_px": rec.compute_mean_reprojection_error(),
        "points_track3": sum(1 for p in pts if p.track.length() >= 3),
    }


def loop_workspace(loop: Path) -> Path:
    """The workspace a loop folder was made from (its settings.txt)."""
    try:
        text = (Path(loop) / "settings.txt").read_text()
    except FileNotFoundError:
        raise SystemExit(f"hlr_loop: {loop}/settings.txt: no such file (is {loop} a loop folder?)")
    m = re.search(r"^workspace=(.*)$", text, re.M)
    if not m:
        raise SystemExit(f"hlr_loop: {loop}/settings.txt: no workspace= line")
    return Path(m.group(1))


def spread_parts(rec, own_images: Path, original_images: Path, gt_diffuse: Path | None) -> dict:
    """colour_spread (in `own_images`), colour_spread_original (in `original_images`) and colour_spread_gt (in
    the true diffuse images `gt_diffuse`; None without) of the points of `rec`."""
    return {"colour_spread": colour_spread(rec, own_images),
            "colour_spread_original": colour_spread(rec, original_images),
            "colour_spread_gt": colour_spread(rec, gt_diffuse) if gt_diffuse else None}


def ground_truth_diffuse(workspace: Path) -> Path | None:
    gt = Path(workspace) / "ground_truth/diffuse"
    return gt if gt.is_dir() else None


def measure(loop: Path) -> list[dict]:
    """Adds to the record of every complete round of `loop` (rewriting its stats.json) and returns the records:
    `points_track3`; `colour_spread`, each pass measured with its own images (the record's `images`); and, to
    tell the highlights' part from the rest, the same points' spread in the workspace's original images
    (`colour_spread_original`) and, where it has ground truth, in the true diffuse images (`colour_spread_gt`:
    what is left with no highlight at all: keypoint placement on fine texture, 8-bit rounding)."""
    import pycolmap
    ws = loop_workspace(loop)
    rounds = complete_rounds(loop)
    original = Path(rounds[0]["images"]) if rounds and rounds[0]["round"] == 0 else ws / "images"
    out = []
    for r in rounds:
        d = Path(loop) / f"round_{r['round']}"
        rec = pycolmap.Reconstruction(str(d / "sparse"))
        r["points_track3"] = model_stats(rec)["points_track3"]
        r.update(spread_parts(rec, Path(r["images"]), original, ground_truth_diffuse(ws)))
        write_atomic(d / "stats.json", json.dumps(r, indent=1) + "\n")
        out.append(r)
    return out


def spread_table(records: list[dict]) -> str:
    """The colour spread at each pass's points, in its own images, in the original images and in the true
    diffuse images, and the part above the true diffuse's (what highlights add)."""
    rows = ["| round | pass | points | own images | original images | true diffuse | own - true | original - true |",
            "|---|---|---|---|---|---|---|---|"]
    for r in records:
        if "colour_spread_original" not in r:
            continue
        g = r.get("colour_spread_gt")
        rows.append("| " + " | ".join([
            str(r["round"]), r["pass"], str(r["points"]), _f(r["colour_spread"], ".3f"),
            _f(r["colour_spread_original"], ".3f"), _f(g, ".3f"),
            _f(None if g is None else r["colour_spread"] - g, ".3f"),
            _f(None if g is None else r["colour_spread_original"] - g, ".3f")]) + " |")
    return "\n".join(rows) + "\n"


# --- command line -----------------------------------------------------------------------------------------

def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="hlr_loop.py", description=__doc__.split("\n")[0])
    sub = ap.add_subparsers(dest="cmd", required=True)
    r = sub.add_parser("record", help="write one round's stats.json")
    r.add_argument("--round", type=int, required=True)
    r.add_argument("--images", required=True)
    r.add_argument("--model", required=True)
    r.add_argument("--analyzer", type=Path, required=True, help="model_analyzer's output")
    r.add_argument("--report", type=Path, help="hlr run's report.json")
    r.add_argument("--eval", type=Path, help="hlr eval --json's output")
    r.add_argument("--mesh")
    r.add_argument("--mesh-source")
    r.add_argument("--seconds", type=float)
    r.add_argument("--out", type=Path, required=True)
    t = sub.add_parser("table", help="print (and write) the table of a loop folder's complete rounds")
    t.add_argument("--loop", type=Path, required=True)
    t.add_argument("--out", type=Path)
    g = sub.add_parser("get", help="print a value of a JSON file")
    g.add_argument("file", type=Path)
    g.add_argument("key")
    m = sub.add_parser("measure", help="add colour spread and track >= 3 counts (needs numpy, pycolmap)")
    m.add_argument("--loop", type=Path, required=True)
    a = ap.parse_args(argv)

    if a.cmd == "record":
        try:
            text = a.analyzer.read_text()
        except FileNotFoundError:
            raise SystemExit(f"hlr_loop: {a.analyzer}: no such file")
        try:
            stats = parse_model_analyzer(text, str(a.analyzer))
        except ValueError as e:
            raise SystemExit(f"hlr_loop: {e}")
        rec = make_record(a.round, a.images, a.model, stats,
                          report=read_json(a.report) if a.report else None,
                          ev=read_json(a.eval) if a.eval else None,
                          mesh=a.mesh, mesh_source=a.mesh_source, seconds=a.seconds)
        write_atomic(a.out, json.dumps(rec, indent=1) + "\n")
    elif a.cmd == "table":
        text = table(complete_rounds(a.loop))
        if a.out:
            write_atomic(a.out, text)
        sys.stdout.write(text)
    elif a.cmd == "get":
        v = read_json(a.file)
        for k in a.key.split("."):
            if not isinstance(v, dict) or k not in v:
                raise SystemExit(f"hlr_loop: {a.file}: no key {a.key!r}")
            v = v[k]
        print("" if v is None else v)
    elif a.cmd == "measure":
        records = measure(a.loop)
        text = table(records)
        write_atomic(a.loop / "table.md", text)
        sys.stdout.write(text + "\ncolour spread (0-255) at each pass's points:\n\n" + spread_table(records))
    return 0


if __name__ == "__main__":
    sys.exit(main())
