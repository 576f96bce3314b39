"""Quality on a small `hlr synth` workspace with a Poisson-like mesh (about 17 covered pixels per vertex), the
situation DESIGN.md says the paper's stage 2 fails in: the paper's variant reproduces the failure, and the
default (robust) variant beats both of its stages and the input, with a smaller spread across views.

The issue's RMSE bar (at most 50% of the input's) is asserted; its SSIM bar (at least 0.97) is not: on this data
no removal reaches it, not even a perfect one that keeps the camera's noise (EVALUATION.md gives the figures).
The default also beats its own cross-view cue alone (`--ratio-weight 0`): the intensity-ratio cue it fuses in
is what takes the sheen every view shares. And it beats itself with the diffuse on the input mesh
(`--diffuse-resolution 0`): a diffuse sample per pixel holds the skin texture that one per 17 pixels cannot.

The evidence test before removal (`--evidence on`, the default since issue 31) trades some of that removal for
doing no harm on real photographs (EVALUATION.md, "After"): the issue-5 bars below are held by the cues as they are
(`--evidence off`, the runs named "cues", "cross" and "coarse"). The common sheen (`solver/src/specular/sheen.rs`),
which runs only behind the evidence test, gives that removal back: the default is held to beating the input, the
paper and itself without the sheen, with at most 50 % of the input's RMSE (it is at 43 % here, the cues at 44 %,
without the sheen 50 %).
The last tests hold every bar, SSIM included, on captures with the sensor noise of images resized 2x down
(`hlr synth --noise-scale 0.5`), as the paper's 800x400 crops of 24-Mpixel photographs were: on a fine mesh
(4 covered pixels per vertex: at most 40% of the input's RMSE, the solver issue's bar) and on the Poisson-like
one (17: at most 50%, the robust variant's)."""

from __future__ import annotations

import json
import math

import pycolmap
import pytest
from PIL import Image

from conftest import run_hlr


@pytest.fixture(scope="module")
def ws(hlr, tmp_path_factory):
    ws = tmp_path_factory.mktemp("q") / "ws"
    run_hlr(hlr, "synth", "--out", ws, "--views", 8, "--width", 360, "--height", 480, "--seed", 1,
            "--light-color", "warm", "--quiet")
    return ws


def scores(hlr, pred, ws) -> dict:
    return json.loads(run_hlr(hlr, "eval", "--pred", pred, "--gt", ws / "ground_truth", "--json").stdout)


def chroma_deg(true, est) -> float:
    dot = sum(a * b for a, b in zip(true, est)) / math.hypot(*true) / math.hypot(*est)
    return math.degrees(math.acos(min(1.0, dot)))


def scored_runs(hlr, ws, runs: dict) -> dict:
    """The input's scores and, per named `hlr run` flags, the output's with its chromaticity error."""
    out = {"input": scores(hlr, ws / "images", ws)}
    true = json.loads((ws / "ground_truth/meta.json").read_text())["lighting"]["chromaticity"]
    for name, flags in runs.items():
        o = ws.parent / name
        rep = json.loads(run_hlr(hlr, "run", "--workspace", ws, "--out", o, "--quiet", "--json", *flags).stdout)
        out[name] = scores(hlr, o, ws) | {"chroma_deg": chroma_deg(true, rep["chromaticity"])}
    print(f"\n{ws}:\n" + "\n".join(
        f"{k}: RMSEx100 {v['rmse_x100']['mean']:.3f} SSIM {v['ssim']['mean']:.4f} SD {v['rmse_x100']['sd']:.3f} "
        f"RSD {v['rmse_x100']['rsd']:.2f} chroma {v.get('chroma_deg', float('nan')):.2f} deg" for k, v in out.items()))
    return out


PAPER = {"paper1": ["--variant", "paper", "--model", "mirror"], "paper2": ["--variant", "paper"]}


@pytest.fixture(scope="module")
def results(hlr, ws):
    off = ["--evidence", "off"]
    return scored_runs(hlr, ws, PAPER | {"robust": [], "no-sheen": ["--common-sheen", "off"], "cues": off,
                                         "cross": ["--ratio-weight", "0", *off],
                                         "coarse": ["--diffuse-resolution", "0", *off]})


