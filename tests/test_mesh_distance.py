"""scripts/hlr_loop.py's mesh distance (the loop table's `mesh distance (mm)`) on meshes whose distance is known."""

from __future__ import annotations

import struct
import sys
from pathlib import Path

import numpy as np
import pytest

from conftest import REPO

sys.path.insert(0, str(REPO / "scripts"))
import hlr_loop  # noqa: E402

BACKENDS = [pytest.param(True, id="scipy"), pytest.param(False, id="numpy")]


def grid(n: int, size: float, z: float = 0.0, offset=(0.0, 0.0)):
    """An n x n grid of vertices over [0, size]^2 (+ offset) at height z, two triangles per cell."""
    xs = np.linspace(0.0, size, n)
    x, y = np.meshgrid(xs + offset[0], xs + offset[1], indexing="ij")
    verts = np.stack([x.ravel(), y.ravel(), np.full(x.size, z)], 1)
    i = np.arange(n * n).reshape(n, n)
    a, b, c, d = i[:-1, :-1].ravel(), i[1:, :-1].ravel(), i[:-1, 1:].ravel(), i[1:, 1:].ravel()
    faces = np.concatenate([np.stack([a, b, d], 1), np.stack([a, d, c], 1)])
    return verts, faces


def write_ply(path: Path, verts, faces, extra_vertex_float: bool = False) -> Path:
    """A binary little-endian PLY as COLMAP's poisson_mesher writes it (float xyz, optionally a 4th float
    property, uchar/int face lists)."""
    props = "property float x\nproperty float y\nproperty float z\n" + ("property float value\n" if extra_vertex_float else "")
    head = (f"ply\nformat binary_little_endian 1.0\nelement vertex {len(verts)}\n{props}"
            f"element face {len(faces)}\nproperty list uchar int vertex_indices\nend_header\n").encode()
    body = b"".join(struct.pack("<3f", *v) + (struct.pack("<f", 7.0) if extra_vertex_float else b"") for v in verts)
    body += b"".join(struct.pack("<B3i", 3, *f) for f in faces)
    path.write_bytes(head + body)
    return path


@pytest.mark.parametrize("use_scipy", BACKENDS)
def test_a_plane_shifted_by_a_tenth_is_a_tenth_away(use_scipy):
    tv, tf = grid(21, 1.0)
    pv, _ = grid(13, 0.8, z=0.1, offset=(0.1, 0.1))  # inside the true plane's extent, 0.1 above it
    d = hlr_loop.mesh_distances(pv, tv, tf, use_scipy=use_scipy)
    assert d == pytest.approx(np.full(len(pv), 0.1), abs=1e-12)
    # Below the plane, and beside it: the distance to the plane's edge, not to a vertex or a centroid.
    q = np.array([[0.5, 0.5, -0.25], [1.3, 0.5, 0.0], [1.3, 1.4, 0.0], [0.525, 0.5, 0.0]])
    d = hlr_loop.mesh_distances(q, tv, tf, use_scipy=use_scipy)
    assert d == pytest.approx([0.25, 0.3, 0.5, 0.0], abs=1e-12)


@pytest.mark.parametrize("use_scipy", BACKENDS)
def test_the_nearest_triangle_is_found_when_its_centroid_is_far(use_scipy):
    # One large triangle under the point (its centroid 1.6 away) and 40 small ones whose centroids are all
    # nearer than it but which lie farther: a nearest-centroid or nearest-vertex search answers 0.2, not 0.1.
    big_v = np.array([[-1.0, -1.0, 0.0], [6.0, -1.0, 0.0], [-1.0, 6.0, 0.0]])
    rng = np.random.default_rng(0)
    small = []
    for _ in range(40):
        c = np.array([0.0, 0.0, 0.3]) + rng.uniform(-0.05, 0.05, 3)
        small.append(c + rng.uniform(-0.01, 0.01, (3, 3)))
    verts = np.concatenate([big_v, *small])
    faces = np.arange(len(verts)).reshape(-1, 3)
    p = np.array([[0.0, 0.0, 0.1]])
    assert hlr_loop.mesh_distances(p, verts, faces, k=4, use_scipy=use_scipy)[0] == pytest.approx(0.1, abs=1e-12)


