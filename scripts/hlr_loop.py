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
                             [--mesh PLY] [--mesh-source TEXT] [--mesh-made PLY] [--true-mesh PLY]
                             --seconds S --out FILE
  python3 hlr_loop.py table --loop L [--out FILE]
  python3 hlr_loop.py summary --loop L               (the short table of EVALUATION.md, oracle rows included)
  python3 hlr_loop.py get FILE KEY[.KEY...]          (a value of a JSON file, for shell scripts)
and, with numpy and pycolmap:
  python3 hlr_loop.py measure --loop L
      adds to every complete round's record the cross-view colour spread of its triangulated points and the
      number of points with track length >= 3 (`colour_spread`, `points_track3`; see `measure`), and, on an
      `hlr synth` workspace, the mesh distances below where the record lacks them; prints the table and the
      colour spread's parts.

Mesh distance (`mesh_distance_mm`, `mesh_made_distance_mm`; needs numpy, uses scipy where it is installed): on a
workspace with a true mesh (`hlr synth` writes W/ground_truth/mesh.ply, in the frame of W/sparse/0, in metres),
the mean over the vertices of the mesh the round's `hlr run` used (and of the mesh the round made from its pass)
of the distance to the nearest point of the true mesh's triangles, in mm (`mesh_distances`: exact). The loop's
passes triangulate with W's poses kept (`point_triangulator --input_path W/sparse/0`, which holds every pose
constant), so their points and the meshes made from them are in W's frame, the true mesh's: no alignment is
needed or done. `record` computes them where --true-mesh is given and numpy can be imported by the python that
runs it; otherwise it says why on stderr and leaves them null, for `measure` to fill in.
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


def final_path(path: str | None) -> str | None:
    """`path` with a `round_N.partial` folder named as it is once the round is complete (`round_N`)."""
    return None if path is None else re.sub(r"(^|/)(round_\d+)\.partial(?=/|$)", r"\1\2", str(path))


def make_record(round_: int, images: str, model: str, stats: dict, *, report: dict | None = None,
                ev: dict | None = None, mesh: str | None = None, mesh_source: str | None = None,
                seconds: float | None = None, mesh_made: str | None = None,
                true_mesh: str | None = None) -> dict:
    """One round's record. `mesh_made`: the mesh the round made from its pass (where it is now; the record
    names it as it will be once the round is renamed). `true_mesh`: the capture's true mesh, for the mesh
    distances (`add_mesh_distances`; left null, with a line on stderr, where numpy cannot be imported)."""
    rec = {"round": round_, "pass": "original" if round_ == 0 else "cleaned", "images": str(images),
           "model": str(model), "mesh": mesh, "mesh_source": mesh_source, **stats}
    rec["mesh_covered_px"] = None
    if report is not None:
        rec.update(hlr_objective(report))
        rec["mesh"] = report.get("mesh", mesh)
        views = report.get("views") or []
        if views and all("covered" in v for v in views):
            # The pixels the mesh covers, per view (mean): a mesh near the true surface but over a small part
            # of it has a small distance and leaves most of each image to the passthrough.
            rec["mesh_covered_px"] = sum(v["covered"] for v in views) / len(views)
    else:
        rec["objective"] = None
    rec["mesh_vertices"] = ply_vertices(rec["mesh"])
    rec["mesh_made"] = final_path(mesh_made)
    rec["mesh_made_vertices"] = ply_vertices(mesh_made)
    rec["mesh_distance_mm"] = rec["mesh_made_distance_mm"] = None
    rec["true_mesh"] = str(true_mesh) if true_mesh else None
    if true_mesh:
        try:
            import numpy  # noqa: F401
        except ImportError:
            print(f"hlr_loop: round {round_}: mesh distance to {true_mesh} not measured: numpy cannot be imported "
                  f"by {sys.executable} (set PYTHON to a python with numpy, such as .venv/bin/python, or run "
                  "`hlr_loop.py measure --loop L` with one afterwards)", file=sys.stderr)
        else:
            add_mesh_distances(rec, true_mesh, made_now=mesh_made)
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
    head += ["mesh (vertices, from)", "mesh distance (mm)", "mesh made (vertices, distance mm)", "hlr objective",
             "RMSE x100", "SSIM", "leak x100"]
    rows = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for r in records:
        ev = r.get("eval") or {}
        cells = [str(r["round"]), r["pass"], str(r["registered_images"]), str(r["points"]),
                 _f(r["mean_track_length"], ".3f"), _f(r["mean_reprojection_error_px"], ".4f")]
        if spread:
            cells += [_f(r.get("points_track3"), "d"), _f(r.get("colour_spread"), ".3f")]
        mesh = "-" if r.get("mesh_vertices") is None else f"{r['mesh_vertices']}, {r.get('mesh_source') or '?'}"
        made = "-" if r.get("mesh_made_vertices") is None else \
            f"{r['mesh_made_vertices']}, {_f(r.get('mesh_made_distance_mm'), '.3f')}"
        cells += [mesh, _f(r.get("mesh_distance_mm"), ".3f"), made, _f(r.get("objective"), ".6g"),
                  _f(ev.get("rmse_x100"), ".3f"), _f(ev.get("ssim"), ".4f"), _f(ev.get("specular_leak_x100"), ".3f")]
        rows.append("| " + " | ".join(cells) + " |")
    return "\n".join(rows) + "\n"


