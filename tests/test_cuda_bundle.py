"""scripts/cuda-bundle.sh and scripts/cuda-loop.sh on the CPU, with a fake download.

`pip` and `apt-get` are replaced (on PATH) by fakes that log what they were asked for and write small files of
the real kinds: zip wheels named as PyPI names them, and Debian packages built with dpkg-deb (apt-get download's
file names, the epoch's colon as %3a), so that the real `dpkg -x`, unzip, tar and xz steps run. Asserted: the
pinned names, the pack's layout, the printed sizes, a rerun reusing the downloads, a failed download named; and
that cuda-loop.sh unpacks the pack into a venv and stops, saying why, where pycolmap has no CUDA.
"""

from __future__ import annotations

import os
import re
import shutil
import subprocess
import sys
import tarfile
from pathlib import Path

import pytest

from conftest import REPO

SCRIPTS = REPO / "scripts"
HAVE_DPKG = shutil.which("dpkg-deb") is not None and shutil.which("dpkg") is not None
pytestmark = pytest.mark.skipif(not HAVE_DPKG, reason="dpkg / dpkg-deb not installed (Debian only)")
PYTAG = f"cp{sys.version_info[0]}{sys.version_info[1]}"

FAKE_PIP = r'''#!/usr/bin/env python3
import os, sys, zipfile
args = sys.argv[1:]
assert args[0] == "download", args
dest, spec = args[args.index("--dest") + 1], args[-1]
assert "--no-deps" in args and "--only-binary=:all:" in args, args
with open(os.environ["FAKE_LOG"], "a") as f:
    f.write(f"pip {spec}\n")
if os.environ.get("FAKE_FAIL") == spec:
    sys.exit(0)  # exits 0 but writes nothing
name, version = spec.split("==")
stem = name.replace("-", "_")
members = {
    "pycolmap-cuda12": {"pycolmap/__init__.py": "__version__ = '4.2.1'\nhas_cuda = False\n",
                        "pycolmap/_core.so": "x" * 5000},
    "nvidia-cuda-runtime-cu12": {"nvidia/cuda_runtime/lib/libcudart.so.12": "cudart " * 300,
                                 "nvidia/cuda_runtime/__init__.py": ""},
    "nvidia-curand": {"nvidia/cu13/lib/libcurand.so.10": "curand " * 700},
    "nvidia-curand-cu12": {"nvidia/curand/lib/libcurand.so.10": "curand12 " * 700},
    "numpy": {"numpy/__init__.py": "__version__ = '2.4.6'\n", "numpy/_core/tests/test_x.py": "",
              "numpy/__init__.pyi": ""},
    "pillow": {"PIL/__init__.py": "__version__ = '13.0.0'\n"},
}[name]
whl = os.path.join(dest, f"{stem}-{version}-{os.environ['FAKE_TAG']}-{os.environ['FAKE_TAG']}-manylinux_2_28_x86_64.whl")
if name == "pycolmap-cuda12" and os.environ.get("FAKE_CORE"):
    members["pycolmap/_core.so"] = open(os.environ["FAKE_CORE"], "rb").read()
with zipfile.ZipFile(whl, "w", zipfile.ZIP_DEFLATED) as z:
    for n, text in members.items():
        z.writestr(n, text)
    z.writestr(f"{stem}-{version}.dist-info/METADATA", f"Name: {name}\nVersion: {version}\n")
'''

FAKE_APT = r'''#!/bin/bash
set -e
[ "$1" = download ] || exit 9
name=${2%%=*} version=${2#*=}
echo "apt-get $2" >>"$FAKE_LOG"
case $name in
  libsm6) lib=libSM.so.6 ;; libice6) lib=libICE.so.6 ;; libx11-6) lib=libX11.so.6 ;; libxext6) lib=libXext.so.6 ;;
  libx11-data) lib="" ;; *) lib=${name%[0-9]}.so.${name: -1} ;;
esac
root=$(mktemp -d)
mkdir -p "$root/DEBIAN" "$root/usr/lib/x86_64-linux-gnu" "$root/usr/share/doc/$name"
printf 'Package: %s\nVersion: %s\nArchitecture: amd64\nMaintainer: test <t@example.org>\nDescription: fake\n' \
  "$name" "$version" >"$root/DEBIAN/control"
if [ -n "$lib" ]; then
  head -c 3000 /dev/zero | tr '\0' 'L' >"$root/usr/lib/x86_64-linux-gnu/$lib.0.0"
  ln -s "$lib.0.0" "$root/usr/lib/x86_64-linux-gnu/$lib"
fi
echo doc >"$root/usr/share/doc/$name/copyright"
dpkg-deb --build --root-owner-group "$root" "${name}_${version/:/%3a}_amd64.deb" >/dev/null
rm -rf "$root"
'''


