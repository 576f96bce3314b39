"""`hlr run` on `hlr synth` workspaces: the output workspace's layout, that COLMAP 3.8 and pycolmap take it for
the next pass, and bad input that must be refused without writing anything."""

from __future__ import annotations

import hashlib
import json
import shutil
from pathlib import Path

import numpy as np
import pycolmap
import pytest

from colmap_steps import triangulate_with_known_poses
from conftest import run_hlr

HAVE_COLMAP = shutil.which("colmap") is not None


def tree_hash(root: Path) -> dict:
    return {str(p.relative_to(root)): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(root.rglob("*")) if p.is_file()}


@pytest.fixture(scope="module")
def small_ws(hlr, tmp_path_factory):
    ws = tmp_path_factory.mktemp("run") / "ws"
    run_hlr(hlr, "synth", "--out", ws, "--views", 6, "--width", 360, "--height", 480, "--seed", 3, "--quiet")
    return ws


@pytest.fixture(scope="module")
def run_out(hlr, small_ws):
    before = tree_hash(small_ws)
    out = small_ws.parent / "out"
    rep = json.loads(run_hlr(hlr, "run", "--workspace", small_ws, "--out", out, "--max-iters", 300, "--quiet",
                             "--json").stdout)
    assert tree_hash(small_ws) == before, "the input workspace was modified"
    return out, rep


def test_output_layout(small_ws, run_out):
    out, rep = run_out
    assert not (out.parent / "out.partial").exists()
    names = sorted(p.name for p in (small_ws / "images").iterdir())
    assert sorted(p.name for p in (out / "images").iterdir()) == names
    for f in ("cameras.bin", "images.bin", "points3D.bin"):
        assert (out / "sparse/0" / f).read_bytes() == (small_ws / "sparse/0" / f).read_bytes()
    assert (out / "database.db").read_bytes() == (small_ws / "database.db").read_bytes()
    for n in names:
        assert (out / "hlr/specular" / n).is_file()
        assert (out / "hlr/diffuse-linear" / f"{n}.exr").is_file()
        assert (out / "hlr/specular-linear" / f"{n}.exr").is_file()
    for f in ("lighting.json", "albedo.ply", "report.json"):
        assert (out / "hlr" / f).is_file()
    light = json.loads((out / "hlr/lighting.json").read_text())
    assert len(light["sh_coefficients"]) == 9
    assert abs(np.linalg.norm(light["chromaticity"]) - 1) < 1e-9
    assert len(rep["views"]) == len(names) and all(v["covered"] > 1000 for v in rep["views"])
    assert [s["model"] for s in rep["stages"]][:1] == ["mirror"]
    rec = pycolmap.Reconstruction(str(out / "sparse/0"))
    for im in rec.images.values():
        cam = rec.cameras[im.camera_id]
        from skimage.io import imread
        img = imread(out / "images" / im.name)
        assert img.shape[:2] == (cam.height, cam.width) and img.dtype == np.uint8


@pytest.mark.skipif(not HAVE_COLMAP, reason="COLMAP CLI not installed")
def test_output_is_a_workspace_colmap_takes(run_out, tmp_path):
    out, _ = run_out
    t = triangulate_with_known_poses(out / "images", out / "sparse/0", tmp_path)
    print(f"\nsecond pass on hlr run output: keypoints {sorted(t.keypoints.values())}, "
          f"verified pairs {t.verified_pairs}, points {t.reconstruction.num_points3D()}")
    assert min(t.keypoints.values()) > 250
    assert t.verified_pairs > 0
    assert t.reconstruction.num_reg_images() == len(t.keypoints)
    assert t.reconstruction.num_points3D() > 50


def copy_ws(src: Path, dst: Path) -> Path:
    shutil.copytree(src, dst)
    return dst


def refused(hlr, ws: Path, out: Path, must: tuple[str, ...], *extra):
    before = tree_hash(ws)
    p = run_hlr(hlr, "run", "--workspace", ws, "--out", out, "--max-iters", 50, "--quiet", *extra, check=False)
    assert p.returncode != 0, p.stdout
    assert "panicked" not in p.stderr
    for s in must:
        assert s in p.stderr, f"{s!r} not in {p.stderr!r}"
    assert not out.exists() and not out.with_name(out.name + ".partial").exists()
    assert tree_hash(ws) == before
    return p.stderr


def write_ply_ascii(path: Path, verts, faces):
    lines = ["ply", "format ascii 1.0", f"element vertex {len(verts)}", "property float x", "property float y",
             "property float z", f"element face {len(faces)}", "property list uchar int vertex_indices", "end_header"]
    lines += [" ".join(map(str, v)) for v in verts] + [f"3 {a} {b} {c}" for a, b, c in faces]
    path.write_text("\n".join(lines) + "\n")


def test_mesh_in_another_frame(hlr, small_ws, tmp_path):
    ws = copy_ws(small_ws, tmp_path / "ws")
    far = [(100 + x, 100 + y, 100 + z) for x, y, z in [(0, 0, 0), (0.1, 0, 0), (0, 0.1, 0), (0, 0, 0.1)]]
    write_ply_ascii(ws / "elsewhere.ply", far, [(0, 1, 2), (0, 2, 3), (0, 3, 1), (1, 3, 2)])
    refused(hlr, ws, tmp_path / "o", ("not seen by any camera", "coordinate frame"), "--mesh", ws / "elsewhere.ply")


