"""From photographs alone to a cleaned workspace on a COLMAP without CUDA: scripts/reconstruct.sh meshes the
sparse model (hlr oriented-points, then poisson_mesher) when no --mesh is given, and `hlr run` takes that mesh.

Asserted, on the real 9-view capture ../shared/real/bundler_et (skipped where ../shared is absent) and on a small
`hlr synth` capture whose images alone are given (its true mesh and model are not):
- `reconstruct.sh --images DIR --workspace W` exits 0 and leaves W/dense/meshed-poisson.ply in the sparse model's
  frame (its vertices lie within the bounding box of the model's points, grown by half its size);
- the mesh's origin sidecar holds the number of points meshed, the model's point count, and `hlr inspect` shows
  it ("mesh from N sparse points");
- `hlr run --workspace W --out W-clean` exits 0, every image registered, and pycolmap reads the output's model;
- on the synthetic capture, the cleaned images are closer to the true diffuse than the input (hlr eval).
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pycolmap
from PIL import Image
import pytest

from conftest import REPO, run_hlr

HAVE_COLMAP = shutil.which("colmap") is not None
pytestmark = pytest.mark.skipif(not HAVE_COLMAP, reason="COLMAP CLI not installed")
REAL = REPO.parent / "shared" / "real" / "bundler_et"
THREADS = ("--threads", "2")


def colmap_has_cuda() -> bool:
    p = subprocess.run(["colmap", "-h"], capture_output=True, text=True) if HAVE_COLMAP else None
    out = (p.stdout + p.stderr) if p else ""
    return "with CUDA" in out and "without CUDA" not in out


CUDA = colmap_has_cuda()


def reconstruct(hlr, images: Path, w: Path, *args) -> subprocess.CompletedProcess:
    env = dict(os.environ, HLR_BIN=str(hlr), PYTHON=sys.executable)
    p = subprocess.run([str(REPO / "scripts/reconstruct.sh"), "--images", str(images), "--workspace", str(w),
                        *THREADS, *map(str, args)], capture_output=True, text=True, env=env, timeout=600)
    if p.returncode != 0:
        pytest.fail(f"reconstruct.sh failed ({p.returncode}):\n{p.stderr[-4000:]}")
    return p


def read_ply_vertices(path: Path) -> np.ndarray:
    """x, y, z of a binary little-endian PLY whose vertex properties are float x y z first (poisson_mesher's)."""
    data = path.read_bytes()
    end = data.index(b"end_header\n") + len(b"end_header\n")
    header = data[:end].decode().splitlines()
    assert header[1] == "format binary_little_endian 1.0", header[:3]
    n = next(int(l.split()[2]) for l in header if l.startswith("element vertex"))
    props, in_vertex = [], False
    for l in header:
        if l.startswith("element"):
            in_vertex = l.startswith("element vertex")
        elif l.startswith("property") and in_vertex:
            props.append(l.split()[1])
    sizes = {"float": 4, "uchar": 1, "double": 8, "int": 4}
    dtype = np.dtype([(f"p{i}", "<f4" if t == "float" else f"V{sizes[t]}") for i, t in enumerate(props)])
    rec = np.frombuffer(data, dtype=dtype, count=n, offset=end)
    return np.stack([rec["p0"], rec["p1"], rec["p2"]], axis=1).astype(np.float64)


def check_workspace(hlr, w: Path, n_images: int) -> dict:
    """The workspace reconstruct.sh left: model, mesh in its frame, origin shown by hlr inspect."""
    rec = pycolmap.Reconstruction(str(w / "sparse/0"))
    assert rec.num_reg_images() == n_images
    mesh = w / "dense/meshed-poisson.ply"
    origin = json.loads((w / "dense/meshed-poisson.origin.json").read_text())
    assert origin["source"] == "sparse" and origin["mesher"] == "poisson_mesher"
    assert origin["num_points"] == rec.num_points3D() > 100
    assert origin["mesh_bytes"] == mesh.stat().st_size
    xyz = np.array([p.xyz for p in rec.points3D.values()])
    lo, hi = xyz.min(0), xyz.max(0)
    v = read_ply_vertices(mesh)
    assert len(v) > 1000
    assert np.all(v >= lo - 0.5 * (hi - lo)) and np.all(v <= hi + 0.5 * (hi - lo)), "mesh not in the model's frame"
    info = json.loads(run_hlr(hlr, "inspect", "--workspace", w, "--json").stdout)
    assert Path(info["mesh"]["path"]).resolve() == mesh.resolve()
    assert info["mesh"]["origin"]["num_points"] == rec.num_points3D()
    summary = run_hlr(hlr, "inspect", "--workspace", w).stdout
    assert f"mesh from {rec.num_points3D():,} sparse points" in summary, summary
    return {"rec": rec, "mesh_vertices": len(v)}


def clean_and_check(hlr, w: Path, out: Path, n_images: int) -> dict:
    rep = json.loads(run_hlr(hlr, "run", "--workspace", w, "--out", out, "--quiet", "--json", "--threads", 2).stdout)
    assert rep["mesh_origin"].startswith("mesh from "), rep["mesh_origin"]
    rec = pycolmap.Reconstruction(str(out / "sparse/0"))
    assert rec.num_reg_images() == n_images
    assert sorted(p.name for p in (out / "images").iterdir()) == sorted(im.name for im in rec.images.values())
    return rep


@pytest.mark.skipif(CUDA, reason="this COLMAP has CUDA: reconstruct.sh runs dense stereo instead")
@pytest.mark.skipif(not REAL.is_dir(), reason=f"{REAL} is absent (the real captures are not in this checkout)")
def test_real_capture_from_photographs_alone(hlr, tmp_path):
    w = tmp_path / "W"
    t0 = time.time()
    p = reconstruct(hlr, REAL, w)
    seconds = time.time() - t0
    assert "meshing the sparse model's points" in p.stderr and "from " in p.stderr
    ws = check_workspace(hlr, w, 9)
    t1 = time.time()
    clean_and_check(hlr, w, tmp_path / "W-clean", 9)
    print(f"\nbundler_et: reconstruct.sh {seconds:.1f} s ({ws['rec'].num_points3D()} points, "
          f"{ws['mesh_vertices']} mesh vertices), hlr run {time.time() - t1:.1f} s")
    # Do no harm (issue 31): the scene is matte but for the toy's glossy eyes, so the cleaned photographs keep
    # all but a few per cent of the frame; the confidence maps say where something was removed.
    changed, mean_abs, confident = [], [], 0
    for name in sorted(x.name for x in REAL.iterdir()):
        a = np.asarray(Image.open(REAL / name).convert("RGB"), dtype=float)
        b = np.asarray(Image.open(tmp_path / "W-clean/images" / name).convert("RGB"), dtype=float)
        d = np.abs(a - b)
        changed.append(float((d.max(axis=-1) > 8).mean()))
        mean_abs.append(float(d.mean()))
        conf = np.asarray(Image.open(tmp_path / "W-clean/hlr/confidence" / f"{name}.png"))
        assert conf.shape == a.shape[:2]
        confident += int((conf >= 128).sum())
    print(f"bundler_et: {100 * np.mean(changed):.2f} % of the frame changed by > 8/255 (most in a view "
          f"{100 * max(changed):.1f} %), mean change {np.mean(mean_abs):.2f}/255")
    assert np.mean(changed) <= 0.03, changed
    assert np.mean(mean_abs) < 1.5, mean_abs
    # Something is removed: the eyes' highlights are confident somewhere.
    assert confident > 100, confident
    # report.json says what the test found per view: gains within the bound, and the confident pixels.
    views = json.loads((tmp_path / "W-clean/hlr/report.json").read_text())["views"]
    assert all(0.25 <= g <= 4 for v in views for g in v["evidence"]["gains"]), views
    assert sum(v["evidence"]["confident_pixels"] for v in views) > 100
    # The photographs were only read.
    assert sorted(x.name for x in REAL.iterdir()) == [f"et{i:03d}.jpg" for i in range(9)]


@pytest.mark.skipif(CUDA, reason="this COLMAP has CUDA: reconstruct.sh runs dense stereo instead")
def test_synthetic_capture_without_a_mesh(hlr, tmp_path):
    synth = tmp_path / "synth"
    run_hlr(hlr, "synth", "--out", synth, "--views", 8, "--width", 300, "--height", 400, "--seed", 2, "--quiet")
    w = tmp_path / "W"
    reconstruct(hlr, synth / "images", w)
    check_workspace(hlr, w, 8)
    clean_and_check(hlr, w, tmp_path / "W-clean", 8)
    before = json.loads(run_hlr(hlr, "eval", "--pred", synth / "images", "--gt", synth / "ground_truth",
                                "--json").stdout)
    after = json.loads(run_hlr(hlr, "eval", "--pred", tmp_path / "W-clean", "--gt", synth / "ground_truth",
                               "--json").stdout)
    assert after["rmse_x100"]["mean"] < before["rmse_x100"]["mean"], (after["rmse_x100"], before["rmse_x100"])


def test_delaunay_without_cgal_is_refused_before_writing(hlr, tmp_path):
    if subprocess.run(["colmap", "delaunay_mesher", "-h"], capture_output=True).returncode == 0:
        pytest.skip("this COLMAP has CGAL: delaunay_mesher runs")
    images = tmp_path / "photos"
    images.mkdir()
    for n in ("a.png", "b.png"):
        (images / n).write_bytes(b"not read")
    env = dict(os.environ, HLR_BIN=str(hlr))
    p = subprocess.run([str(REPO / "scripts/reconstruct.sh"), "--images", str(images), "--workspace",
                        str(tmp_path / "w"), "--dense", "sparse", "--sparse-mesher", "delaunay"],
                       capture_output=True, text=True, env=env, timeout=60)
    assert p.returncode == 2 and "no delaunay_mesher (built without CGAL)" in p.stderr, p.stderr
    assert "--sparse-mesher poisson" in p.stderr
    assert not (tmp_path / "w").exists()