def fake_tools(tmp: Path) -> dict:
    bin_ = tmp / "fakebin"
    bin_.mkdir()
    (bin_ / "pip").write_text(FAKE_PIP)
    (bin_ / "apt-get").write_text(FAKE_APT)
    for f in bin_.iterdir():
        f.chmod(0o755)
    return dict(PATH=f"{bin_}:{os.environ['PATH']}", FAKE_LOG=str(tmp / "fake.log"), FAKE_TAG=PYTAG,
                PYTHON=sys.executable)


def bundle(hlr, out: Path, env: dict, *args) -> subprocess.CompletedProcess:
    return subprocess.run([str(SCRIPTS / "cuda-bundle.sh"), str(out), *args], capture_output=True, text=True,
                          env=dict(os.environ, HLR_BIN=str(hlr), **env), timeout=120)


PINNED_WHEELS = ["pycolmap-cuda12==4.2.1", "nvidia-cuda-runtime-cu12==12.9.79", "numpy==2.4.6", "pillow==13.0.0"]
X11 = ["libsm6", "libice6", "libx11-6", "libxext6"]


@pytest.fixture(scope="module")
def fake_hlr(tmp_path_factory) -> Path:
    """A small executable standing for hlr's release binary (the real one is ~10 MB: xz would take the time)."""
    f = tmp_path_factory.mktemp("hlrbin") / "hlr"
    f.write_text("#!/bin/sh\necho 'hlr (stand-in)'\n")
    f.chmod(0o755)
    return f


HAVE_CC = all(shutil.which(t) for t in ("cc", "nm", "readelf"))


def fake_core(tmp: Path, imports_curand: bool) -> Path:
    """A real shared object standing for pycolmap's _core: one that calls no curand function, or one that does."""
    src = tmp / "core.c"
    src.write_text("int curandCreateGenerator(void *, int);\nint f(void *g) { return curandCreateGenerator(g, 1); }\n"
                   if imports_curand else "int f(int x) { return x + 1; }\n")
    core = tmp / "core.so"
    subprocess.run(["cc", "-shared", "-fPIC", "-o", str(core), str(src)], check=True)
    return core


@pytest.fixture(scope="module")
def packed(fake_hlr, tmp_path_factory):
    """The default pack (curand: the stub), made with the fake tools."""
    if not HAVE_CC:
        pytest.skip("needs cc, nm and readelf (the default curand stub is built and checked with them)")
    tmp = tmp_path_factory.mktemp("bundle")
    env = dict(fake_tools(tmp), FAKE_CORE=str(fake_core(tmp, False)))
    p = bundle(fake_hlr, tmp / "b", env)
    assert p.returncode == 0, p.stderr
    return tmp, env, p


def test_bundle_asks_for_the_pinned_versions(packed):
    tmp, _, _ = packed
    log = (tmp / "fake.log").read_text().splitlines()
    assert [l[4:] for l in log if l.startswith("pip ")] == PINNED_WHEELS
    debs = [l[8:] for l in log if l.startswith("apt-get ")]
    assert set(X11) <= {d.split("=")[0] for d in debs}
    assert {"libxcb1", "libxau6", "libxdmcp6", "libbsd0", "libmd0", "libx11-data"} <= {d.split("=")[0] for d in debs}
    assert all(re.fullmatch(r"[a-z0-9.+-]+=[0-9]+:?[0-9A-Za-z.+~-]+", d) for d in debs), debs
    assert "libx11-6=2:1.8.4-2+deb12u2" in debs


