"""The common sheen (`solver/src/specular/sheen.rs`, `--common-sheen on` by default) on `hlr synth` captures of the
suite's families: on a broad rough lobe it removes more of the true specular than the two other cues alone and only
ever adds to their specular; on a matte capture it finds no light to trust and changes nothing."""

from __future__ import annotations

import json

import numpy as np
import pytest
from skimage.io import imread

from conftest import run_hlr

# The suite's seed-1 captures (scripts/evaluate.py: SUITE_FAMILIES), at its `small` size.
SEED1 = ["--seed", 1, "--views", 10, "--width", 300, "--height", 400, "--arc-deg", 60, "--lights", 1,
         "--light-color", "warm"]
FAMILIES = {
    "sheen": ["--roughness", "0.3,0.5"],
    "matte": ["--specular-scale", 0, "--matte-props", 4, "--exposure-jitter", 0.15, "--wb-jitter", 0.03,
              "--mesh-shift-px", 2],
}


def rmse_x100(hlr, out, ws) -> float:
    rep = json.loads(run_hlr(hlr, "eval", "--pred", out, "--gt", ws / "ground_truth", "--json").stdout)
    return rep["rmse_x100"]["mean"]


def images(folder):
    return {p.name: imread(p)[..., :3].astype(np.int16) for p in sorted((folder / "images").iterdir())}


@pytest.fixture(scope="module", params=sorted(FAMILIES))
def runs(hlr, tmp_path_factory, request):
    root = tmp_path_factory.mktemp(request.param)
    ws = root / "ws"
    run_hlr(hlr, "synth", "--out", ws, *SEED1, *FAMILIES[request.param], "--quiet")
    out = {}
    for name, flags in {"on": [], "off": ["--common-sheen", "off"]}.items():
        o = root / name
        run_hlr(hlr, "run", "--workspace", ws, "--out", o, "--quiet", *flags)
        report = json.loads((o / "hlr/report.json").read_text())
        out[name] = {"dir": o, "rmse": rmse_x100(hlr, o, ws), "report": report}
    print(f"\n{request.param}: RMSEx100 on {out['on']['rmse']:.3f}, off {out['off']['rmse']:.3f}, input "
          f"{rmse_x100(hlr, ws / 'images', ws):.3f}; shares {out['on']['report']['cue_shares']}")
    return request.param, ws, out


def test_the_sheen_goes_and_nothing_on_a_matte_capture_moves(runs):
    family, _, out = runs
    on, off = out["on"], out["off"]
    assert on["report"]["settings"]["common_sheen"] is True
    assert off["report"]["settings"]["common_sheen"] is False
    shares = on["report"]["cue_shares"]
    assert off["report"]["cue_shares"]["sheen"] == 0
    if family == "sheen":
        # The model's part is a real share of what goes, and the error falls by more than 4 %.
        total = shares["cross"] + shares["ratio"] + shares["sheen"]
        assert shares["sheen"] > 0.1 * total, shares
        assert on["rmse"] < 0.96 * off["rmse"], (on["rmse"], off["rmse"])
    else:
        # Nothing the cues leak on a matte capture gathers about one light: the model adds nothing.
        assert shares["sheen"] == 0, shares
        assert on["rmse"] == off["rmse"]


def test_the_model_only_adds_to_the_specular(runs):
    _, _, out = runs
    a, b = images(out["on"]["dir"]), images(out["off"]["dir"])
    assert a.keys() == b.keys() and a
    for name in a:
        # The highlight-free image is never brighter with the model (one code for the re-encode's rounding).
        assert (a[name] <= b[name] + 1).all(), name
