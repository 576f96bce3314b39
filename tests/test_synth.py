"""`hlr synth` workspaces read by pycolmap 4.x and by the COLMAP 3.8 CLI, and COLMAP 3.8 run for real on its
images: SIFT features in every view, and points triangulated with the true poses lying on the true surface."""

from __future__ import annotations

import json
import re
import shutil
import sqlite3
from pathlib import Path

import numpy as np
import pycolmap
import pytest
from scipy.spatial import cKDTree

from colmap_steps import triangulate_with_known_poses
from conftest import colmap, hlr_json, run_hlr

HAVE_COLMAP = shutil.which("colmap") is not None


# ---------------------------------------------------------------------------------------------------------------
# Helpers: the true mesh (binary PLY as hlr writes it) and exact point-to-mesh distances.


def read_ply(path: Path) -> tuple[np.ndarray, np.ndarray]:
    """Vertices (N, 3) and triangles (M, 3) of a binary little-endian PLY with a triangle face list."""
    data = path.read_bytes()
    end = data.index(b"end_header\n") + len(b"end_header\n")
    header = data[:end].decode().splitlines()
    assert "format binary_little_endian 1.0" in header
    elements = []
    for line in header:
        w = line.split()
        if w[0] == "element":
            elements.append((w[1], int(w[2]), []))
        elif w[0] == "property":
            elements[-1][2].append(w[1:])
    types = {"float": "<f4", "double": "<f8", "uchar": "u1", "char": "i1", "int": "<i4", "uint": "<u4"}
    offset, vertices, faces = end, None, None
    for name, count, props in elements:
        if name == "vertex":
            dt = np.dtype([(p[-1], types[p[0]]) for p in props])
            arr = np.frombuffer(data, dt, count, offset)
            vertices = np.stack([arr["x"], arr["y"], arr["z"]], 1).astype(float)
        elif name == "face":
            ((_, count_type, index_type, _),) = props
            dt = np.dtype([("n", types[count_type]), ("v", types[index_type], 3)])
            arr = np.frombuffer(data, dt, count, offset)
            assert (arr["n"] == 3).all()
            faces = arr["v"].astype(np.int64)
        else:
            raise AssertionError(f"unexpected PLY element {name}")
        offset += dt.itemsize * count
    return vertices, faces


def _segment_distance(p, a, b):
    ab = b - a
    t = np.clip(((p - a) * ab).sum(-1) / np.maximum((ab * ab).sum(-1), 1e-300), 0.0, 1.0)
    return np.linalg.norm(p - (a + t[..., None] * ab), axis=-1)


def point_triangle_distance(p, a, b, c):
    """Exact Euclidean distance from points to triangles (broadcasting): to the plane where the point projects
    inside the triangle, else to the nearest edge."""
    ab, ac = b - a, c - a
    n = np.cross(ab, ac)
    n = n / np.maximum(np.linalg.norm(n, axis=-1, keepdims=True), 1e-300)
    d = ((p - a) * n).sum(-1)
    q = p - d[..., None] * n - a
    d00, d01, d11 = (ab * ab).sum(-1), (ab * ac).sum(-1), (ac * ac).sum(-1)
    d20, d21 = (q * ab).sum(-1), (q * ac).sum(-1)
    den = np.maximum(d00 * d11 - d01 * d01, 1e-300)
    v = (d11 * d20 - d01 * d21) / den
    w = (d00 * d21 - d01 * d20) / den
    inside = (v >= 0) & (w >= 0) & (v + w <= 1)
    edge = np.minimum(np.minimum(_segment_distance(p, a, b), _segment_distance(p, b, c)), _segment_distance(p, c, a))
    return np.where(inside, np.abs(d), edge)


def distance_to_mesh(points: np.ndarray, vertices: np.ndarray, faces: np.ndarray, k: int = 16) -> np.ndarray:
    """Distance of each point to the mesh: exact against the k triangles with the nearest centroids (the head's
    triangles are a few millimetres wide and the points within millimetres of the surface, so the nearest
    triangle is always among them; checked against brute force in `test_mesh_distance_is_exact`)."""
    tri = vertices[faces]
    _, idx = cKDTree(tri.mean(1)).query(points, k=k)
    t = tri[idx]
    return point_triangle_distance(points[:, None, :], t[:, :, 0], t[:, :, 1], t[:, :, 2]).min(1)


def model_analyzer(path: Path) -> dict:
    out = colmap("model_analyzer", "--path", path)
    get = lambda key: float(re.search(rf"{key}:\s*([0-9.]+)", out).group(1))  # noqa: E731
    return {k: get(k) for k in ("Cameras", "Images", "Registered images", "Points", "Observations")}


# ---------------------------------------------------------------------------------------------------------------
# (a) Both formats: pycolmap, hlr inspect and COLMAP 3.8 read the same workspace.

