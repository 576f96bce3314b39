"""The layout `colmap automatic_reconstructor` (and the GUI's automatic reconstruction) leaves: `sparse/N` with
`dense/N/{images,sparse,stereo,meshed-poisson.ply}`, one dense folder per model. `hlr run --workspace W --out O`
finds the model, the images and the mesh there with no other flag, and `hlr inspect` lists every pair it saw."""

from __future__ import annotations

import json
import shutil
import struct
from pathlib import Path

import pycolmap
import pytest

from conftest import colmap, hlr_json, run_hlr

pytestmark = pytest.mark.skipif(shutil.which("colmap") is None, reason="COLMAP CLI not installed")


@pytest.fixture(scope="module")
def auto_ws(hlr, tmp_path_factory):
    """`hlr synth`'s capture laid out as automatic_reconstructor lays it out: its true model stands for the
    mapper's `sparse/0` (a mapper run would put the model in a frame of its own, where the true mesh is not),
    `image_undistorter` writes `dense/0`, and the true mesh goes where `poisson_mesher` puts it there."""
    root = tmp_path_factory.mktemp("auto")
    ws = root / "W"
    run_hlr(hlr, "synth", "--out", ws, "--views", 4, "--width", 160, "--height", 120, "--seed", 11, "--quiet")
    mesh = ws / "dense" / "meshed-poisson.ply"
    moved = root / "mesh.ply"
    shutil.move(mesh, moved)
    shutil.rmtree(ws / "dense")
    (ws / "dense").mkdir()  # COLMAP 3.8 makes only the last folder of an output path
    colmap("image_undistorter", "--image_path", ws / "images", "--input_path", ws / "sparse/0",
           "--output_path", ws / "dense/0")
    shutil.move(moved, ws / "dense/0/meshed-poisson.ply")
    assert not (ws / "dense" / "meshed-poisson.ply").exists()
    return ws


def test_run_with_no_other_flag_finds_sparse_0_and_the_mesh_in_dense_0(hlr, auto_ws, tmp_path):
    out = tmp_path / "O"
    p = run_hlr(hlr, "run", "--workspace", auto_ws, "--out", out)
    assert "dense/0/meshed-poisson.ply" in p.stderr, p.stderr
    rep = json.loads((out / "hlr/report.json").read_text())
    assert Path(rep["sparse_path"]) == auto_ws / "sparse/0"
    truth = pycolmap.Reconstruction(str(auto_ws / "sparse/0"))
    names = sorted(im.name for im in truth.images.values())
    assert sorted(p.name for p in (out / "images").iterdir()) == names
    assert pycolmap.Reconstruction(str(out / "sparse/0")).num_reg_images() == len(names)


def test_inspect_lists_every_pair_and_says_which_it_used(hlr, auto_ws, tmp_path):
    ws = tmp_path / "W"
    shutil.copytree(auto_ws, ws)
    # A second, smaller model (as the mapper leaves when it splits a scene): sparse/1 with dense/1, no mesh.
    rec = pycolmap.Reconstruction(str(ws / "sparse/0"))
    txt = tmp_path / "txt"
    txt.mkdir()
    colmap("model_converter", "--input_path", ws / "sparse/0", "--output_path", txt, "--output_type", "TXT")
    lines = (txt / "images.txt").read_text().splitlines()
    entries = [line for line in lines if not line.startswith("#")]
    keep = entries[0:4:2]  # the first two images (each entry is a pose line and a points2D line)
    (ws / "sparse/1").mkdir()
    shutil.copy(txt / "cameras.txt", ws / "sparse/1/cameras.txt")
    (ws / "sparse/1/images.txt").write_text(
        f"# Image list\n# Number of images: {len(keep)}, mean observations per image: 0\n"
        + "".join(f"{line}\n\n" for line in keep))
    (ws / "sparse/1/points3D.txt").write_text("# 3D point list\n")
    colmap("image_undistorter", "--image_path", ws / "images", "--input_path", ws / "sparse/1",
           "--output_path", ws / "dense/1")
    rep = hlr_json(hlr, "inspect", "--workspace", ws, "--json")
    pairs = rep["reconstructions"]
    assert [p["index"] for p in pairs] == [0, 1]
    assert [Path(p["sparse"]) for p in pairs] == [ws / "sparse/0", ws / "sparse/1"]
    assert [Path(p["dense"]) for p in pairs] == [ws / "dense/0", ws / "dense/1"]
    assert [p["registered_images"] for p in pairs] == [len(rec.images), len(keep)]
    assert [p["used"] for p in pairs] == [True, False]
    assert Path(pairs[0]["mesh"]) == ws / "dense/0/meshed-poisson.ply" and pairs[1]["mesh"] is None
    assert Path(rep["sparse_path"]) == ws / "sparse/0"
    assert Path(rep["mesh"]["path"]) == ws / "dense/0/meshed-poisson.ply"
    assert "using sparse/0" in rep["choice"]
    text = run_hlr(hlr, "inspect", "--workspace", ws).stdout
    assert "found       2 reconstructions:" in text
    assert f"* sparse/0 ({len(rec.images)} images) with dense/0, mesh meshed-poisson.ply" in text
    assert f"  sparse/1 ({len(keep)} images) with dense/1, no mesh" in text
    # --sparse takes the other pair, with that pair's dense folder (no mesh there: the error names dense/1).
    p = run_hlr(hlr, "run", "--workspace", ws, "--sparse", ws / "sparse/1", "--out", tmp_path / "O", check=False)
    assert p.returncode != 0 and str(ws / "dense/1") in p.stderr, p.stderr
    assert not (tmp_path / "O").exists()


def test_inspect_says_why_there_is_no_mesh_on_a_line_of_its_own(hlr, auto_ws, tmp_path):
    """`mesh        none` stands alone, the reason and the COLMAP command on the next line; a failing `hlr
    inspect` (a mesh that is not a PLY) writes its error on a line of its own."""
    ws = tmp_path / "W"
    shutil.copytree(auto_ws, ws)
    mesh = ws / "dense/0/meshed-poisson.ply"
    mesh.unlink()
    lines = run_hlr(hlr, "inspect", "--workspace", ws).stdout.splitlines()
    at = lines.index("mesh        none")
    assert "no mesh found" in lines[at + 1] and "colmap poisson_mesher" in lines[at + 1], lines
    assert str(ws / "dense/0") in lines[at + 1]
    assert hlr_json(hlr, "inspect", "--workspace", ws, "--json")["mesh_missing"] == lines[at + 1].strip()
    mesh.write_bytes(b"not a mesh")
    p = run_hlr(hlr, "inspect", "--workspace", ws, check=False)
    assert p.returncode != 0
    lines = (p.stdout + p.stderr).splitlines()
    errors = [line for line in lines if "error" in line]
    assert errors and all(line.startswith("error:") for line in errors), lines