def test_paper_stage2_reproduces_the_failure(results):
    assert results["paper2"]["rmse_x100"]["mean"] > results["paper1"]["rmse_x100"]["mean"]
    assert results["paper2"]["rmse_x100"]["mean"] > results["input"]["rmse_x100"]["mean"]


def test_default_beats_the_paper_and_the_input(results):
    r = results["robust"]
    for other in ("paper1", "paper2"):
        assert r["rmse_x100"]["mean"] < results[other]["rmse_x100"]["mean"]
        assert r["ssim"]["mean"] > results[other]["ssim"]["mean"]
    assert r["rmse_x100"]["mean"] <= 0.5 * results["input"]["rmse_x100"]["mean"]
    assert r["rmse_x100"]["rsd"] < results["input"]["rmse_x100"]["rsd"]
    # The cues without the evidence test meet the issue's bar of half the input's RMSE.
    assert results["cues"]["rmse_x100"]["mean"] <= 0.5 * results["input"]["rmse_x100"]["mean"]
    # The evidence test only takes removal away: without the common sheen (which runs only behind it) the
    # default removes less than the cues, never more; the common sheen gives it back and more.
    no_sheen = results["no-sheen"]["rmse_x100"]["mean"]
    assert no_sheen >= results["cues"]["rmse_x100"]["mean"] - 1e-9
    assert r["rmse_x100"]["mean"] < no_sheen


def test_the_ratio_cue_improves_on_the_cross_view_cue_alone(results):
    r, c = results["cues"], results["cross"]
    assert r["rmse_x100"]["mean"] < 0.9 * c["rmse_x100"]["mean"]
    assert r["ssim"]["mean"] > c["ssim"]["mean"]
    assert r["rmse_x100"]["rsd"] < c["rmse_x100"]["rsd"]


def test_the_subdivided_diffuse_beats_the_diffuse_on_the_input_mesh(results):
    r, c = results["cues"], results["coarse"]
    assert r["rmse_x100"]["mean"] < 0.98 * c["rmse_x100"]["mean"]
    assert r["ssim"]["mean"] > c["ssim"]["mean"] + 0.002


def test_what_is_scored_is_the_colmap_workspace_pycolmap_reads(results, ws):
    """The scores are of real COLMAP workspaces: pycolmap reads the input's model and the default's output model
    alike, and every image it registers is in the output, at its camera's size."""
    assert results["robust"]["ssim"]["count"] == 8
    rec_in = pycolmap.Reconstruction(str(ws / "sparse/0"))
    rec_out = pycolmap.Reconstruction(str(ws.parent / "robust" / "sparse/0"))
    names = sorted(im.name for im in rec_in.images.values())
    assert len(names) == 8 and names == sorted(im.name for im in rec_out.images.values())
    for im in rec_out.images.values():
        cam = rec_out.cameras[im.camera_id]
        with Image.open(ws.parent / "robust" / "images" / im.name) as out:
            assert out.size == (cam.width, cam.height), im.name


def test_default_finds_the_light_colour(results):
    assert results["robust"]["chroma_deg"] < 2.0
    assert results["paper1"]["chroma_deg"] > results["robust"]["chroma_deg"]


RESIZED_BARS = {4: 0.40, 17: 0.50}  # the default's RMSE at most this share of the input's, per px/vertex


@pytest.fixture(scope="module", params=sorted(RESIZED_BARS), ids=lambda p: f"{p}ppv")
def resized(hlr, tmp_path_factory, request):
    """Scores on a capture with the noise of images resized 2x down, at `request.param` px/vertex."""
    ppv = request.param
    ws = tmp_path_factory.mktemp(f"resized{ppv}") / "ws"
    run_hlr(hlr, "synth", "--out", ws, "--views", 8, "--width", 360, "--height", 480, "--seed", 1,
            "--light-color", "warm", "--pixels-per-vertex", ppv, "--noise-scale", 0.5, "--quiet")
    # paper1 is stage 1 alone of either variant (`--model mirror` runs the same stage in both).
    return scored_runs(hlr, ws, {"robust": [], "cues": ["--evidence", "off"]} | PAPER) | {"ppv": ppv}


