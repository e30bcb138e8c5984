"""The data choose the share model: a two-target lab with people from the eye-range model and
one from the paper's, through `gazeshare calibrate` with its defaults."""

import json

import numpy as np
import pandas as pd
import pytest

from gazeshare.cli.main import main
from gazeshare.data_synthetic import EyeRangePopulation, TwoTargetDesign, sample_two_target
from gazeshare.model import load_params


@pytest.fixture(scope="module")
def lab(tmp_path_factory):
    folder = tmp_path_factory.mktemp("twotarget")
    design = TwoTargetDesign(trials_per_block=40)
    ext = sample_two_target(5, 2, design, EyeRangePopulation(model="eye_range"))
    pap = sample_two_target(6, 1, design, EyeRangePopulation(model="paper"))
    table = pd.concat([ext.endpoints, pap.endpoints.assign(subject="paper1")],
                      ignore_index=True)
    # one file per block, as the lab records them
    paths = []
    for block, part in table.groupby("block", sort=False):
        paths.append(folder / f"{block}.csv")
        part.drop(columns=["block"]).to_csv(paths[-1], index=False)
    out = folder / "cal"
    code = main(["calibrate", *map(str, paths), "-o", str(out), "--quiet"])
    truth = {**ext.truth, "paper1": pap.truth["t001"]}
    return code, out, table, truth


def test_every_trial_is_used_and_the_data_choose(lab):
    code, out, table, truth = lab
    assert code == 0
    manifest = json.loads((out / "calibration.json").read_text())
    assert manifest["input"]["trials_used"] == len(table)  # every trial, whatever its start
    assert manifest["share_models"] == {"t001": "eye_range", "t002": "eye_range",
                                        "paper1": "paper"}
    for unit in ("t001", "t002"):
        pf = load_params(out / "params" / f"{unit}.json")
        share = pf.params.share
        assert share.model == "eye_range"
        gof = pf.provenance["goodness_of_fit"]
        assert gof["verdict"] == "adequate"
        sel = pf.provenance["model_selection"]
        assert sel["selected"] == "eye_range" and "held-out" in sel["rule"]
        c = sel["candidates"]
        assert c["eye_range"]["heldout_scale_deg"] < 0.5 * c["paper"]["heldout_scale_deg"]
        # the fitted head gain and eye-start gain: within their intervals of the truth
        t = truth[unit].share
        for field, value in (("share.head_gain", t.head_gain),
                             ("share.eye_start_gain", t.eye_start_gain)):
            lo, hi = pf.ci95(field)
            assert pf.identified(field) and lo - 0.05 <= value <= hi + 0.05, (field, lo, hi)
    pf = load_params(out / "params" / "paper1.json")
    assert pf.params.share.model == "paper"
    assert pf.provenance["model_selection"]["selected"] == "paper"
    report = (out / "report.md").read_text()
    assert "## Share model: paper or eye-range" in report
    assert (out / "figures" / "share_models.png").stat().st_size > 10_000


def test_validate_shows_both_models(lab, capsys):
    _, out, _, _ = lab
    capsys.readouterr()
    assert main(["validate", str(out / "params" / "t001.json")]) == 0
    text = capsys.readouterr().out
    assert "share model: eye_range" in text and "model selection: paper held-out" in text
    assert any(line.startswith("share.head_gain") for line in text.splitlines())


def test_paper_point_of_the_fitter_is_the_paper_model():
    """The paper candidate is the eye-range fitter with the four extra parameters held at the
    paper's point: its predictions are eq. 3-8's."""
    from gazeshare.fitting import _eye_range_fit as E
    from gazeshare.fitting._layout import EYE_RANGE_PAPER_POINT
    from gazeshare.model import share_angles

    rng = np.random.default_rng(0)
    n = 50
    tr = E.Trials(rng.uniform(-150, 150, n), np.zeros(n), rng.normal(0, 20, (n, 3)),
                  np.ones(n), np.zeros((n, 7)), np.array([""] * n), False, False)
    pred = E.predict_exact(EYE_RANGE_PAPER_POINT, tr)
    a = share_angles(tr.yaw, tr.pitch)
    from gazeshare.model import CHANNELS

    for k, name in enumerate(CHANNELS):
        np.testing.assert_allclose(pred[:, k], getattr(a, name), atol=1e-9)