@pytest.mark.parametrize("use_scipy", BACKENDS)
def test_random_points_match_brute_force(use_scipy):
    rng = np.random.default_rng(1)
    tv, tf = grid(15, 1.0)
    tv = tv + np.stack([np.zeros(len(tv)), np.zeros(len(tv)), 0.1 * np.sin(7 * tv[:, 0]) * np.cos(5 * tv[:, 1])], 1)
    q = rng.uniform(-0.5, 1.5, (300, 3))
    t = tv[tf]
    brute = hlr_loop.point_triangle_distance(q[:, None, :], t[None, :, 0], t[None, :, 1], t[None, :, 2]).min(1)
    assert hlr_loop.mesh_distances(q, tv, tf, k=2, use_scipy=use_scipy) == pytest.approx(brute, abs=1e-12)


def test_mean_mesh_distance_and_the_record_read_ply_files(tmp_path):
    tv, tf = grid(21, 1.0)
    true = write_ply(tmp_path / "true.ply", tv, tf)
    pv, pf = grid(9, 0.5, z=0.1, offset=(0.25, 0.25))
    used = write_ply(tmp_path / "used.ply", pv, pf, extra_vertex_float=True)
    made_v = pv.copy()
    made_v[:, 2] = -0.05
    made = write_ply(tmp_path / "made.ply", made_v, pf)
    true_v, true_f = hlr_loop.read_mesh(true)
    assert hlr_loop.mean_mesh_distance(used, true_v, true_f) == pytest.approx(0.1, abs=1e-6)  # float32 files
    stats = {"registered_images": 3, "points": 10, "mean_track_length": 2.5, "mean_reprojection_error_px": 0.5}
    rec = hlr_loop.make_record(1, "imgs", "model", stats, mesh=str(used), mesh_made=str(made), true_mesh=str(true))
    assert rec["mesh_distance_mm"] == pytest.approx(100.0, abs=1e-3)
    assert rec["mesh_made_distance_mm"] == pytest.approx(50.0, abs=1e-3)
    assert rec["mesh_vertices"] == rec["mesh_made_vertices"] == 81
    table = hlr_loop.table([rec])
    head, _, row = table.splitlines()
    cells = dict(zip(head.strip("| ").split(" | "), row.strip("| ").split(" | ")))
    assert cells["mesh distance (mm)"] == "100.000" and cells["mesh made (vertices, distance mm)"] == "81, 50.000"
    short = hlr_loop.summary_table([rec]).splitlines()
    short = dict(zip(short[0].strip("| ").split(" | "), short[2].strip("| ").split(" | ")))
    assert short["mesh distance (mm)"] \
        == "100.000" and short["pixels the mesh covers (per view)"] == "-"
    # Without a true mesh: no distance, '-' in the table.
    rec = hlr_loop.make_record(1, "imgs", "model", stats, mesh=str(used))
    assert rec["mesh_distance_mm"] is None and "| 81, ? | - | - |" in hlr_loop.table([rec])


def test_a_round_partial_path_is_named_as_the_complete_round():
    assert hlr_loop.final_path("/l/round_2.partial/dense/m.ply") == "/l/round_2/dense/m.ply"
    assert hlr_loop.final_path("/l/round_2.partialx/m.ply") == "/l/round_2.partialx/m.ply"
    assert hlr_loop.final_path(None) is None


@pytest.mark.parametrize("content, message", [
    (b"", "not a PLY file"),
    (b"ply\nformat ascii 1.0\nelement vertex 0\nend_header\n", "not a binary little-endian PLY"),
    (b"ply\nformat binary_little_endian 1.0\nelement vertex 5\nproperty float x\nproperty float y\n"
     b"property float z\nend_header\n\0\0", "cannot be read"),
])
def test_bad_mesh_files_are_named(tmp_path, content, message):
    f = tmp_path / "bad.ply"
    f.write_bytes(content)
    with pytest.raises(SystemExit, match=f"{f}: .*{message}"):
        hlr_loop.read_mesh(f)