# --- measures that need numpy and pycolmap ----------------------------------------------------------------

PLY_TYPES = {"float": "<f4", "float32": "<f4", "double": "<f8", "float64": "<f8", "uchar": "u1", "uint8": "u1",
             "char": "i1", "int8": "i1", "ushort": "<u2", "uint16": "<u2", "short": "<i2", "int16": "<i2",
             "int": "<i4", "int32": "<i4", "uint": "<u4", "uint32": "<u4"}


def read_mesh(path):
    """Vertices (N, 3) and triangles (M, 3) of a binary little-endian PLY (COLMAP's poisson_mesher, hlr synth's
    meshes); anything else is an error naming the file. Needs numpy."""
    import numpy as np
    try:
        data = Path(path).read_bytes()
    except FileNotFoundError:
        raise SystemExit(f"hlr_loop: {path}: no such file")
    end = data.find(b"end_header\n")
    if not data.startswith(b"ply") or end < 0:
        raise SystemExit(f"hlr_loop: {path}: not a PLY file")
    header = data[:end].decode("ascii", "replace").splitlines()
    if "format binary_little_endian 1.0" not in header:
        raise SystemExit(f"hlr_loop: {path}: not a binary little-endian PLY")
    elements = []
    for line in header:
        w = line.split()
        if w and w[0] == "element":
            elements.append((w[1], int(w[2]), []))
        elif w and w[0] == "property":
            if not elements:
                raise SystemExit(f"hlr_loop: {path}: a PLY property before any element")
            elements[-1][2].append(w[1:])
    offset, verts, faces = end + len(b"end_header\n"), None, np.zeros((0, 3), np.int64)
    for name, count, props in elements:
        try:
            if name == "vertex":
                dt = np.dtype([(q[-1], PLY_TYPES[q[0]]) for q in props])
                a = np.frombuffer(data, dt, count, offset)
                verts = np.stack([a["x"], a["y"], a["z"]], 1).astype(np.float64)
            elif name == "face" and len(props) == 1 and props[0][0] == "list":
                _, ctype, itype, _ = props[0]
                dt = np.dtype([("n", PLY_TYPES[ctype]), ("v", PLY_TYPES[itype], 3)])
                a = np.frombuffer(data, dt, count, offset)
                if count and not (a["n"] == 3).all():
                    raise SystemExit(f"hlr_loop: {path}: faces that are not triangles")
                faces = a["v"].astype(np.int64)
            else:
                raise SystemExit(f"hlr_loop: {path}: PLY element '{name}' is not read here")
        except (KeyError, ValueError) as e:
            raise SystemExit(f"hlr_loop: {path}: PLY element '{name}' cannot be read ({e!r}: truncated, or a "
                             "property type not read here)")
        offset += dt.itemsize * count
    if verts is None:
        raise SystemExit(f"hlr_loop: {path}: no vertices")
    if len(faces) and (faces.min() < 0 or faces.max() >= len(verts)):
        raise SystemExit(f"hlr_loop: {path}: a face names a vertex that is not there")
    return verts, faces


