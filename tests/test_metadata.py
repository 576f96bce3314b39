"""The photographs' metadata in `hlr run`'s output images: a JPEG's EXIF (orientation included), multi-segment ICC
profile, XMP and IPTC, and a PNG's colour and text chunks, come out byte for byte in `O/images` and
`O/hlr/specular`; and COLMAP 3.8's `feature_extractor` takes the same focal-length prior from the cleaned images
as from the originals (the photographs of ../shared/real/bundler_et, and a JPEG the test makes)."""

from __future__ import annotations

import re
import shutil
import struct
import zlib
from pathlib import Path

import numpy as np
import pytest
from PIL import ExifTags, Image, ImageCms, PngImagePlugin

from conftest import REPO, colmap, run_hlr

HAVE_COLMAP = shutil.which("colmap") is not None
BUNDLER_ET = REPO.parent / "shared" / "real" / "bundler_et"


def jpeg_metadata_segments(data: bytes) -> list[tuple[int, bytes]]:
    """The APPn and COM segments of a JPEG, in file order, up to the first scan."""
    assert data[:2] == b"\xff\xd8"
    i, out = 2, []
    while i < len(data):
        assert data[i] == 0xFF, f"no marker at {i}"
        marker = data[i + 1]
        if marker == 0xFF:
            i += 1
            continue
        length = struct.unpack(">H", data[i + 2:i + 4])[0]
        if 0xE0 <= marker <= 0xEF or marker == 0xFE:
            out.append((marker, data[i + 4:i + 2 + length]))
        if marker == 0xDA:
            break
        i += 2 + length
    return out


def png_chunks(data: bytes) -> list[tuple[bytes, bytes]]:
    assert data[:8] == b"\x89PNG\r\n\x1a\n"
    i, out = 8, []
    while i < len(data):
        n = struct.unpack(">I", data[i:i + 4])[0]
        kind, body = data[i + 4:i + 8], data[i + 8:i + 8 + n]
        assert struct.unpack(">I", data[i + 8 + n:i + 12 + n])[0] == zlib.crc32(kind + body), kind
        out.append((kind, body))
        i += 12 + n
    return out


def png_metadata(data: bytes) -> tuple[list, list]:
    """The chunks other than IHDR/IDAT/IEND before the image data and after it."""
    chunks = png_chunks(data)
    kinds = [k for k, _ in chunks]
    first, last = kinds.index(b"IDAT"), len(kinds) - 1 - kinds[::-1].index(b"IDAT")
    keep = lambda part: [c for c in part if c[0] not in (b"IHDR", b"IDAT", b"IEND")]  # noqa: E731
    return keep(chunks[:first]), keep(chunks[last:])


def write_model(ws: Path, names: list[str], width: int, height: int) -> None:
    """A sparse model in text with one camera and the images at made-up poses (the single-image methods use
    neither poses nor points)."""
    model = ws / "sparse" / "0"
    model.mkdir(parents=True)
    (model / "cameras.txt").write_text(f"1 SIMPLE_RADIAL {width} {height} {1.2 * max(width, height)} "
                                       f"{width / 2} {height / 2} 0\n")
    (model / "images.txt").write_text("".join(f"{i + 1} 1 0 0 0 {0.1 * i} 0 0 1 {n}\n\n" for i, n in enumerate(names)))
    (model / "points3D.txt").write_text("")


