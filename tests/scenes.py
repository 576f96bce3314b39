"""Small scenes rendered with numpy for the integration tests: real images COLMAP can match.

`render_cube_scene` ray-casts a cube whose faces carry a multi-scale random texture, from cameras on an arc around
it, and writes the PNGs. The poses are known, so the tests can compare what COLMAP recovers with the truth.
"""

from __future__ import annotations

import math
import zlib
import struct
from dataclasses import dataclass
from pathlib import Path

import numpy as np


@dataclass
class View:
    name: str
    R: np.ndarray  # world-to-camera rotation
    t: np.ndarray  # world-to-camera translation

    @property
    def center(self) -> np.ndarray:
        return -self.R.T @ self.t


def _texture(rng: np.random.Generator, size: int = 512) -> np.ndarray:
    """Multi-scale value noise in [0, 1], RGB: blobs of several sizes, so SIFT finds features at many scales."""
    img = np.zeros((size, size, 3))
    for octave, weight in ((8, 0.35), (32, 0.3), (128, 0.25), (512, 0.1)):
        coarse = rng.random((octave + 1, octave + 1, 3))
        xs = np.linspace(0, octave, size, endpoint=False)
        i = xs.astype(int)
        f = xs - i
        f = f * f * (3 - 2 * f)
        a = coarse[i][:, i]
        b = coarse[i + 1][:, i]
        c = coarse[i][:, i + 1]
        d = coarse[i + 1][:, i + 1]
        fy = f[:, None, None]
        fx = f[None, :, None]
        img += weight * ((a * (1 - fx) + c * fx) * (1 - fy) + (b * (1 - fx) + d * fx) * fy)
    return np.clip(img, 0, 1)


def look_at(center: np.ndarray, target: np.ndarray, up=(0.0, -1.0, 0.0)) -> tuple[np.ndarray, np.ndarray]:
    """World-to-camera (R, t) in COLMAP's convention (x right, y down, z forward)."""
    z = target - center
    z = z / np.linalg.norm(z)
    x = np.cross(np.asarray(up, float), z)
    x = x / np.linalg.norm(x)
    y = np.cross(z, x)
    R = np.stack([x, y, z])
    return R, -R @ center


def write_png(path: Path, rgb: np.ndarray) -> None:
    """8-bit RGB PNG with the standard library only (zlib), so no imaging package is needed."""
    h, w, _ = rgb.shape
    raw = b"".join(b"\x00" + rgb[y].astype(np.uint8).tobytes() for y in range(h))

    def chunk(tag: bytes, data: bytes) -> bytes:
        return struct.pack(">I", len(data)) + tag + data + struct.pack(">I", zlib.crc32(tag + data) & 0xFFFFFFFF)

    png = b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", struct.pack(">IIBBBBB", w, h, 8, 2, 0, 0, 0))
    png += chunk(b"IDAT", zlib.compress(raw, 6)) + chunk(b"IEND", b"")
    path.write_bytes(png)


def render_cube_scene(out: Path, n_views: int = 8, width: int = 480, height: int = 360, focal: float = 420.0,
                      seed: int = 7, arc_deg: float = 70.0) -> list[View]:
    """Renders a textured cube of side 2 at the origin from `n_views` cameras on an arc; returns the poses."""
    out.mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(seed)
    textures = [_texture(rng) for _ in range(6)]
    views = []
    for k in range(n_views):
        yaw = math.radians(-arc_deg / 2 + arc_deg * k / max(1, n_views - 1)) + math.radians(35)
        pitch = math.radians(-25 + 6 * (k % 2))
        c = 6.0 * np.array([math.sin(yaw) * math.cos(pitch), math.sin(pitch), -math.cos(yaw) * math.cos(pitch)])
        R, t = look_at(c, np.zeros(3))
        views.append(View(f"view_{k:02d}.png", R, t))
        u, v = np.meshgrid(np.arange(width) + 0.5, np.arange(height) + 0.5)
        d_cam = np.stack([(u - width / 2) / focal, (v - height / 2) / focal, np.ones_like(u)], -1)
        d = d_cam @ R  # rows: R^T d_cam
        d /= np.linalg.norm(d, axis=-1, keepdims=True)
        with np.errstate(divide="ignore", invalid="ignore"):
            t0 = (-1 - c) / d
            t1 = (1 - c) / d
        tmin = np.max(np.minimum(t0, t1), -1)
        tmax = np.min(np.maximum(t0, t1), -1)
        hit = (tmax >= tmin) & (tmax > 0)
        p = c + d * tmin[..., None]
        img = np.full((height, width, 3), 0.15)
        axis = np.argmax(np.abs(p) * (1 - 1e-9 * np.arange(3)), -1)
        for face in range(6):
            ax, sign = face // 2, (1 if face % 2 else -1)
            m = hit & (axis == ax) & (np.sign(p[..., ax]) == sign)
            others = [i for i in range(3) if i != ax]
            s = ((p[m][:, others] + 1) / 2 * 511).clip(0, 511).astype(int)
            shade = 0.55 + 0.45 * abs(math.cos(ax + 0.3))
            img[m] = textures[face][s[:, 1], s[:, 0]] * shade
        write_png(out / views[-1].name, (img * 255 + 0.5).clip(0, 255))
    return views
