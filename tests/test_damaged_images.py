"""Damaged input images: a truncated PNG, a truncated JPEG and a JPEG whose compressed data is corrupt fail the
run naming the file and what is wrong, before anything is written; with --skip-bad-images the file is copied
through byte for byte, listed in the summary, report.json and the report page, and left out of the separation."""

from __future__ import annotations

import json
import random
import sqlite3
import subprocess
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from conftest import run_hlr
from test_run import copy_ws, tree_hash

RUN = ("--max-iters", "40")


@pytest.fixture(scope="module")
def png_ws(hlr, tmp_path_factory):
    ws = tmp_path_factory.mktemp("damaged") / "png"
    run_hlr(hlr, "synth", "--out", ws, "--views", 4, "--width", 120, "--height", 160, "--seed", 9,
            "--triangles", 8000, "--quiet")
    return ws


@pytest.fixture(scope="module")
def jpeg_ws(hlr, png_ws, tmp_path_factory):
    """The same capture with its photographs as JPEG files (the model's and the database's names changed)."""
    ws = copy_ws(png_ws, tmp_path_factory.mktemp("damaged") / "jpeg")
    for p in sorted((ws / "images").glob("*.png")):
        Image.open(p).convert("RGB").save(p.with_suffix(".jpg"), quality=92)
        p.unlink()
    sparse = ws / "sparse/0"
    txt = ws / "sparse_txt"
    run_hlr(hlr, "convert", "--input", sparse, "--output", txt, "--output-type", "txt")
    for f in sparse.iterdir():
        f.unlink()
    for f in txt.iterdir():
        text = f.read_text()
        (sparse / f.name).write_text(text.replace(".png", ".jpg") if f.name == "images.txt" else text)
        f.unlink()
    txt.rmdir()
    con = sqlite3.connect(ws / "database.db")
    con.execute("update images set name = replace(name, '.png', '.jpg')")
    con.commit()
    con.close()
    return ws


def victim_of(ws: Path) -> Path:
    return sorted(p for p in (ws / "images").iterdir())[2]