def textured(rng: np.random.Generator, width: int, height: int) -> np.ndarray:
    """A textured photograph-like image with a bright highlight, so the output's pixels differ from the input's."""
    y, x = np.mgrid[0:height, 0:width]
    base = rng.uniform(0.2, 0.6, (height // 8 + 1, width // 8 + 1, 3)).repeat(8, 0).repeat(8, 1)[:height, :width]
    spot = np.exp(-((x - width * 0.4) ** 2 + (y - height * 0.5) ** 2) / (0.02 * width * height))[..., None]
    return (np.clip(base + 0.5 * spot, 0, 1) * 255).astype(np.uint8)


def icc_profile() -> bytes:
    """A real sRGB profile, padded past one APP2 segment so that the JPEG holds it in two."""
    p = ImageCms.ImageCmsProfile(ImageCms.createProfile("sRGB")).tobytes()
    return p + bytes(range(256)) * 300


def xmp_segment() -> bytes:
    return (b"http://ns.adobe.com/xap/1.0/\x00<?xpacket begin=''?><x:xmpmeta xmlns:x='adobe:ns:meta/'>"
            b"<rdf:RDF xmlns:rdf='http://www.w3.org/1999/02/22-rdf-syntax-ns#'/></x:xmpmeta><?xpacket end='w'?>")


def iptc_segment() -> bytes:
    record = b"\x1c\x02\x78" + struct.pack(">H", 11) + b"hlr caption"
    return b"Photoshop 3.0\x008BIM\x04\x04\x00\x00" + struct.pack(">I", len(record)) + record


def insert_segments(jpeg: bytes, segments: list[tuple[int, bytes]]) -> bytes:
    """`jpeg` with `segments` added after its last APPn segment."""
    i = 2
    while jpeg[i] == 0xFF and 0xE0 <= jpeg[i + 1] <= 0xEF:
        i += 2 + struct.unpack(">H", jpeg[i + 2:i + 4])[0]
    extra = b"".join(b"\xff" + bytes([m]) + struct.pack(">H", len(c) + 2) + c for m, c in segments)
    return jpeg[:i] + extra + jpeg[i:]


def focal_lengths(log: str) -> dict[str, str]:
    """Image name -> the `Focal Length:` value COLMAP 3.8's feature_extractor printed for it, after the
    `Dimensions:` it read (COLMAP reads the pixels as stored: an EXIF orientation does not swap them)."""
    names = re.findall(r"Name:\s+(\S+)", log)
    dims = re.findall(r"Dimensions:\s+(.+)", log)
    focals = re.findall(r"Focal Length:\s+(.+)", log)
    assert len(names) == len(dims) == len(focals) > 0, log[-2000:]
    return {n: f"{d.strip()}, {f.strip()}" for n, d, f in zip(names, dims, focals)}


def extract(images: Path, work: Path) -> dict[str, str]:
    work.mkdir(parents=True, exist_ok=True)
    log = colmap("feature_extractor", "--database_path", work / "db.db", "--image_path", images,
                 "--ImageReader.camera_model", "SIMPLE_RADIAL", "--SiftExtraction.use_gpu", 0,
                 "--SiftExtraction.num_threads", 2, "--SiftExtraction.max_num_features", 500,
                 "--SiftExtraction.max_image_size", 200)  # the prior is taken before any downscaling
    return focal_lengths(log)


@pytest.fixture(scope="module")
def jpeg_run(hlr, tmp_path_factory):
    """Three JPEGs with EXIF (orientation 6, make, model, 35 mm focal length), a two-segment ICC profile, XMP and
    IPTC, through `hlr run --method shen2013`."""
    ws = tmp_path_factory.mktemp("jpeg") / "ws"
    (ws / "images").mkdir(parents=True)
    rng = np.random.default_rng(5)
    icc = icc_profile()
    names = [f"v{i}.jpg" for i in range(3)]
    for name in names:
        exif = Image.Exif()
        exif[ExifTags.Base.Make] = "hlr"
        exif[ExifTags.Base.Model] = "test camera"
        exif[ExifTags.Base.Orientation] = 6
        exif.get_ifd(ExifTags.IFD.Exif)[ExifTags.Base.FocalLengthIn35mmFilm] = 28
        path = ws / "images" / name
        Image.fromarray(textured(rng, 160, 120)).save(path, "JPEG", quality=92, exif=exif.tobytes(),
                                                      icc_profile=icc)
        path.write_bytes(insert_segments(path.read_bytes(), [(0xE1, xmp_segment()), (0xED, iptc_segment())]))
    write_model(ws, names, 160, 120)
    out = ws.parent / "out"
    p = run_hlr(hlr, "run", "--workspace", ws, "--out", out, "--method", "shen2013")
    return ws, out, names, icc, p.stderr


def test_jpeg_exif_icc_xmp_and_iptc_are_kept_byte_for_byte(jpeg_run):
    ws, out, names, icc, log = jpeg_run
    for name in names:
        src = (ws / "images" / name).read_bytes()
        want = jpeg_metadata_segments(src)
        kinds = [(m, c[:4]) for m, c in want]
        assert (0xE1, b"Exif") in kinds and (0xE1, b"http") in kinds and (0xED, b"Phot") in kinds
        assert [m for m, c in want if c.startswith(b"ICC_PROFILE")] == [0xE2, 0xE2], "the ICC profile spans two"
        for folder in ("images", "hlr/specular"):
            dst = (out / folder / name).read_bytes()
            assert dst != src, "the output is hlr's image, not a copy"
            assert jpeg_metadata_segments(dst) == want, f"{folder}/{name}"
            with Image.open(out / folder / name) as im:
                assert im.info["icc_profile"] == icc
                exif = im.getexif()
                assert exif[ExifTags.Base.Orientation] == 6 and exif[ExifTags.Base.Make] == "hlr"
                assert exif.get_ifd(ExifTags.IFD.Exif)[ExifTags.Base.FocalLengthIn35mmFilm] == 28
                assert im.size == (160, 120), "pixels are written as stored, not rotated"
    assert "keep the inputs' metadata: JFIF, EXIF, ICC profile, XMP, IPTC\n" in log


def test_png_colour_and_text_chunks_are_kept_where_they_were(hlr, tmp_path):
    ws = tmp_path / "ws"
    (ws / "images").mkdir(parents=True)
    rng = np.random.default_rng(8)
    names = ["a.png", "b.png"]
    for name in names:
        info = PngImagePlugin.PngInfo()
        info.add(b"gAMA", struct.pack(">I", 45455))
        info.add(b"cHRM", struct.pack(">8I", 31270, 32900, 64000, 33000, 30000, 60000, 15000, 6000))
        info.add_text("Author", "hlr test")
        info.add_text("Description", "a compressed text chunk " * 4, zip=True)
        info.add_itxt("Title", "an international text chunk", lang="en", tkey="Title")
        path = ws / "images" / name
        Image.fromarray(textured(rng, 96, 64)).save(path, "PNG", pnginfo=info, dpi=(300, 300),
                                                    icc_profile=icc_profile()[:588], exif=Image.Exif().tobytes())
        # A text chunk after the image data, before IEND (the last 12 bytes).
        data = path.read_bytes()
        body = b"Comment\x00after the image data"
        chunk = struct.pack(">I", len(body)) + b"tEXt" + body + struct.pack(">I", zlib.crc32(b"tEXt" + body))
        path.write_bytes(data[:-12] + chunk + data[-12:])
    write_model(ws, names, 96, 64)
    out = tmp_path / "out"
    run_hlr(hlr, "run", "--workspace", ws, "--out", out, "--method", "shen2013")
    for name in names:
        src = (ws / "images" / name).read_bytes()
        before, after = png_metadata(src)
        assert {b"iCCP", b"gAMA", b"cHRM", b"pHYs", b"tEXt", b"zTXt", b"iTXt", b"eXIf"} <= {k for k, _ in before}
        assert [k for k, _ in after] == [b"tEXt"]
        for folder in ("images", "hlr/specular"):
            dst = (out / folder / name).read_bytes()
            assert dst != src
            assert png_metadata(dst) == (before, after), f"{folder}/{name}"
            with Image.open(out / folder / name) as im:
                assert im.info["dpi"] == pytest.approx((300, 300), abs=0.01)
                assert im.info["Author"] == "hlr test"


@pytest.mark.skipif(not HAVE_COLMAP, reason="COLMAP CLI not installed")
def test_colmap_takes_the_same_focal_prior_from_the_cleaned_jpegs(jpeg_run, tmp_path):
    ws, out, names, _, _ = jpeg_run
    before = extract(ws / "images", tmp_path / "in")
    after = extract(out / "images", tmp_path / "out")
    assert sorted(before) == sorted(after) == sorted(names)
    for name in names:
        assert before[name].endswith("(Prior)"), before[name]
        assert after[name] == before[name]
    # Stored 160 x 120 with orientation 6, read as stored; 28 mm in 35 mm terms on the 160-pixel side:
    # 28 / 35 * 160 = 128 px (COLMAP 3.8's rule).
    dims, focal = before[names[0]].split(", ")
    assert dims == "160 x 120"
    assert float(focal.split("px")[0]) == pytest.approx(128.0)


@pytest.fixture(scope="module")
def bundler_run(hlr, tmp_path_factory):
    if not BUNDLER_ET.is_dir():
        pytest.skip(f"{BUNDLER_ET} is absent (real photographs with EXIF)")
    names = sorted(p.name for p in BUNDLER_ET.glob("*.jpg"))
    if not names:
        pytest.skip(f"no JPEG in {BUNDLER_ET}")
    ws = tmp_path_factory.mktemp("bundler") / "ws"
    (ws / "images").mkdir(parents=True)
    for n in names:
        shutil.copy(BUNDLER_ET / n, ws / "images" / n)
    with Image.open(ws / "images" / names[0]) as im:
        width, height = im.size
    write_model(ws, names, width, height)
    out = ws.parent / "out"
    run_hlr(hlr, "run", "--workspace", ws, "--out", out, "--method", "shen2013")
    return ws, out, names


def test_bundler_et_exif_is_kept_byte_for_byte(bundler_run):
    ws, out, names = bundler_run
    for name in names:
        src = (ws / "images" / name).read_bytes()
        want = jpeg_metadata_segments(src)
        assert any(c.startswith(b"Exif\x00\x00") for _, c in want), name
        for folder in ("images", "hlr/specular"):
            dst = (out / folder / name).read_bytes()
            assert dst != src
            assert jpeg_metadata_segments(dst) == want, f"{folder}/{name}"


@pytest.mark.skipif(not HAVE_COLMAP, reason="COLMAP CLI not installed")
def test_colmap_takes_the_same_focal_prior_from_cleaned_bundler_et(bundler_run, tmp_path):
    ws, out, names = bundler_run
    before = extract(ws / "images", tmp_path / "in")
    after = extract(out / "images", tmp_path / "out")
    assert sorted(before) == sorted(after) == names
    for name in names:
        assert before[name].endswith("(Prior)"), before[name]
        assert after[name] == before[name], name


def test_dense_layout_images_keep_the_metadata_too(hlr, jpeg_run, tmp_path):
    """An undistorted dense folder (`images/`, `sparse/`, `stereo/`) goes to `O/dense/images` with its JPEGs'
    segments unchanged."""
    ws, _, names, _, _ = jpeg_run
    dense = tmp_path / "dense"
    shutil.copytree(ws / "images", dense / "images")
    shutil.copytree(ws / "sparse/0", dense / "sparse")
    (dense / "stereo").mkdir()
    out = tmp_path / "out"
    run_hlr(hlr, "run", "--workspace", dense, "--out", out, "--method", "shen2013")
    for name in names:
        want = jpeg_metadata_segments((dense / "images" / name).read_bytes())
        for folder in ("dense/images", "hlr/specular"):
            assert jpeg_metadata_segments((out / folder / name).read_bytes()) == want, f"{folder}/{name}"


def test_tiff_keeps_its_icc_profile_and_the_run_says_once_what_it_cannot_keep(hlr, tmp_path):
    ws = tmp_path / "ws"
    (ws / "images").mkdir(parents=True)
    rng = np.random.default_rng(2)
    names = ["a.tif", "b.tif"]
    icc = icc_profile()[:588]
    for name in names:
        Image.fromarray(textured(rng, 64, 48)).save(
            ws / "images" / name, "TIFF", icc_profile=icc,
            tiffinfo={ExifTags.Base.Make: "hlr", ExifTags.Base.Orientation: 6})
    write_model(ws, names, 64, 48)
    out = tmp_path / "out"
    p = run_hlr(hlr, "run", "--workspace", ws, "--out", out, "--method", "shen2013")
    warnings = [line for line in p.stderr.splitlines() if "cannot carry" in line]
    assert len(warnings) == 1, p.stderr
    assert "TIFF" in warnings[0] and "Make (2 of 2 images)" in warnings[0] and "Orientation" in warnings[0]
    for name in names:
        with Image.open(out / "images" / name) as im:
            assert im.info["icc_profile"] == icc