def test_bundle_layout_and_contents(fake_hlr, packed):
    tmp, _, _ = packed
    pack = tmp / "b/hlr-cuda.tar.xz"
    with tarfile.open(pack, "r:xz") as t:
        names = set(t.getnames())
        get = lambda n: t.extractfile(n).read()  # noqa: E731
        assert get("hlr-cuda/bin/hlr") == fake_hlr.read_bytes()
        assert get("hlr-cuda/lib/libcudart.so.12") == b"cudart " * 300
        for so in ("libSM.so.6", "libICE.so.6", "libX11.so.6", "libXext.so.6", "libxcb.so.1", "libmd.so.0"):
            m = t.getmember(f"hlr-cuda/lib/{so}")
            assert m.issym() and m.linkname == f"{so}.0.0", so
            assert f"hlr-cuda/lib/{so}.0.0" in names
        for s in ("loop.py", "hlr_loop.py", "dense_check.py", "cuda-loop.sh"):
            assert get(f"hlr-cuda/scripts/{s}") == (SCRIPTS / s).read_bytes(), s
        assert get("hlr-cuda/site/pycolmap/__init__.py").startswith(b"__version__ = '4.2.1'")
        assert "hlr-cuda/site/numpy/__init__.py" in names and "hlr-cuda/site/PIL/__init__.py" in names
        assert "hlr-cuda/site/numpy/_core/tests/test_x.py" not in names and "hlr-cuda/site/numpy/__init__.pyi" not in names
        manifest = get("hlr-cuda/MANIFEST.txt").decode().splitlines()
    assert manifest[0] == f"python={PYTAG}" and "curand stub (an empty libcurand.so.10)" in manifest
    with tarfile.open(pack, "r:xz") as t:
        t.extract("hlr-cuda/lib/libcurand.so.10", tmp / "x", filter="tar")
    dyn = subprocess.run(["readelf", "-d", str(tmp / "x/hlr-cuda/lib/libcurand.so.10")], capture_output=True,
                         text=True, check=True).stdout
    assert "Library soname: [libcurand.so.10]" in dyn
    assert [l[6:] for l in manifest if l.startswith("wheel ")] == PINNED_WHEELS
    # Only what the loop loads: no nvidia/ package tree, no Debian docs, no downloads inside the pack.
    assert not any(n.startswith(("hlr-cuda/site/nvidia/", "hlr-cuda/usr", "hlr-cuda/download")) for n in names)
    assert not (tmp / "b/hlr-cuda").exists() and (tmp / "b/download").is_dir()


def test_bundle_prints_the_sizes(packed):
    tmp, _, p = packed
    shown = {m.group(1): int(m.group(2)) for m in re.finditer(r"^  (\S.*?)\s+(\d+) bytes\s+[\d.]+ MiB$",
                                                               p.stdout, re.M)}
    files = list((tmp / "b/download/wheels").iterdir()) + list((tmp / "b/download/debs").iterdir())
    assert len(files) == len(PINNED_WHEELS) + 10
    for f in files:
        assert shown[f.name] == f.stat().st_size, f.name
    assert shown["all downloads"] == sum(f.stat().st_size for f in files)
    assert shown["hlr-cuda.tar.xz (xz -6)"] == (tmp / "b/hlr-cuda.tar.xz").stat().st_size
    assert shown["hlr-cuda/lib/libcurand.so.10"] < 20000  # the stub
    assert shown["hlr-cuda (unpacked)"] > shown["hlr-cuda/site"]


def test_bundle_rerun_reuses_the_downloads_and_a_failed_one_is_named(fake_hlr, packed, tmp_path):
    tmp, env, _ = packed
    before = (tmp / "fake.log").read_text()
    again = bundle(fake_hlr, tmp / "b", env)
    assert again.returncode == 0, again.stderr
    assert (tmp / "fake.log").read_text() == before
    env2 = dict(fake_tools(tmp_path), FAKE_FAIL="nvidia-cuda-runtime-cu12==12.9.79", FAKE_CORE=env["FAKE_CORE"])
    bad = bundle(fake_hlr, tmp_path / "c", env2)
    assert bad.returncode == 2
    assert "pip download nvidia-cuda-runtime-cu12==12.9.79 left no nvidia_cuda_runtime_cu12-12.9.79-*.whl" in bad.stderr
    assert not (tmp_path / "c/hlr-cuda.tar.xz").exists()