def test_on_resized_captures_the_default_beats_the_input(resized):
    """The default, with the evidence test: at most half the input's RMSE and a smaller spread across views. Its
    SSIM is held within 0.003 of the input's; with the common sheen it is above it (0.9830 and 0.9832 against
    0.9782), where before the sheen the faint tails the test leaves had cost structure (0.9767 and 0.9769)."""
    r, i = resized["robust"], resized["input"]
    assert r["rmse_x100"]["mean"] <= 0.5 * i["rmse_x100"]["mean"]
    assert r["ssim"]["mean"] >= i["ssim"]["mean"] - 0.003
    assert r["rmse_x100"]["sd"] < i["rmse_x100"]["sd"]
    assert r["chroma_deg"] < 2.0


def test_on_resized_captures_the_cues_meet_every_bar(resized):
    r, i = resized["cues"], resized["input"]
    assert r["rmse_x100"]["mean"] <= RESIZED_BARS[resized["ppv"]] * i["rmse_x100"]["mean"]
    assert r["ssim"]["mean"] >= 0.97
    assert r["rmse_x100"]["sd"] < i["rmse_x100"]["sd"]
    assert r["rmse_x100"]["rsd"] < i["rmse_x100"]["rsd"]
    assert r["chroma_deg"] < 2.0
    for other in ("paper1", "paper2"):
        assert r["rmse_x100"]["mean"] < resized[other]["rmse_x100"]["mean"], other
        assert r["ssim"]["mean"] > resized[other]["ssim"]["mean"], other


def test_on_resized_captures_the_paper_stage2_still_fails(resized):
    p1, p2 = resized["paper1"], resized["paper2"]
    assert p2["rmse_x100"]["mean"] > p1["rmse_x100"]["mean"]
    assert p2["rmse_x100"]["mean"] > resized["input"]["rmse_x100"]["mean"]


def test_single_image_methods_run_without_a_mesh(hlr, ws, tmp_path):
    import shutil
    w = tmp_path / "nomesh"
    shutil.copytree(ws, w)
    (w / "dense/meshed-poisson.ply").unlink()
    for m in ("yang2010", "shen2013", "souza2018"):
        o = tmp_path / m
        run_hlr(hlr, "run", "--workspace", w, "--out", o, "--method", m, "--light-chroma", "0.72,0.56,0.40",
                "--quiet")
        s = scores(hlr, o, ws)
        assert len(s["views"]) == 8 and all(math.isfinite(v["rmse_x100"]) for v in s["views"])
    p = run_hlr(hlr, "run", "--workspace", w, "--out", tmp_path / "mv", "--quiet", check=False)
    assert p.returncode != 0 and "colmap poisson_mesher" in p.stderr


def test_off_mesh_cleans_a_highlight_off_the_mesh(hlr, ws, tmp_path):
    """A white highlight painted on the backdrop (off the mesh): kept by the default passthrough, removed by
    --off-mesh shen2013 under the multi-view estimate of the light."""
    import shutil
    import numpy as np
    from skimage.io import imread
    from scenes import write_png
    w = tmp_path / "ws"
    shutil.copytree(ws, w)
    yy, xx = np.mgrid[0:480, 0:360]
    blob = np.exp(-((xx - 30) ** 2 + (yy - 30) ** 2) / (2 * 6.0**2))[..., None]
    for p in (w / "images").iterdir():
        img = imread(p).astype(float)
        write_png(p, np.clip(img + 140 * blob, 0, 255).round())
    outs = {}
    for name, flags in {"pass": [], "off": ["--off-mesh", "shen2013"]}.items():
        run_hlr(hlr, "run", "--workspace", w, "--out", tmp_path / name, "--quiet", "--max-iters", 100, *flags)
    name = sorted(p.name for p in (w / "images").iterdir())[0]
    inp = imread(w / "images" / name).astype(int)
    for k in ("pass", "off"):
        outs[k] = imread(tmp_path / k / "images" / name).astype(int)
    region = blob[..., 0] > 0.5
    assert (outs["pass"][region] == inp[region]).all(), "passthrough keeps pixels off the mesh"
    removed = (inp[region] - outs["off"][region]).mean()
    assert removed > 30, f"--off-mesh removed only {removed:.1f} of about 100 levels of highlight"
