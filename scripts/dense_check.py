#!/usr/bin/env python3
"""The per-round table of a loop with dense stereo (scripts/loop.py --dense cuda) on an `hlr synth` workspace.

    python scripts/dense_check.py --loop L [--out FILE]

Per complete round of loop folder L: the mesh `hlr run` used (where it came from, its vertices and their mean
distance to the capture's true mesh, W/ground_truth/mesh.ply, in mm: synth workspaces are in metres), the mesh
the round made (fused points, vertices, mean distance), the pass's points with track length >= 3, hlr's RMSE x100
and SSIM against the ground truth; then one line saying whether round 2 beats round 1 (a lower RMSE x100).
Needs numpy only (it runs on the CUDA machine scripts/cuda-loop.sh sets up). The distance is exact to the
nearest of the 8 true triangles whose centroids are nearest, over at most 20,000 of the mesh's vertices
(evenly spaced in the file's order).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
import hlr_loop  # noqa: E402

MAX_VERTICES = 20_000

# The PLY reader and the exact point-to-triangle distance are the loop table's (scripts/hlr_loop.py).
read_mesh = hlr_loop.read_mesh
point_triangle_distance = hlr_loop.point_triangle_distance


def mean_distance(points: np.ndarray, verts: np.ndarray, faces: np.ndarray, k: int = 8,
                  max_points: int = MAX_VERTICES) -> float:
    """The mean distance of `points` (at most `max_points` of them, evenly spaced) to the mesh (verts, faces)."""
    if len(points) > max_points:
        points = points[np.linspace(0, len(points) - 1, max_points).astype(np.int64)]
    tri = verts[faces]
    cen = tri.mean(1)
    c2 = (cen * cen).sum(1)
    out = []
    for i in range(0, len(points), 256):
        q = points[i:i + 256]
        d2 = c2[None, :] - 2.0 * q @ cen.T
        idx = np.argpartition(d2, k, axis=1)[:, :k]
        t = tri[idx]
        out.append(point_triangle_distance(q[:, None, :], t[:, :, 0], t[:, :, 1], t[:, :, 2]).min(1))
    return float(np.concatenate(out).mean())


def _f(x, fmt):
    return "-" if x is None else format(x, fmt)


def check_table(loop: Path, max_points: int = MAX_VERTICES) -> str:
    """The table (markdown) and the round 2 against round 1 line; `max_points`: mean_distance's."""
    ws = hlr_loop.loop_workspace(loop)
    true_mesh = ws / "ground_truth/mesh.ply"
    if not true_mesh.is_file():
        raise SystemExit(f"dense_check: {true_mesh}: no such file (is {ws} an hlr synth workspace?)")
    tv, tf = read_mesh(true_mesh)
    cache = {}

    def mesh_cells(path):
        if not path:
            return ["-", "-"]
        if path not in cache:
            v, _ = read_mesh(Path(path))
            cache[path] = [str(len(v)), f"{mean_distance(v, tv, tf, max_points=max_points) * 1e3:.3f}"]
        return cache[path]

    head = ["round", "pass", "mesh used", "its vertices", "its distance to true (mm)", "fused points",
            "mesh made: vertices", "its distance to true (mm)", "points, track >= 3", "RMSE x100", "SSIM",
            "seconds"]
    rows = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    records = hlr_loop.complete_rounds(loop)
    for r in records:
        d = r.get("dense") or {}
        ev = r.get("eval") or {}
        made = mesh_cells(d.get("mesh_made")) if d else ["-", "-"]
        rows.append("| " + " | ".join([
            str(r["round"]), r["pass"], r.get("mesh_source") or "-", *mesh_cells(r.get("mesh")),
            _f(d.get("fused_points"), "d"), *made, _f(r.get("points_track3"), "d"), _f(ev.get("rmse_x100"), ".3f"),
            _f(ev.get("ssim"), ".4f"), _f(r.get("seconds"), ".1f")]) + " |")
    text = "\n".join(rows) + "\n"
    by = {r["round"]: r for r in records}
    if 1 in by and 2 in by and by[1].get("eval") and by[2].get("eval"):
        a, b = by[1]["eval"], by[2]["eval"]
        verdict = "yes" if b["rmse_x100"] < a["rmse_x100"] else "no"
        text += (f"\nround 2 beats round 1: {verdict} (RMSE x100 {a['rmse_x100']:.3f} -> {b['rmse_x100']:.3f}, "
                 f"SSIM {a['ssim']:.4f} -> {b['ssim']:.4f})\n")
    else:
        text += "\nround 2 beats round 1: not known (rounds 1 and 2 with ground truth are not both complete)\n"
    return text


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="dense_check.py", description=__doc__.split("\n")[0])
    ap.add_argument("--loop", type=Path, required=True)
    ap.add_argument("--out", type=Path)
    a = ap.parse_args(argv)
    text = check_table(a.loop)
    if a.out:
        hlr_loop.write_atomic(a.out, text)
    sys.stdout.write(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
