"""The timing fit of two-target recordings: each trial from its recorded start pose, each
unit against the share model the data chose for it."""

import numpy as np
import pytest

from gazeshare.data_synthetic import TwoTargetDesign, sample_two_target
from gazeshare.fitting import TIMING_FIELDS, calibrate

_DESIGN = TwoTargetDesign(amplitudes_deg=(20.0, 60.0, 120.0, 150.0), trials_per_block=30)


@pytest.fixture(scope="module")
def lab():
    cohort = sample_two_target(3, 2, _DESIGN, recordings=True)
    return cohort, calibrate(cohort.recordings)


def test_the_recordings_settle_where_the_endpoints_do():
    cohort = sample_two_target(3, 2, _DESIGN, recordings=True)
    plain = sample_two_target(3, 2, _DESIGN)
    assert cohort.endpoints.equals(plain.endpoints)  # the same table with or without courses
    assert plain.recordings is None
    rec = cohort.recordings
    late = rec[rec["time_s"] > 1.45].groupby(["subject", "trial"])[
        ["eye_yaw_deg", "head_yaw_deg"]].median()
    ends = cohort.endpoints.set_index(["subject", "trial"])[["eye_yaw_deg", "head_yaw_deg"]]
    # the endpoints carry 1 deg of noise and rare 12-deg outliers; the courses 0.3-0.5 deg
    assert float(np.median(np.abs(late.to_numpy() - ends.to_numpy()))) < 1.2
    first = rec.groupby(["subject", "trial"]).first()
    assert np.allclose(first["eye_start_yaw_deg"], ends.index.map(
        cohort.endpoints.set_index(["subject", "trial"])["eye_start_yaw_deg"]))


def test_a_recording_table_passes_its_starts_to_the_share_fit():
    from gazeshare.fitting import check_table
    from gazeshare.fitting._tables import settled_endpoints

    cohort = sample_two_target(3, 1, _DESIGN, recordings=True)
    rec, _ = check_table(cohort.recordings, "recordings", csv=False)
    ends, _ = settled_endpoints(rec)
    want = cohort.endpoints.set_index(["subject", "trial"])["eye_start_yaw_deg"]
    got = ends.set_index(["subject", "trial"])["eye_start_yaw_deg"]
    assert np.allclose(got, want.loc[got.index])


def test_eye_range_units_are_timed_against_their_model_from_their_starts(lab):
    cohort, calib = lab
    assert [s.selected for s in calib.selection] == ["eye_range", "eye_range"]
    tm = calib.timing
    for i, unit in enumerate(tm.ids):
        truth = cohort.truth[unit].transition
        fitted = [k for k in range(len(TIMING_FIELDS)) if tm.identified[i, k]]
        assert {"eye_peak_velocity_deg_s", "head_duration_base_s"} <= {
            TIMING_FIELDS[k] for k in fitted}
        for k in fitted:
            z = (tm.values[i, k] - getattr(truth, TIMING_FIELDS[k])) / tm.std[i, k]
            assert abs(z) < 4.5, (unit, TIMING_FIELDS[k], z)
        # the samples' noise is 0.5 deg (eye) and 0.3 deg (head): the model leaves no more;
        # timed with the paper's shares from rest it left 10-14 deg
        assert tm.rms_deg[i] < 0.6
        assert tm.verdict(i)["verdict"] == "adequate"
        assert abs(tm.t0_s[i] - truth.t0_s) < 0.03


def test_a_head_in_world_table_times_the_head_as_one_joint(lab):
    _, calib = lab
    tm = calib.timing
    torso = [k for k, f in enumerate(TIMING_FIELDS) if f.startswith("torso_")]
    assert not tm.identified[:, torso].any()
    assert all("no torso columns" in tm.reason(0, k) for k in torso)
    assert tm.basis[0] == {"share_model": "eye_range", "starts": "recorded",
                           "head_fields": "the head in the world: head and torso timed as "
                                          "one joint"}


def test_the_parameter_file_says_what_the_timing_held(lab, tmp_path):
    from gazeshare.fitting import write_calibration
    from gazeshare.model import load_params

    _, calib = lab
    write_calibration(calib, tmp_path / "out", figures=False)
    pf = load_params(next((tmp_path / "out" / "params").glob("*.json")))
    assert pf.provenance["extra"]["timing_held"]["share_model"] == "eye_range"
    assert pf.provenance["extra"]["timing_held"]["starts"] == "recorded"


def test_paper_units_with_starts_are_timed_on_each_shift_from_its_start():
    """A paper-model person in a two-target lab: eq. 3-8 of each shift, added to its start
    (as the share fit reads the endpoints); the data keep the paper's model, and its timing
    is recovered. Timed with the paper's split of each target's direction from rest, the
    goals of the shifts from eccentric starts were elsewhere."""
    from gazeshare.data_synthetic import EyeRangePopulation

    cohort = sample_two_target(4, 2, _DESIGN, EyeRangePopulation(model="paper"),
                               recordings=True)
    calib = calibrate(cohort.recordings)
    assert [s.selected for s in calib.selection] == ["paper", "paper"]
    tm = calib.timing
    for i, unit in enumerate(tm.ids):
        truth = cohort.truth[unit].transition
        for k in np.flatnonzero(tm.identified[i]):
            z = (tm.values[i, k] - getattr(truth, TIMING_FIELDS[k])) / tm.std[i, k]
            assert abs(z) < 4.5, (unit, TIMING_FIELDS[k], z)
        assert tm.rms_deg[i] < 0.6


def test_one_share_layout_for_every_unit_of_a_timing_fit():
    """Paper-model units beside eye-range ones (or with recorded starts) are timed as the
    eye-range model at its paper point, so one solve program serves the whole fit; a fit
    of paper-model units from rest keeps the paper's eight parameters."""
    from types import SimpleNamespace

    from gazeshare.fitting._layout import EYE_RANGE_PAPER_POINT, PAPER_THETA
    from gazeshare.fitting._timing import _unit_shares

    theta12 = np.concatenate([PAPER_THETA, [0.4, 0.7, 45.0, 0.1]])  # inside the reported ranges
    fit = SimpleNamespace(theta=theta12, free=np.ones(12, bool), std=np.full(12, 0.1))
    share = SimpleNamespace(theta=np.stack([PAPER_THETA] * 2), std=np.full((2, 8), 0.2))
    sel = (SimpleNamespace(selected="paper"), SimpleNamespace(selected="eye_range",
                                                              eye_range=fit))
    theta, std = _unit_shares(share, sel, ["paper", "eye_range"], starts=False)
    assert theta.shape == (2, 12)
    assert np.array_equal(theta[0], EYE_RANGE_PAPER_POINT)
    assert np.isnan(std[0, 8:]).all() and (std[0, :8] == 0.2).all()
    assert np.allclose(theta[1, 8:], theta12[8:]) and (std[1] == 0.1).all()
    theta, _ = _unit_shares(share, None, ["paper", "paper"], starts=False)
    assert theta.shape == (2, 8)
