"""COLMAP 3.8 CLI steps the integration tests share: SIFT on CPU, exhaustive matching, and triangulation with
known poses (what a user's second pass on a cleaned workspace runs)."""

from __future__ import annotations

import sqlite3
from dataclasses import dataclass
from pathlib import Path

import pycolmap

from conftest import colmap


@dataclass
class Triangulation:
    reconstruction: pycolmap.Reconstruction
    keypoints: dict  # image name -> number of SIFT keypoints
    verified_pairs: int
    inlier_matches: int


def triangulate_with_known_poses(images: Path, truth_model: Path, work: Path) -> Triangulation:
    """feature_extractor and exhaustive_matcher on `images` into a fresh database, then point_triangulator with
    the cameras and poses of `truth_model`.

    COLMAP 3.8's point_triangulator wants the input model's image ids to name the same images as the database,
    and fills points2D from the database's keypoints; so the model given to it is a text copy of the true camera
    and poses with no points and no points2D, under the ids the new database gave the names.
    """
    truth = pycolmap.Reconstruction(str(truth_model))
    cam = next(iter(truth.cameras.values()))
    assert truth.num_cameras() == 1, "one shared camera expected"
    work.mkdir(parents=True, exist_ok=True)
    db = work / "features.db"
    colmap("feature_extractor", "--database_path", db, "--image_path", images,
           "--ImageReader.single_camera", 1, "--ImageReader.camera_model", cam.model.name,
           "--SiftExtraction.use_gpu", 0, "--SiftExtraction.num_threads", 2)
    colmap("exhaustive_matcher", "--database_path", db, "--SiftMatching.use_gpu", 0,
           "--SiftMatching.num_threads", 2)
    con = sqlite3.connect(db)
    ids = dict(con.execute("select name, image_id from images"))
    keypoints = {name: con.execute("select rows from keypoints where image_id = ?", (i,)).fetchone()[0]
                 for name, i in ids.items()}
    verified = con.execute("select count(*), sum(rows) from two_view_geometries where rows > 0").fetchone()
    con.close()
    assert sorted(ids) == sorted(im.name for im in truth.images.values())
    model = work / "true_poses"
    model.mkdir()
    (model / "cameras.txt").write_text(
        f"1 {cam.model.name} {cam.width} {cam.height} " + " ".join(repr(float(x)) for x in cam.params) + "\n")
    lines = []
    for im in truth.images.values():
        pose = im.cam_from_world()
        q = [float(x) for x in pose.rotation.quat]
        t = [float(x) for x in pose.translation]
        lines.append(f"{ids[im.name]} {q[3]!r} {q[0]!r} {q[1]!r} {q[2]!r} {t[0]!r} {t[1]!r} {t[2]!r} 1 {im.name}\n\n")
    (model / "images.txt").write_text("".join(lines))
    (model / "points3D.txt").write_text("")
    out = work / "triangulated"
    out.mkdir()
    colmap("point_triangulator", "--database_path", db, "--image_path", images, "--input_path", model,
           "--output_path", out)
    return Triangulation(pycolmap.Reconstruction(str(out)), keypoints, int(verified[0]), int(verified[1] or 0))