def point_triangle_distance(p, a, b, c):
    """Exact distance of points p (..., 3) to triangles (a, b, c) (broadcasting; Ericson's closest point):
    to the plane where p projects inside the triangle, else to the nearest edge. Needs numpy."""
    import numpy as np
    ab, ac, ap = b - a, c - a, p - a
    d1, d2 = (ab * ap).sum(-1), (ac * ap).sum(-1)
    bp = p - b
    d3, d4 = (ab * bp).sum(-1), (ac * bp).sum(-1)
    cp = p - c
    d5, d6 = (ab * cp).sum(-1), (ac * cp).sum(-1)
    va, vb, vc = d3 * d6 - d5 * d4, d5 * d2 - d1 * d6, d1 * d4 - d3 * d2
    denom = np.where(va + vb + vc == 0, 1e-300, va + vb + vc)
    v, w = vb / denom, vc / denom
    q = a + v[..., None] * ab + w[..., None] * ac  # inside: the projection onto the plane

    def seg(x, y):
        xy = y - x
        t = np.clip(((p - x) * xy).sum(-1) / np.maximum((xy * xy).sum(-1), 1e-300), 0.0, 1.0)
        return np.linalg.norm(p - (x + t[..., None] * xy), axis=-1)

    inside = (va >= 0) & (vb >= 0) & (vc >= 0)
    edges = np.minimum(np.minimum(seg(a, b), seg(b, c)), seg(c, a))
    return np.where(inside, np.linalg.norm(p - q, axis=-1), edges)