VIEWS = 5


@pytest.fixture(scope="module", params=["colmap38", "colmap4"])
def synth_ws(request, hlr, tmp_path_factory):
    root = tmp_path_factory.mktemp(f"synth-{request.param}") / "ws"
    run_hlr(hlr, "synth", "--out", root, "--views", VIEWS, "--width", 150, "--height", 200, "--triangles", 20000,
            "--seed", 3, "--format", request.param, "--quiet")
    return root, request.param


def test_layout(synth_ws):
    root, _ = synth_ws
    names = [f"cam{i:02}.png" for i in range(VIEWS)]
    assert sorted(p.name for p in (root / "images").iterdir()) == names
    for sub in ("diffuse", "specular", "mask"):
        assert sorted(p.name for p in (root / "ground_truth" / sub).iterdir()) == names
    for sub in ("diffuse-linear", "specular-linear", "render-linear"):
        assert sorted(p.name for p in (root / "ground_truth" / sub).iterdir()) == [n[:-4] + ".exr" for n in names]
    for f in ("database.db", "dense/meshed-poisson.ply", "ground_truth/mesh.ply", "ground_truth/meta.json"):
        assert (root / f).is_file(), f
    meta = json.loads((root / "ground_truth/meta.json").read_text())
    assert meta["seed"] == 3 and len(meta["views"]) == VIEWS
    assert 1 <= len(meta["lighting"]["lights"]) <= 3
    assert abs(np.linalg.norm(meta["lighting"]["chromaticity"]) - 1) < 1e-12


def test_pycolmap_reads_the_model_and_agrees_with_inspect(hlr, synth_ws):
    root, fmt = synth_ws
    rep = hlr_json(hlr, "inspect", "--workspace", root, "--json")
    rec = pycolmap.Reconstruction(str(root / "sparse/0"))
    assert rep["sparse_format"] == "binary"
    assert len(rep["cameras"]) == rec.num_cameras() == 1
    for c in rep["cameras"]:
        cam = rec.cameras[c["id"]]
        assert c["model"] == cam.model.name == "SIMPLE_RADIAL"
        assert (c["width"], c["height"]) == (cam.width, cam.height) == (150, 200)
        np.testing.assert_allclose(c["params"], cam.params, rtol=0, atol=1e-12)
    assert len(rep["images"]) == rec.num_images() == VIEWS
    for im in rep["images"]:
        ref = rec.images[im["id"]]
        assert im["name"] == ref.name == f"cam{im['id'] - 1:02}.png"
        assert im["camera_id"] == ref.camera_id == 1
        pose = ref.cam_from_world()
        q = pose.rotation.quat  # x, y, z, w
        np.testing.assert_allclose(im["qvec"], [q[3], q[0], q[1], q[2]], rtol=0, atol=1e-9)
        np.testing.assert_allclose(im["tvec"], pose.translation, rtol=0, atol=1e-9)
        assert im["num_points2D"] == ref.num_points2D() > 500
    assert rep["num_points3D"] == rec.num_points3D() > 1000
    if fmt == "colmap4":
        assert rep["rigs"] == rec.num_rigs() == 1
        assert rep["frames"] == rec.num_frames() == VIEWS
        assert (root / "sparse/0/rigs.bin").is_file() and (root / "sparse/0/frames.bin").is_file()
    else:
        assert rep["rigs"] is None and rep["frames"] is None
        assert not (root / "sparse/0/rigs.bin").exists()
    # Every observation is the true point's projection, tracks of two views or more.
    for p in rec.points3D.values():
        assert p.track.length() >= 2
        for el in p.track.elements:
            im = rec.images[el.image_id]
            xy = im.points2D[el.point2D_idx].xy
            np.testing.assert_allclose(im.project_point(p.xyz), xy, rtol=0, atol=1e-6)
    # The rough mesh carries normals and colours; the true mesh lies under the points.
    assert rep["mesh"]["has_normals"] and rep["mesh"]["has_colors"]
    vertices, faces = read_ply(root / "ground_truth/mesh.ply")
    pts = np.array([p.xyz for p in rec.points3D.values()])
    assert distance_to_mesh(pts, vertices, faces).max() < 1e-6