def test_missing_image(hlr, small_ws, tmp_path):
    ws = copy_ws(small_ws, tmp_path / "ws")
    victim = sorted((ws / "images").iterdir())[2]
    victim.unlink()
    refused(hlr, ws, tmp_path / "o", (victim.name, "does not exist"))


def test_an_image_whose_pixels_cannot_be_decoded(hlr, small_ws, tmp_path):
    # The header is whole (the size checks pass before the run starts), the pixel data is cut short: the
    # image is decoded when its view is reached, and the run must still fail naming it, writing nothing.
    ws = copy_ws(small_ws, tmp_path / "ws")
    victim = sorted((ws / "images").iterdir())[3]
    data = victim.read_bytes()
    victim.write_bytes(data[: len(data) // 3])
    refused(hlr, ws, tmp_path / "o", (victim.name,))


def test_no_mesh_names_the_colmap_command(hlr, small_ws, tmp_path):
    ws = copy_ws(small_ws, tmp_path / "ws")
    (ws / "dense/meshed-poisson.ply").unlink()
    refused(hlr, ws, tmp_path / "o", ("no mesh found", "colmap poisson_mesher", "--mesh"))


def test_all_saturated(hlr, small_ws, tmp_path):
    from scenes import write_png
    ws = copy_ws(small_ws, tmp_path / "ws")
    for p in (ws / "images").iterdir():
        write_png(p, np.full((480, 360, 3), 255.0))
    refused(hlr, ws, tmp_path / "o", ("saturated",))


def test_robust_rounds_sets_the_alternation(hlr, small_ws, tmp_path):
    # The first pass takes N rounds and the warm second pass half as many, rounded up: 2 + 1.
    out = tmp_path / "o"
    run_hlr(hlr, "run", "--workspace", small_ws, "--out", out, "--robust-rounds", 2, "--quiet")
    report = json.loads((out / "hlr/report.json").read_text())
    assert report["settings"]["robust_rounds"] == 2
    assert [s["iterations"] for s in report["stages"] if s["model"] == "dichromatic"] == [3]
    zero = tmp_path / "zero"
    p = run_hlr(hlr, "run", "--workspace", small_ws, "--out", zero, "--robust-rounds", 0, "--quiet", check=False)
    assert p.returncode != 0 and "--robust-rounds" in p.stderr
    assert not zero.exists()


def test_robust_relaxation_is_recorded_and_bounded(hlr, small_ws, tmp_path):
    # 1 is the plain alternation: with 7 rounds it lands near the default's 4 relaxed ones, not on them.
    plain, relaxed = tmp_path / "plain", tmp_path / "relaxed"
    run_hlr(hlr, "run", "--workspace", small_ws, "--out", plain, "--robust-relaxation", 1, "--quiet")
    run_hlr(hlr, "run", "--workspace", small_ws, "--out", relaxed, "--quiet")
    rp = json.loads((plain / "hlr/report.json").read_text())
    rr = json.loads((relaxed / "hlr/report.json").read_text())
    assert rp["settings"]["robust_relaxation"] == 1.0
    assert rr["settings"]["robust_relaxation"] == pytest.approx(1.8)
    assert (plain / "hlr/albedo.ply").read_bytes() != (relaxed / "hlr/albedo.ply").read_bytes()
    for bad in ("2", "0.5", "nan"):
        out = tmp_path / f"bad-{bad}"
        p = run_hlr(hlr, "run", "--workspace", small_ws, "--out", out, "--robust-relaxation", bad, "--quiet",
                    check=False)
        assert p.returncode != 0 and "relaxation" in p.stderr, p.stderr
        assert not out.exists()


def test_existing_output_needs_overwrite(hlr, small_ws, tmp_path):
    out = tmp_path / "o"
    out.mkdir()
    (out / "keep.txt").write_text("mine")
    p = run_hlr(hlr, "run", "--workspace", small_ws, "--out", out, "--quiet", check=False)
    assert p.returncode != 0 and "--overwrite" in p.stderr
    assert (out / "keep.txt").read_text() == "mine"


@pytest.mark.skipif(not HAVE_COLMAP, reason="COLMAP CLI not installed")
def test_dense_workspace_from_image_undistorter(hlr, small_ws, tmp_path):
    """`image_undistorter`'s output (PINHOLE cameras, undistorted images) goes through hlr and comes out laid
    out the same way, ready for patch_match_stereo."""
    from conftest import colmap
    ws = copy_ws(small_ws, tmp_path / "ws")
    colmap("image_undistorter", "--image_path", ws / "images", "--input_path", ws / "sparse/0",
           "--output_path", ws / "dense")
    # hlr synth put the mesh where COLMAP's poisson_mesher would: dense/meshed-poisson.ply.
    assert (ws / "dense/meshed-poisson.ply").is_file()
    before = tree_hash(ws)
    out = tmp_path / "o"
    p = run_hlr(hlr, "run", "--workspace", ws / "dense", "--out", out, "--max-iters", 100)
    assert "dense layout" in p.stderr
    assert tree_hash(ws) == before
    assert sorted(x.name for x in (out / "dense/images").iterdir()) == sorted(x.name for x in (ws / "dense/images").iterdir())
    rec = pycolmap.Reconstruction(str(out / "dense/sparse"))
    assert all(c.model.name == "PINHOLE" for c in rec.cameras.values())
    for f in ("patch-match.cfg", "fusion.cfg"):
        assert (out / "dense/stereo" / f).read_bytes() == (ws / "dense/stereo" / f).read_bytes()
    assert (out / "dense/stereo/depth_maps").is_dir()