def test_cuda_loop_unpacks_into_a_venv_and_stops_without_cuda(packed, tmp_path):
    tmp, _, _ = packed
    d = tmp_path / "d"
    d.mkdir()
    shutil.copy(tmp / "b/hlr-cuda.tar.xz", d)
    p = subprocess.run([str(SCRIPTS / "cuda-loop.sh"), str(d)], capture_output=True, text=True, timeout=120,
                       env=dict(os.environ, PYTHON=sys.executable))
    # The fake pycolmap (from the pack's site/, through the venv's .pth) says has_cuda=False.
    assert p.returncode == 2, p.stderr
    assert "pycolmap 4.2.1, has_cuda=False" in p.stderr and "did not load with CUDA" in p.stderr
    assert (d / "run/venv/bin/python").exists() and (d / "run/hlr-cuda/lib/libcudart.so.12").is_file()
    assert not (d / "run/synth").exists()


def test_cuda_loop_refuses_another_python(packed, tmp_path):
    tmp, _, _ = packed
    d = tmp_path / "d"
    d.mkdir()
    with tarfile.open(tmp / "b/hlr-cuda.tar.xz", "r:xz") as t:
        t.extractall(d / "x", filter="tar")
    m = d / "x/hlr-cuda/MANIFEST.txt"
    m.write_text(m.read_text().replace(f"python={PYTAG}", "python=cp30"))
    subprocess.run(["tar", "-C", str(d / "x"), "-cJf", str(d / "hlr-cuda.tar.xz"), "hlr-cuda"], check=True)
    p = subprocess.run([str(SCRIPTS / "cuda-loop.sh"), str(d)], capture_output=True, text=True, timeout=120,
                       env=dict(os.environ, PYTHON=sys.executable))
    assert p.returncode == 2 and f"the pack's wheels are for cp30, {sys.executable} is {PYTAG}" in p.stderr


@pytest.mark.parametrize("name", ["cuda-bundle.sh", "cuda-loop.sh"])
def test_help_and_no_dir(name):
    h = subprocess.run([str(SCRIPTS / name), "--help"], capture_output=True, text=True)
    assert h.returncode == 0 and "Usage: scripts/" + name in h.stdout
    p = subprocess.run([str(SCRIPTS / name)], capture_output=True, text=True)
    assert p.returncode == 2 and "DIR is required" in p.stderr


@pytest.mark.skipif(not HAVE_CC, reason="needs cc, nm and readelf")
@pytest.mark.parametrize("curand", ["stub, importing curand", "nvidia-curand==10.4.5.76"])
def test_bundle_curand_stub_refused_where_curand_is_imported_and_a_wheel_taken_on_request(fake_hlr, tmp_path, curand):
    stub = curand.startswith("stub")
    env = dict(fake_tools(tmp_path), FAKE_CORE=str(fake_core(tmp_path, imports_curand=stub)))
    if not stub:
        env["CURAND_WHEEL"] = curand
    p = bundle(fake_hlr, tmp_path / "b", env)
    pips = [l[4:] for l in (tmp_path / "fake.log").read_text().splitlines() if l.startswith("pip ")]
    if stub:
        assert pips == PINNED_WHEELS
        assert p.returncode == 2 and "imports curand symbols" in p.stderr, p.stderr
        assert not (tmp_path / "b/hlr-cuda.tar.xz").exists()
        return
    assert pips == PINNED_WHEELS + [curand]
    assert p.returncode == 0, p.stderr
    with tarfile.open(tmp_path / "b/hlr-cuda.tar.xz", "r:xz") as t:
        assert t.extractfile("hlr-cuda/lib/libcurand.so.10").read() == b"curand " * 700
        assert f"wheel {curand}" in t.extractfile("hlr-cuda/MANIFEST.txt").read().decode()