def test_database_agrees(hlr, synth_ws, tmp_path):
    root, fmt = synth_ws
    rep = hlr_json(hlr, "inspect", "--workspace", root, "--json")["database"]
    rec = pycolmap.Reconstruction(str(root / "sparse/0"))
    keypoints = {i.image_id: i.num_points2D() for i in rec.images.values()}
    assert rep["num_cameras"] == 1 and rep["num_images"] == VIEWS
    assert rep["num_keypoints"] == sum(keypoints.values())
    assert rep["num_matched_pairs"] == 0
    if fmt == "colmap4":
        assert rep["schema"] == "4.x"
        db = pycolmap.Database.open(str(root / "database.db"))
        try:
            assert db.num_cameras() == 1 and db.num_images() == VIEWS
            assert db.num_rigs() == 1 and db.num_frames() == VIEWS
            for im in db.read_all_images():
                assert im.name == rec.images[im.image_id].name
                assert db.num_keypoints_for_image(im.image_id) == keypoints[im.image_id]
                kp = db.read_keypoints(im.image_id)
                np.testing.assert_allclose(kp[:, :2], [p.xy for p in rec.images[im.image_id].points2D], atol=1e-4)
        finally:
            db.close()
    else:
        assert rep["schema"] == "3.8"
        con = sqlite3.connect(root / "database.db")
        cols = [r[1] for r in con.execute("pragma table_info(images)")]
        assert "prior_qw" in cols
        assert con.execute("select count(*) from sqlite_master where name = 'rigs'").fetchone()[0] == 0
        rows = dict(con.execute("select image_id, rows from keypoints"))
        assert rows == keypoints
        assert {r[0] for r in con.execute("select cols from keypoints")} == {6}
        con.close()
        if HAVE_COLMAP:
            # COLMAP 3.8 itself reads every table of it (database_merger copies cameras, images, keypoints).
            colmap("database_creator", "--database_path", tmp_path / "empty.db")
            colmap("database_merger", "--database_path1", root / "database.db", "--database_path2",
                   tmp_path / "empty.db", "--merged_database_path", tmp_path / "merged.db")
            merged = sqlite3.connect(tmp_path / "merged.db")
            assert dict(merged.execute("select image_id, rows from keypoints")) == keypoints
            assert merged.execute("select model, width, height from cameras").fetchall() == [(2, 150, 200)]


@pytest.mark.skipif(not HAVE_COLMAP, reason="COLMAP CLI not installed")
def test_colmap38_reads_the_model(synth_ws):
    root, _ = synth_ws
    rec = pycolmap.Reconstruction(str(root / "sparse/0"))
    ref = model_analyzer(root / "sparse/0")
    assert ref["Cameras"] == 1 and ref["Registered images"] == VIEWS
    assert ref["Points"] == rec.num_points3D()
    assert ref["Observations"] == rec.compute_num_observations()


def test_mesh_distance_is_exact(synth_ws):
    root, _ = synth_ws
    vertices, faces = read_ply(root / "ground_truth/mesh.ply")
    rng = np.random.default_rng(0)
    pts = vertices[rng.integers(0, len(vertices), 40)] + rng.normal(0, 0.002, (40, 3))
    fast = distance_to_mesh(pts, vertices, faces)
    tri = vertices[faces]
    brute = np.array([point_triangle_distance(p[None], tri[:, 0], tri[:, 1], tri[:, 2]).min() for p in pts])
    np.testing.assert_allclose(fast, brute, rtol=0, atol=1e-12)


# ---------------------------------------------------------------------------------------------------------------
# (b) COLMAP 3.8 for real on the synthetic images.

CLI_VIEWS, CLI_W, CLI_H = 8, 600, 800
MIN_KEYPOINTS = 1500


@pytest.mark.skipif(not HAVE_COLMAP, reason="COLMAP CLI not installed")
def test_colmap38_features_and_triangulation_with_true_poses(hlr, tmp_path):
    ws = tmp_path / "ws"
    run_hlr(hlr, "synth", "--out", ws, "--views", CLI_VIEWS, "--width", CLI_W, "--height", CLI_H, "--seed", 2,
            "--quiet")
    t = triangulate_with_known_poses(ws / "images", ws / "sparse/0", tmp_path / "colmap")
    tri, keypoints = t.reconstruction, t.keypoints
    verified = (t.verified_pairs, t.inlier_matches)
    pts = np.array([p.xyz for p in tri.points3D.values()])
    vertices, faces = read_ply(ws / "ground_truth/mesh.ply")
    size = float((vertices.max(0) - vertices.min(0)).max())
    dist = distance_to_mesh(pts, vertices, faces)
    median = float(np.median(dist))
    print(f"\nCOLMAP 3.8 on hlr synth ({CLI_VIEWS} views {CLI_W}x{CLI_H}): keypoints per view "
          f"{[keypoints[n] for n in sorted(keypoints)]}; verified pairs {verified[0]} ({verified[1]} inlier matches); "
          f"points triangulated {len(pts)}; distance to the true surface median {median * 1e3:.3f} mm, "
          f"90th percentile {np.percentile(dist, 90) * 1e3:.3f} mm (head size {size * 1e3:.0f} mm)")
    assert min(keypoints.values()) >= MIN_KEYPOINTS, keypoints
    assert tri.num_reg_images() == CLI_VIEWS
    assert len(pts) >= 800
    assert median < 0.002 * size
    assert np.percentile(dist, 90) < 0.01 * size