def mesh_distances(points, verts, faces, *, k: int = 16, use_scipy: bool | None = None):
    """The distance of each of `points` (N, 3) to the nearest point of the triangles (verts, faces), exact.

    Each point is tested exactly (`point_triangle_distance`) against the k triangles whose centroids are nearest
    (scipy's cKDTree where scipy is installed and `use_scipy` is not False; else brute force in numpy, chunked).
    A triangle outside those k lies at least d_k - R away, d_k the k-th centroid's distance and R the largest
    distance of a triangle's vertex from its centroid; where the best found is above that bound the point is
    tested again with 8 times as many triangles, until the bound holds or every triangle is tested. So the
    result is the exact nearest-triangle distance, not a nearest-vertex or nearest-centroid approximation."""
    import numpy as np
    points = np.asarray(points, np.float64).reshape(-1, 3)
    verts, faces = np.asarray(verts, np.float64), np.asarray(faces, np.int64)
    if len(faces) == 0:
        raise ValueError("the mesh has no triangles: no distance to it")
    tri = verts[faces]
    cen = tri.mean(1)
    radius = float(np.sqrt(((tri - cen[:, None, :]) ** 2).sum(-1)).max())
    m = len(cen)
    tree = None
    if use_scipy is not False:
        try:
            from scipy.spatial import cKDTree
            tree = cKDTree(cen)
        except ImportError:
            if use_scipy:
                raise
    c2 = (cen * cen).sum(1)

    def nearest(q, kk):
        """(the kk-th nearest centroid's distance, the kk nearest triangles' indices) per point of q."""
        if kk >= m:
            idx = np.broadcast_to(np.arange(m), (len(q), m))
            return np.full(len(q), np.inf), idx
        if tree is not None:
            dist, idx = tree.query(q, k=kk)
            dist, idx = dist.reshape(len(q), kk), idx.reshape(len(q), kk)
            return dist[:, -1], idx
        d2 = np.maximum(c2[None, :] - 2.0 * q @ cen.T + (q * q).sum(1)[:, None], 0.0)
        idx = np.argpartition(d2, kk - 1, axis=1)[:, :kk]
        return np.sqrt(np.take_along_axis(d2, idx, 1).max(1)), idx

    out = np.full(len(points), np.nan)
    todo = np.arange(len(points))
    kk = max(1, min(k, m))
    while len(todo):
        left = []
        step = max(1, 200_000 // kk) if tree is not None else max(1, min(256, 2_000_000 // m, 200_000 // kk))
        for i in range(0, len(todo), step):
            ids = todo[i:i + step]
            q = points[ids]
            dk, idx = nearest(q, kk)
            t = tri[idx]
            d = point_triangle_distance(q[:, None, :], t[:, :, 0], t[:, :, 1], t[:, :, 2]).min(1)
            done = d <= dk - radius
            out[ids[done]] = d[done]
            left.append(ids[~done])
        todo = np.concatenate(left)
        kk = min(kk * 8, m)
    return out


def mean_mesh_distance(mesh_path, true_verts, true_faces) -> float:
    """The mean over the vertices of the mesh in `mesh_path` of their distance to the mesh (true_verts,
    true_faces) (`mesh_distances`), in the files' unit."""
    verts, _ = read_mesh(mesh_path)
    if len(verts) == 0:
        raise SystemExit(f"hlr_loop: {mesh_path}: a mesh with no vertices")
    return float(mesh_distances(verts, true_verts, true_faces).mean())


def add_mesh_distances(rec: dict, true_mesh, *, made_now: str | None = None) -> dict:
    """Sets `mesh_distance_mm` (the mesh the round's hlr run used) and `mesh_made_distance_mm` (the mesh the round
    made; `made_now`: where that file is now, if not yet at the record's `mesh_made`) of record `rec`, against
    `true_mesh` (hlr synth's ground_truth/mesh.ply: metres, so x 1000 for mm). Needs numpy."""
    tv, tf = read_mesh(true_mesh)
    rec["true_mesh"] = str(true_mesh)
    for key, path in (("mesh_distance_mm", rec.get("mesh")), ("mesh_made_distance_mm", made_now or rec.get("mesh_made"))):
        rec[key] = None if not path else mean_mesh_distance(path, tv, tf) * 1e3
    return rec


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
    what is left with no highlight at all: keypoint placement on fine texture, 8-bit rounding); and where W has a
    true mesh and the record lacks them, the mesh distances (`add_mesh_distances`)."""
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
        true_mesh = ws / "ground_truth/mesh.ply"
        if true_mesh.is_file() and (r.get("mesh_distance_mm") is None and r.get("mesh")
                                    or r.get("mesh_made_distance_mm") is None and r.get("mesh_made")):
            add_mesh_distances(r, true_mesh)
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


def oracle_records(loop: Path) -> list[dict]:
    """The records scripts/loop_oracle.py leaves in L/oracle_noisy/ and L/oracle_noisefree/ (those present)."""
    out = []
    for name in ("oracle_noisy", "oracle_noisefree"):
        f = Path(loop) / name / "stats.json"
        if f.is_file():
            out.append(read_json(f))
    return out


def summary_table(records: list[dict], oracles: list[dict] = ()) -> str:
    """The loop's short table (EVALUATION.md): per round, then per oracle pass, the registered images, points,
    points with track length >= 3, mean reprojection error, the mesh hlr used (vertices, mean distance to the true
    mesh, the pixels it covers per view in hlr's report), hlr eval's RMSE x100 and SSIM. '-' where a figure is not measured (no ground truth, no mesh)."""
    head = ["round", "pass", "registered images", "points", "points, track >= 3", "mean reproj. error (px)",
            "mesh used (vertices)", "mesh distance (mm)", "pixels the mesh covers (per view)", "RMSE x100", "SSIM"]
    rows = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for r in [*records, *oracles]:
        ev = r.get("eval") or {}
        rows.append("| " + " | ".join([
            "-" if r.get("round") is None else str(r["round"]), r["pass"], str(r["registered_images"]),
            str(r["points"]), _f(r.get("points_track3"), "d"), _f(r["mean_reprojection_error_px"], ".4f"),
            _f(r.get("mesh_vertices"), "d"), _f(r.get("mesh_distance_mm"), ".3f"), _f(r.get("mesh_covered_px"), ".0f"),
            _f(ev.get("rmse_x100"), ".3f"),
            _f(ev.get("ssim"), ".4f")]) + " |")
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
    r.add_argument("--mesh-made", help="the mesh the round made from its pass")
    r.add_argument("--true-mesh", help="the capture's true mesh (hlr synth: W/ground_truth/mesh.ply)")
    r.add_argument("--seconds", type=float)
    r.add_argument("--out", type=Path, required=True)
    t = sub.add_parser("table", help="print (and write) the table of a loop folder's complete rounds")
    t.add_argument("--loop", type=Path, required=True)
    t.add_argument("--out", type=Path)
    su = sub.add_parser("summary", help="print the short table of the rounds and oracle passes (EVALUATION.md)")
    su.add_argument("--loop", type=Path, required=True)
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
                          mesh=a.mesh, mesh_source=a.mesh_source, seconds=a.seconds, mesh_made=a.mesh_made,
                          true_mesh=a.true_mesh)
        write_atomic(a.out, json.dumps(rec, indent=1) + "\n")
    elif a.cmd == "table":
        text = table(complete_rounds(a.loop))
        if a.out:
            write_atomic(a.out, text)
        sys.stdout.write(text)
    elif a.cmd == "summary":
        sys.stdout.write(summary_table(complete_rounds(a.loop), oracle_records(a.loop)))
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
