"""Clock alignment and gaze-shift segmentation on synthetic continuous recordings
with known shifts (share model split, ramps, noise, blinks, two clocks)."""

import numpy as np
import pandas as pd
import pytest

from gazeshare.importers import (
    Recording,
    SegmentOptions,
    Stream,
    align_streams,
    estimate_lag_s,
    resample,
    segment_gaze_shifts,
)
from gazeshare.errors import InputError
from gazeshare.model import share_angles


def _ramp(t, t0, dur):
    """Smooth 0 -> 1 (minimum-jerk) from t0 over dur."""
    x = np.clip((t - t0) / dur, 0, 1)
    return x**3 * (10 - 15 * x + 6 * x * x)


def continuous_session(seed=0, n_shifts=12, *, head_clock_offset_s=0.0, blink_in_fixation=True,
                       head_lag_s=0.03):
    """Eye (250 Hz) and head-in-world (200 Hz) streams with known gaze shifts.

    Each shift: gaze reaches the target in 80 ms, the head turns to its share of the
    shift over 400 ms (share_angles, torso folded into the head), the eye is gaze minus
    head, so it counter-rotates (VOR) while the head finishes. The head stream's clock
    reads ``head_clock_offset_s`` later than the eye's.
    """
    rng = np.random.default_rng(seed)
    yaw = rng.choice([-1, 1], n_shifts) * rng.uniform(8, 60, n_shifts)
    pitch = rng.uniform(-15, 15, n_shifts)
    s = share_angles(yaw, pitch)
    head_yaw = s.head_yaw_deg + s.torso_yaw_deg + s.root_yaw_deg
    head_pitch = s.head_pitch_deg + s.torso_pitch_deg
    onsets = 0.8 + np.arange(n_shifts) * 1.3 + rng.uniform(0, 0.2, n_shifts)
    end = onsets[-1] + 1.5
    te = np.arange(0, end, 1 / 250)
    th = np.arange(0, end, 1 / 200)

    def build(t):
        gy, gp, hy, hp = (np.zeros_like(t) for _ in range(4))
        for k in range(n_shifts):
            gy += yaw[k] * _ramp(t, onsets[k], 0.08)
            gp += pitch[k] * _ramp(t, onsets[k], 0.08)
            hy += head_yaw[k] * _ramp(t, onsets[k] + head_lag_s, 0.4)
            hp += head_pitch[k] * _ramp(t, onsets[k] + head_lag_s, 0.4)
        return gy, gp, hy, hp

    gy, gp, _, _ = build(te)
    _, _, hy_e, hp_e = build(te)
    eye_yaw = gy - hy_e + 0.1 * rng.standard_normal(len(te))
    eye_pitch = gp - hp_e + 0.1 * rng.standard_normal(len(te))
    if blink_in_fixation:
        b = (te > onsets[2] + 0.6) & (te < onsets[2] + 0.75)  # a blink while fixating
        eye_yaw[b] = np.nan
        eye_pitch[b] = np.nan
    _, _, hy, hp = build(th)
    hy = hy + 0.05 * rng.standard_normal(len(th))
    hp = hp + 0.05 * rng.standard_normal(len(th))
    rec = Recording(
        subject="syn",
        head_reference="world",
        source="synthetic",
        streams=(
            Stream("eye", te, {"eye_yaw_deg": eye_yaw, "eye_pitch_deg": eye_pitch}),
            Stream("head", th + head_clock_offset_s, {"head_yaw_deg": hy, "head_pitch_deg": hp}),
        ),
    )
    truth = pd.DataFrame(
        {
            "onset_s": onsets,
            "target_yaw_deg": yaw,
            "target_pitch_deg": pitch,
            "eye_yaw_deg": yaw - head_yaw,
            "eye_pitch_deg": pitch - head_pitch,
            "head_yaw_deg": head_yaw,
            "head_pitch_deg": head_pitch,
        }
    )
    return rec, truth


@pytest.fixture(scope="module")
def session():
    return continuous_session()


def test_segmentation_recovers_the_shifts(session):
    rec, truth = session
    cont, alignment = align_streams(rec)
    assert alignment.rate_hz == pytest.approx(250)
    r, e = segment_gaze_shifts(cont, subject="syn")
    assert len(e) == len(truth)
    np.testing.assert_allclose(e["onset_s"], truth["onset_s"], atol=0.04)
    for c in (
        "target_yaw_deg",
        "target_pitch_deg",
        "eye_yaw_deg",
        "eye_pitch_deg",
        "head_yaw_deg",
        "head_pitch_deg",
    ):
        np.testing.assert_allclose(e[c], truth[c], atol=1.0, err_msg=c)
    # settled pose: eye + head = target on each axis
    np.testing.assert_allclose(e["eye_yaw_deg"] + e["head_yaw_deg"], e["target_yaw_deg"], atol=1e-9)
    # clean data: the only flag is the start eye position, set where the eye started off centre
    assert set(e["quality"]) <= {"ok", "eye_off_centre"}
    off = np.maximum(e["eye_start_yaw_deg"].abs(), e["eye_start_pitch_deg"].abs()) > 10
    assert (e["quality"] == "eye_off_centre").tolist() == off.tolist()
    # the recording table: one block per trial, time from shift onset, table columns only
    assert list(r.columns) == [
        "subject",
        "trial",
        "time_s",
        "target_yaw_deg",
        "target_pitch_deg",
        "eye_yaw_deg",
        "eye_pitch_deg",
        "head_yaw_deg",
        "head_pitch_deg",
        "eye_start_yaw_deg",
        "eye_start_pitch_deg",
        "head_start_yaw_deg",
        "head_start_pitch_deg",
        "quality",
    ]
    assert "torso_yaw_deg" not in r.columns
    first = r.groupby("trial")["time_s"].first()
    assert ((first >= -0.1 - 1e-9) & (first < 0)).all()  # pre_s of rest before the onset
    assert (r.loc[r["time_s"].abs() < 1e-9, "trial"].nunique()) == len(truth)  # t = 0 at onset
    last = r.groupby("trial")["time_s"].last()
    assert (last > np.asarray(e["duration_s"])).all()  # post_s after the settled window begins
    pre = r[r["time_s"] < -0.06]
    np.testing.assert_allclose(pre[["eye_yaw_deg", "head_yaw_deg"]], 0.0, atol=1.0)  # at rest
    assert sorted(r["trial"].unique()) == list(range(len(truth)))


