"""colmap-io against files the COLMAP 3.8 CLI itself wrote: feature_extractor, exhaustive_matcher, mapper and
model_converter on a textured cube that the test renders, then the database and the model read by `hlr inspect`
and checked against `colmap model_analyzer` and the database's own SQL."""

from __future__ import annotations

import filecmp
import re
import shutil
import sqlite3
from pathlib import Path

import numpy as np
import pycolmap
import pytest

from conftest import colmap, hlr_json, run_hlr
from scenes import render_cube_scene

pytestmark = pytest.mark.skipif(shutil.which("colmap") is None, reason="COLMAP CLI not installed")


@pytest.fixture(scope="module")
def colmap38_ws(tmp_path_factory):
    root = tmp_path_factory.mktemp("cube")
    views = render_cube_scene(root / "images")
    db = root / "database.db"
    colmap("feature_extractor", "--database_path", db, "--image_path", root / "images",
           "--ImageReader.single_camera", 1, "--ImageReader.camera_model", "SIMPLE_RADIAL",
           "--SiftExtraction.use_gpu", 0, "--SiftExtraction.num_threads", 2)
    colmap("exhaustive_matcher", "--database_path", db, "--SiftMatching.use_gpu", 0)
    (root / "sparse").mkdir()
    colmap("mapper", "--database_path", db, "--image_path", root / "images", "--output_path", root / "sparse")
    (root / "sparse_txt").mkdir()
    colmap("model_converter", "--input_path", root / "sparse/0", "--output_path", root / "sparse_txt",
           "--output_type", "TXT")
    return root, views


def analyzer(path: Path) -> dict:
    out = colmap("model_analyzer", "--path", path)
    get = lambda key: float(re.search(rf"{key}:\s*([0-9.]+)", out).group(1))  # noqa: E731
    return {k: get(k) for k in ("Cameras", "Images", "Registered images", "Points", "Observations")}


@pytest.mark.parametrize("sub", ["sparse/0", "sparse_txt"])
def test_model_matches_model_analyzer(hlr, colmap38_ws, sub):
    root, views = colmap38_ws
    rep = hlr_json(hlr, "inspect", "--workspace", root, "--sparse", root / sub, "--json")
    ref = analyzer(root / sub)
    assert rep["sparse_format"] == ("binary" if sub == "sparse/0" else "text")
    assert len(rep["cameras"]) == ref["Cameras"] == 1
    assert len(rep["images"]) == ref["Registered images"] >= len(views) - 1
    assert rep["num_points3D"] == ref["Points"] > 100
    assert rep["rigs"] is None and rep["frames"] is None
    cam = rep["cameras"][0]
    assert cam["model"] == "SIMPLE_RADIAL" and (cam["width"], cam["height"]) == (480, 360)
    rec = pycolmap.Reconstruction(str(root / sub))
    for im in rep["images"]:
        pose = rec.images[im["id"]].cam_from_world()
        q = pose.rotation.quat
        np.testing.assert_allclose(im["qvec"], [q[3], q[0], q[1], q[2]], atol=1e-9)
        np.testing.assert_allclose(im["tvec"], pose.translation, atol=1e-9)
    # Observations: the sum of points2D with a 3D point equals the analyzer's count.
    obs = sum(sum(1 for p in rec.images[im["id"]].points2D if p.has_point3D()) for im in rep["images"])
    assert obs == ref["Observations"]


def test_database_38_matches_sql(hlr, colmap38_ws):
    root, views = colmap38_ws
    db = hlr_json(hlr, "inspect", "--workspace", root, "--json")["database"]
    assert db["schema"] == "3.8"
    con = sqlite3.connect(root / "database.db")
    one = lambda q: con.execute(q).fetchone()[0] or 0  # noqa: E731
    assert db["num_cameras"] == one("select count(*) from cameras") == 1
    assert db["num_images"] == one("select count(*) from images") == len(views)
    assert db["num_keypoints"] == one("select sum(rows) from keypoints") > 1000
    assert db["num_matched_pairs"] == one("select count(*) from matches where rows > 0")
    assert db["num_verified_pairs"] == one("select count(*) from two_view_geometries where rows > 0") > 0


def test_colmap38_binary_round_trip_is_byte_identical(hlr, colmap38_ws, tmp_path):
    root, _ = colmap38_ws
    run_hlr(hlr, "convert", "--input", root / "sparse/0", "--output", tmp_path / "bin", "--output-type", "BIN")
    for f in ("cameras.bin", "images.bin", "points3D.bin"):
        assert filecmp.cmp(root / "sparse/0" / f, tmp_path / "bin" / f, shallow=False), f
    assert not (tmp_path / "bin" / "rigs.bin").exists()


def test_colmap38_reads_hlr_written_text(hlr, colmap38_ws, tmp_path):
    """COLMAP 3.8 itself reads a model hlr wrote (text), and analyses it the same."""
    root, _ = colmap38_ws
    run_hlr(hlr, "convert", "--input", root / "sparse/0", "--output", tmp_path / "txt", "--output-type", "TXT")
    assert analyzer(tmp_path / "txt") == analyzer(root / "sparse/0")