def truncated(path: Path):
    data = path.read_bytes()
    path.write_bytes(data[: len(data) * 2 // 3])


def corrupt_entropy(path: Path):
    """Bytes in the middle of the JPEG's compressed data replaced by random ones (no 0xFF: the markers stay
    as they were, the file ends with its end-of-image marker)."""
    data = bytearray(path.read_bytes())
    sos = data.index(b"\xff\xda")
    start = sos + 2 + int.from_bytes(data[sos + 2:sos + 4], "big")
    end = len(data) - 2
    assert data[end:] == b"\xff\xd9"
    rng = random.Random(5)
    a, b = start + (end - start) // 3, start + (end - start) // 3 + 200
    data[a:b] = bytes(rng.randrange(0, 255) for _ in range(b - a))
    path.write_bytes(bytes(data))


CASES = [("png", truncated, "truncated"), ("jpeg", truncated, "truncated"), ("jpeg", corrupt_entropy, "corrupt")]


@pytest.mark.parametrize("kind, damage, word", CASES, ids=["truncated-png", "truncated-jpeg", "corrupt-entropy-jpeg"])
def test_a_damaged_image_fails_the_run_naming_it_writing_nothing(hlr, png_ws, jpeg_ws, tmp_path, kind, damage, word):
    ws = copy_ws(png_ws if kind == "png" else jpeg_ws, tmp_path / "ws")
    victim = victim_of(ws)
    damage(victim)
    before = tree_hash(ws)
    out = tmp_path / "o"
    p = run_hlr(hlr, "run", "--workspace", ws, "--out", out, *RUN, "--quiet", check=False)
    assert p.returncode != 0, p.stdout
    assert "panicked" not in p.stderr
    assert str(victim) in p.stderr and "damaged image" in p.stderr and word in p.stderr, p.stderr
    assert "--skip-bad-images" in p.stderr, p.stderr
    assert sorted(x.name for x in tmp_path.iterdir()) == ["ws"], "the refused run wrote something"
    assert tree_hash(ws) == before


@pytest.mark.parametrize("kind, damage, word", CASES, ids=["truncated-png", "truncated-jpeg", "corrupt-entropy-jpeg"])
def test_skip_bad_images_copies_the_file_through_and_lists_it(hlr, png_ws, jpeg_ws, tmp_path, kind, damage, word):
    ws = copy_ws(png_ws if kind == "png" else jpeg_ws, tmp_path / "ws")
    victim = victim_of(ws)
    damage(victim)
    out = tmp_path / "o"
    p = run_hlr(hlr, "run", "--workspace", ws, "--out", out, *RUN, "--skip-bad-images")
    assert (out / "images" / victim.name).read_bytes() == victim.read_bytes()
    assert "skipped (damaged)" in p.stdout and victim.name in p.stdout, p.stdout
    report = json.loads((out / "hlr/report.json").read_text())
    assert [s["name"] for s in report["skipped_images"]] == [victim.name]
    assert word in report["skipped_images"][0]["reason"]
    # Left out of the separation: no view of it, no outputs of its own; the others are separated.
    names = sorted(x.name for x in (ws / "images").iterdir())
    assert [v["name"] for v in report["views"]] == [n for n in names if n != victim.name]
    assert not (out / "hlr/specular" / victim.name).exists()
    for n in names:
        if n != victim.name:
            assert (out / "hlr/specular" / n).is_file()
            assert (out / "images" / n).read_bytes() != (ws / "images" / n).read_bytes()
    page = (out / "hlr/report.html").read_text()
    assert 'id="skipped-images"' in page and victim.name in page.split('id="skipped-images"')[1].split("</table>")[0]
    # `hlr report` rebuilds the same list from report.json.
    run_hlr(hlr, "report", out, "--quiet")
    assert victim.name in (out / "hlr/report.html").read_text().split('id="skipped-images"')[1]


def test_whole_jpeg_inputs_are_separated(hlr, jpeg_ws, tmp_path):
    out = tmp_path / "o"
    run_hlr(hlr, "run", "--workspace", jpeg_ws, "--out", out, *RUN, "--quiet")
    report = json.loads((out / "hlr/report.json").read_text())
    assert report["skipped_images"] == [] and len(report["views"]) == 4
    a = np.asarray(Image.open(next((out / "images").glob("*.jpg"))))
    assert a.ndim == 3 and a.std() > 1.0


def test_progressive_and_restart_marker_jpegs_are_whole_until_cut(hlr, jpeg_ws, tmp_path):
    # The walk reads sequential JPEGs with restart markers; progressive ones go through zune-jpeg's strict mode.
    ws = copy_ws(jpeg_ws, tmp_path / "ws")
    names = sorted((ws / "images").iterdir())
    Image.open(names[0]).save(names[0], quality=90, progressive=True)
    Image.open(names[1]).save(names[1], quality=90, restart_marker_blocks=5)
    assert b"\xff\xd0" in names[1].read_bytes() and b"\xff\xc2" in names[0].read_bytes()
    out = tmp_path / "o"
    run_hlr(hlr, "run", "--workspace", ws, "--out", out, *RUN, "--quiet")
    assert json.loads((out / "hlr/report.json").read_text())["skipped_images"] == []
    for victim in names[:2]:
        w2 = copy_ws(ws, tmp_path / f"cut-{victim.stem}")
        truncated(w2 / "images" / victim.name)
        p = run_hlr(hlr, "run", "--workspace", w2, "--out", tmp_path / f"o-{victim.stem}", *RUN, "--quiet",
                    check=False)
        assert p.returncode != 0 and victim.name in p.stderr and "damaged image" in p.stderr, p.stderr
        assert not (tmp_path / f"o-{victim.stem}").exists()
