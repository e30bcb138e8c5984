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
        # the fitted head gain and eye-start gain: within their intervals of the truth where
        # identified (t002's eye-only range may hold none of its shifts: its head gain and
        # alpha then trade along a ridge the data do not bound)
        t = truth[unit].share
        assert pf.identified("share.eye_start_gain")
        assert pf.identified("share.head_gain") or unit == "t002"
        for field, value in (("share.head_gain", t.head_gain),
                             ("share.eye_start_gain", t.eye_start_gain)):
            if pf.identified(field):
                lo, hi = pf.ci95(field)
                assert lo - 0.05 <= value <= hi + 0.05, (field, lo, hi)
    pf = load_params(out / "params" / "paper1.json")
    assert pf.params.share.model == "paper"
    assert pf.provenance["model_selection"]["selected"] == "paper"
    report = (out / "report.md").read_text()
    assert "## Share model: paper or eye-range" in report
    assert (out / "figures" / "share_models.png").stat().st_size > 10_000
    # the summary and the model check speak of the model each file holds, and give the
    # paper's own verdict beside it
    verdicts = {u: load_params(out / "params" / f"{u}.json").provenance["goodness_of_fit"]
                ["verdict"] for u in ("t001", "t002", "paper1")}
    adequate = list(verdicts.values()).count("adequate")
    assert (f"The share model in the files (the eye-range model for 2 of 3 subjects) is "
            f"adequate for {adequate} of them; the paper's model alone for ") in report
    check = report.split("## Does the model describe the data?")[1].split("\n## ")[0]
    assert "| unit | model | share model |" in check
    for unit in ("t001", "t002"):
        row = next(r for r in check.splitlines() if r.startswith(f"| {unit} |"))
        cells = [c.strip() for c in row.strip("|").split("|")]
        assert cells[1] == "eye_range" and cells[2] == verdicts[unit] == "adequate"
        assert cells[6] == "**inadequate**"  # the paper's model leaves the eye's share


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


@pytest.fixture(scope="module")
def at_bound():
    """Three people whose alpha is exactly 1 (the eye takes all of a shift inside its
    eye-only range), fitted with the eye-range model and profiled, as calibrate fits them."""
    from gazeshare.fitting import _eye_range_fit as E
    from gazeshare.fitting import check_table
    from gazeshare.fitting._api import enable_compile_cache

    enable_compile_cache()  # as calibrate does: the lab's compiled solvers serve these shapes
    c = sample_two_target(11, 3, TwoTargetDesign(trials_per_block=40),
                          EyeRangePopulation(alpha=(1.0, 1.0)))
    table, info = check_table(c.endpoints, "two-target", csv=False)
    ids = list(c.truth)
    units = E.units_of(table, "subject", ids, info.fold_torso)
    trials = E.unit_trials(units, table, "subject", info.has_root)
    des = E.designs(trials)
    fits = E.with_profiles(units, des, E.fit_candidates(units, des)["eye_range"], range(3))
    return trials, fits


def test_a_weight_at_its_bound_is_fitted_and_profiled_past_it(at_bound):
    """alpha = 1 is the edge of [0, 1]: the eye-range fit's coordinate runs past it, so the
    estimate is not cut there and a profile interval closes above it. On the paper fit's
    (-0.05, 1.05) every estimate ended below 1.05 and an interval reaching it stayed open:
    the units with a high estimate were then not identified, a bias toward low alpha."""
    from gazeshare.fitting import _eye_range_fit as E
    from gazeshare.fitting._layout import EYE_RANGE_WEIGHT, INDEX

    trials, fits = at_bound
    a = INDEX["alpha"]
    est = np.array([f.theta[a] for f in fits])
    assert (est > 1.05).any() and (est < EYE_RANGE_WEIGHT.fit_range[1] - 0.01).all()
    ident = [E.identified(f, tr)[a] for f, tr in zip(fits, trials)]
    closed = [f.hi[a] for f, ok in zip(fits, ident) if ok]
    assert closed and all(h > 1.05 and lo < 1.0 for h, lo in
                          zip(closed, [f.lo[a] for f, ok in zip(fits, ident) if ok]))
    # the file holds [0, 1]: a value fitted above 1 is named with what the file holds
    high = next(f for f in fits if f.theta[a] > 1.0)
    assert E.beyond_reported(high)[a] == (pytest.approx(float(high.theta[a])), 1.0)


def test_a_breakpoint_is_judged_on_the_axis_the_start_moves_it_on():
    """b1 - s_e u is where the eye-only range ends for a shift whose eye starts u deg toward
    the target: a shift of 14 deg starting 10 deg away (u = -10, s_e = 0.6) lies below a b1
    of 10, inside the eye-only range, though its amplitude is above it."""
    from gazeshare.fitting import _eye_range_fit as E
    from gazeshare.fitting._layout import EYE_RANGE_PAPER_POINT, INDEX

    n = 12
    yaw = np.array([14.0, -14.0, 15.0] + [40.0, -40.0, 80.0, -80.0] * 2 + [120.0])
    starts = np.zeros((n, 3))
    starts[:3, 0] = -10.0 * np.sign(yaw[:3])  # the eye starts away from the target
    tr = E.Trials(yaw, np.zeros(n), starts, np.ones(n), np.zeros((n, 7)),
                  np.array([""] * n), True, True)
    theta = EYE_RANGE_PAPER_POINT.copy()
    theta[[INDEX["b1_deg"], INDEX["b2_deg"]]] = 10.0, 30.0
    theta[8] = 0.6  # eye_start_gain
    free = np.zeros(12, bool)
    free[INDEX["b1_deg"]] = True
    fit = E.CandidateFit(theta, free, np.ones(7), np.where(free, 0.5, np.nan),
                         np.zeros((n, 7)), 0.0, 0.0, 1.0, np.eye(12),
                         lo=theta - 1.0, hi=theta + 1.0, open=np.zeros(12, bool))
    assert E.identified(fit, tr)[INDEX["b1_deg"]]
    fit.theta[8] = 0.0  # without the start's shift, no shift lies below b1
    assert not E.identified(fit, tr)[INDEX["b1_deg"]]