def test_segmentation_thresholds_and_amplitude(session):
    rec, truth = session
    cont, _ = align_streams(rec)
    _, e = segment_gaze_shifts(cont, options=SegmentOptions(min_amplitude_deg=30))
    big = np.hypot(truth["target_yaw_deg"], truth["target_pitch_deg"]) >= 30
    assert len(e) == int(big.sum())
    with pytest.raises(ValueError, match="hysteresis"):
        SegmentOptions(onset_speed_deg_s=10, offset_speed_deg_s=20)


def test_blink_inside_a_shift_is_flagged():
    rec, truth = continuous_session(seed=4, blink_in_fixation=False)
    eye = rec.streams[0]
    t = eye.time_s
    b = (t > truth["onset_s"][5] + 0.01) & (t < truth["onset_s"][5] + 0.06)
    ang = {k: np.where(b, np.nan, v) for k, v in eye.angles.items()}
    rec = Recording("syn", (Stream("eye", t, ang), rec.streams[1]), "world", "synthetic")
    cont, _ = align_streams(rec)
    _, e = segment_gaze_shifts(cont)
    assert len(e) == len(truth)
    assert "blink" in e.loc[5, "quality"]
    assert e["quality"].drop(index=5).str.contains("blink").sum() == 0


def test_known_clock_offset_is_found_and_removed():
    offset = 0.12
    rec, truth = continuous_session(seed=1, head_clock_offset_s=offset)
    cont, alignment = align_streams(rec)
    # the head reads 0.12 s late: 0.12 s must be taken off its timestamps
    assert alignment.residual_lag_s == pytest.approx(-offset, abs=0.006)
    assert alignment.residual_correlation > 0.5
    cont2, alignment2 = align_streams(rec, offsets_s={"head": -offset})
    assert abs(alignment2.residual_lag_s) < 0.006
    assert alignment2.offsets_s == {"head": -offset}
    _, e = segment_gaze_shifts(cont2)
    np.testing.assert_allclose(e["head_yaw_deg"], truth["head_yaw_deg"], atol=1.0)
    with pytest.raises(InputError, match="offset for unknown stream 'torso'"):
        align_streams(rec, offsets_s={"torso": 1.0})


def test_streams_that_do_not_overlap_are_refused():
    rec, _ = continuous_session(seed=2, n_shifts=3, head_clock_offset_s=1000.0)
    with pytest.raises(InputError, match="do not overlap"):
        align_streams(rec)


def test_resample_keeps_gaps_and_estimate_lag():
    t = np.arange(0, 1, 0.01)
    v = np.sin(t)
    v[40:60] = np.nan  # 0.2 s gap
    grid = np.arange(0, 0.99, 0.004)
    out = resample(t, v, grid, max_gap_s=0.05)
    assert np.isnan(out[(grid > 0.4) & (grid < 0.59)]).all()
    np.testing.assert_allclose(out[grid < 0.39], np.sin(grid[grid < 0.39]), atol=1e-4)
    rng = np.random.default_rng(0)
    x = np.convolve(rng.standard_normal(3000), np.ones(20) / 20, "same")
    lag, peak = estimate_lag_s(
        x, np.roll(x, -7), 100.0
    )  # b is a leading copy: delay it by 7 samples
    assert lag == pytest.approx(0.07, abs=0.003) and peak > 0.99


def test_eye_only_recording():
    """A head-fixed subject: the eye carries the whole gaze shift, no head columns."""
    rec, truth = continuous_session(seed=3)
    eye, head = rec.streams
    gaze = {
        k: v + np.interp(eye.time_s, head.time_s, head.angles[k.replace("eye", "head")])
        for k, v in eye.angles.items()
    }
    eye_only = Recording("syn", (Stream("eye", eye.time_s, gaze),), "world", "synthetic")
    cont, alignment = align_streams(eye_only)
    assert alignment.residual_method == "single clock"
    r, e = segment_gaze_shifts(cont)
    assert "head_yaw_deg" not in e.columns and "head_yaw_deg" not in r.columns
    assert len(e) == len(truth)
    np.testing.assert_allclose(e["eye_yaw_deg"], truth["target_yaw_deg"], atol=1.0)
