"""Bad input through the binary: each a non-zero exit and a message that names the file and the cause."""

from __future__ import annotations

import sqlite3
import struct
from pathlib import Path

import pytest

from conftest import run_hlr
from test_io_pycolmap import synth


@pytest.fixture
def ws(tmp_path):
    synth(tmp_path, num_rigs=1, cams_per_rig=1, frames=3, points=40)
    return tmp_path


def fails(hlr, *args, must: tuple[str, ...]):
    p = run_hlr(hlr, *args, check=False)
    assert p.returncode != 0, p.stdout
    assert "panicked" not in p.stderr, p.stderr
    for s in must:
        assert s in p.stderr, f"{s!r} not in {p.stderr!r}"
    return p.stderr


def test_truncated_images_bin(hlr, ws):
    f = ws / "sparse/0/images.bin"
    f.write_bytes(f.read_bytes()[:150])
    fails(hlr, "inspect", "--workspace", ws, "--json", must=("images.bin",))


def test_huge_count_fails_fast(hlr, ws):
    f = ws / "sparse/0/images.bin"
    f.write_bytes(struct.pack("<Q", 1 << 40) + b"\x00" * 92)
    fails(hlr, "inspect", "--workspace", ws, "--json", must=("images.bin",))


def test_bit_flipped_cameras_bin(hlr, ws):
    f = ws / "sparse/0/cameras.bin"
    b = bytearray(f.read_bytes())
    b[12] ^= 0x7F  # inside the model id of the first camera
    f.write_bytes(bytes(b))
    fails(hlr, "inspect", "--workspace", ws, "--json", must=("cameras.bin",))


def test_foreign_database(hlr, ws):
    (ws / "database.db").unlink()
    con = sqlite3.connect(ws / "database.db")
    con.execute("create table things (id integer primary key, x text)")
    con.commit()
    con.close()
    fails(hlr, "inspect", "--workspace", ws, "--json", must=("database.db", "not a COLMAP database"))


def ply(path: Path, verts, faces):
    lines = ["ply", "format ascii 1.0", f"element vertex {len(verts)}", "property float x", "property float y",
             "property float z", f"element face {len(faces)}", "property list uchar int vertex_indices", "end_header"]
    lines += [" ".join(map(str, v)) for v in verts] + [f"3 {a} {b} {c}" for a, b, c in faces]
    path.write_text("\n".join(lines) + "\n")


def test_face_index_out_of_range(hlr, ws):
    ply(ws / "bad.ply", [(0, 0, 0), (1, 0, 0), (0, 1, 0)], [(0, 1, 7)])
    fails(hlr, "inspect", "--workspace", ws, "--mesh", ws / "bad.ply", "--json", must=("bad.ply", "7"))


def test_nan_vertex(hlr, ws):
    ply(ws / "nan.ply", [(0, 0, 0), ("nan", 0, 0), (0, 1, 0)], [(0, 1, 2)])
    fails(hlr, "inspect", "--workspace", ws, "--mesh", ws / "nan.ply", "--json", must=("nan.ply",))


def test_missing_image(hlr, ws):
    fails(hlr, "inspect", "--workspace", ws, "--check-images", must=("does not exist", "images"))


def test_image_size_disagrees_with_camera(hlr, ws):
    from scenes import write_png
    import numpy as np
    import pycolmap

    rec = pycolmap.Reconstruction(str(ws / "sparse/0"))
    for im in rec.images.values():
        cam = rec.cameras[im.camera_id]
        p = ws / "images" / im.name
        p.parent.mkdir(parents=True, exist_ok=True)
        write_png(p, np.zeros((cam.height, cam.width, 3)))
    run_hlr(hlr, "inspect", "--workspace", ws, "--check-images")
    name = next(iter(rec.images.values())).name
    write_png(ws / "images" / name, np.zeros((10, 20, 3)))
    fails(hlr, "inspect", "--workspace", ws, "--check-images", must=(name, "20x10"))
