"""colmap-io against pycolmap 4.x: models and databases pycolmap writes, read by `hlr inspect`, and models `hlr`
writes, read back by pycolmap."""

from __future__ import annotations

import filecmp
import sqlite3
from pathlib import Path

import numpy as np
import pycolmap
import pytest

from conftest import hlr_json, run_hlr


def synth(tmp: Path, num_rigs=2, cams_per_rig=2, frames=3, points=150, model=pycolmap.CameraModelId.OPENCV):
    opts = pycolmap.SyntheticDatasetOptions()
    opts.num_rigs = num_rigs
    opts.num_cameras_per_rig = cams_per_rig
    opts.num_frames_per_rig = frames
    opts.num_points3D = points
    opts.camera_width = 640
    opts.camera_height = 480
    opts.camera_model_id = model
    opts.camera_params = {
        pycolmap.CameraModelId.OPENCV: [500.0, 510.0, 320.0, 240.0, 0.01, -0.02, 0.001, 0.002],
        pycolmap.CameraModelId.SIMPLE_RADIAL: [500.0, 320.0, 240.0, 0.03],
    }[model]
    opts.prior_position = True
    db_path = tmp / "database.db"
    db = pycolmap.Database.open(str(db_path))
    rec = pycolmap.synthesize_dataset(opts, db)
    db.close()
    (tmp / "images").mkdir()
    for d in ("sparse/0", "sparse_txt"):
        (tmp / d).mkdir(parents=True)
    rec.write(str(tmp / "sparse/0"))
    rec.write_text(str(tmp / "sparse_txt"))
    return rec


@pytest.fixture
def ws(tmp_path):
    rec = synth(tmp_path)
    return tmp_path, rec


def check_against(report: dict, rec: pycolmap.Reconstruction):
    assert len(report["cameras"]) == rec.num_cameras()
    for c in report["cameras"]:
        cam = rec.cameras[c["id"]]
        assert c["model"] == cam.model.name
        assert (c["width"], c["height"]) == (cam.width, cam.height)
        np.testing.assert_allclose(c["params"], cam.params, rtol=0, atol=1e-12)
    assert len(report["images"]) == rec.num_images()
    for im in report["images"]:
        ref = rec.images[im["id"]]
        assert im["name"] == ref.name
        assert im["camera_id"] == ref.camera_id
        pose = ref.cam_from_world()
        q = pose.rotation.quat  # x, y, z, w
        np.testing.assert_allclose(im["qvec"], [q[3], q[0], q[1], q[2]], atol=1e-9)
        np.testing.assert_allclose(im["tvec"], pose.translation, atol=1e-9)
        assert im["num_points2D"] == ref.num_points2D()
    assert report["num_points3D"] == rec.num_points3D()


@pytest.mark.parametrize("sub", ["sparse/0", "sparse_txt"])
def test_inspect_agrees_with_pycolmap(hlr, ws, sub):
    root, rec = ws
    report = hlr_json(hlr, "inspect", "--workspace", root, "--sparse", root / sub, "--json")
    assert report["sparse_format"] == ("binary" if sub == "sparse/0" else "text")
    check_against(report, rec)
    assert report["rigs"] == rec.num_rigs()
    assert report["frames"] == rec.num_frames()


def test_inspect_database_4x_agrees_with_sql(hlr, ws):
    root, rec = ws
    report = hlr_json(hlr, "inspect", "--workspace", root, "--json")
    db = report["database"]
    assert db["schema"] == "4.x"
    con = sqlite3.connect(root / "database.db")
    one = lambda q: con.execute(q).fetchone()[0] or 0  # noqa: E731
    assert db["num_cameras"] == one("select count(*) from cameras") == rec.num_cameras()
    assert db["num_images"] == one("select count(*) from images") == rec.num_images()
    assert db["num_keypoints"] == one("select sum(rows) from keypoints")
    assert db["num_matched_pairs"] == one("select count(*) from matches where rows > 0")
    assert db["num_verified_pairs"] == one("select count(*) from two_view_geometries where rows > 0")
    assert db["num_keypoints"] > 0 and db["num_verified_pairs"] > 0


def test_binary_round_trip_is_byte_identical(hlr, ws, tmp_path_factory):
    root, _ = ws
    out = tmp_path_factory.mktemp("rt")
    run_hlr(hlr, "convert", "--input", root / "sparse/0", "--output", out, "--output-type", "BIN")
    for f in ("cameras.bin", "images.bin", "points3D.bin", "rigs.bin", "frames.bin"):
        assert filecmp.cmp(root / "sparse/0" / f, out / f, shallow=False), f


@pytest.mark.parametrize("kind", ["BIN", "TXT"])
def test_hlr_written_model_reads_back_in_pycolmap(hlr, ws, tmp_path_factory, kind):
    root, rec = ws
    out = tmp_path_factory.mktemp("conv")
    src = root / ("sparse_txt" if kind == "BIN" else "sparse/0")
    run_hlr(hlr, "convert", "--input", src, "--output", out, "--output-type", kind)
    back = pycolmap.Reconstruction(str(out))
    assert back.num_cameras() == rec.num_cameras()
    assert back.num_rigs() == rec.num_rigs() and back.num_frames() == rec.num_frames()
    for cid, cam in rec.cameras.items():
        assert back.cameras[cid].model == cam.model
        np.testing.assert_allclose(back.cameras[cid].params, cam.params, atol=1e-12)
    for iid, im in rec.images.items():
        b = back.images[iid]
        assert b.name == im.name and b.camera_id == im.camera_id
        np.testing.assert_allclose(b.cam_from_world().matrix(), im.cam_from_world().matrix(), atol=1e-9)
        assert b.num_points2D() == im.num_points2D()
        for p, q in zip(b.points2D, im.points2D):
            np.testing.assert_allclose(p.xy, q.xy, atol=1e-9)
            assert p.point3D_id == q.point3D_id
    assert back.num_points3D() == rec.num_points3D()
    for pid, p in rec.points3D.items():
        b = back.points3D[pid]
        np.testing.assert_allclose(b.xyz, p.xyz, atol=1e-9)
        assert list(b.color) == list(p.color)
        assert sorted((e.image_id, e.point2D_idx) for e in b.track.elements) == sorted(
            (e.image_id, e.point2D_idx) for e in p.track.elements
        )
