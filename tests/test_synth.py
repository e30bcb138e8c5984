"""Synthetic cohorts: determinism, truth, noise, tables, lab formats (BVH, gaze.csv), CLI."""

import dataclasses
import hashlib
import io
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from gazeshare.data_synthetic import (AgeGroup, LabFormats, NoiseModel, Population, SKELETON,
                                      sample_cohort, write_cohort)
from gazeshare.data_synthetic._noise import CHANNELS
from gazeshare.importers import bvh_angles, read_bvh_motion
from gazeshare.model import (IMPORTANCE_SCALE, InputError, load_params, share_angles,
                             transition_trajectories_np)
from gazeshare.model import BvhJoint, BvhSkeleton, bvh_text, write_bvh

N_SUBJ, N_TRIALS = 3, 6  # one shape for every cohort with time series: one JIT compile
QUIET = NoiseModel.off()
PUPIL_HEADER = ("section id,recording id,timestamp [ns],gaze x [px],gaze y [px],worn,"
                "fixation id,blink id,azimuth [deg],elevation [deg]")


def only(**fields) -> NoiseModel:
    """A noise model with everything off except ``fields``."""
    return dataclasses.replace(QUIET, **fields)


@pytest.fixture(scope="module")
def noisy():
    return sample_cohort(7, N_SUBJ, N_TRIALS, importance={"low": 2, "medium": 1, "high": 1})


@pytest.fixture(scope="module")
def clean():
    return sample_cohort(7, N_SUBJ, N_TRIALS, noise=QUIET,
                         importance={"low": 2, "medium": 1, "high": 1})


@pytest.fixture(scope="module")
def written(noisy, tmp_path_factory):
    out = tmp_path_factory.mktemp("cohort") / "a"
    files = write_cohort(noisy, out)
    return out, files


def _digests(folder: Path) -> dict:
    return {str(p.relative_to(folder)): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(folder.rglob("*")) if p.is_file()}


# ---------------------------------------------------------------------------
# determinism and seeds


def test_same_seed_gives_byte_identical_files(written, tmp_path):
    out, files = written
    again = sample_cohort(7, N_SUBJ, N_TRIALS, importance={"low": 2, "medium": 1, "high": 1})
    write_cohort(again, tmp_path / "b")
    assert _digests(out) == _digests(tmp_path / "b")
    assert set(files) == set(_digests(out))
    manifest = json.loads((out / "manifest.json").read_text())
    for rel, rec in manifest["files"].items():
        assert hashlib.sha256((out / rel).read_bytes()).hexdigest() == rec["sha256"]


def test_different_seed_gives_different_data(noisy):
    other = sample_cohort(8, N_SUBJ, N_TRIALS, importance={"low": 2, "medium": 1, "high": 1})
    assert not np.allclose(other.endpoints["target_yaw_deg"], noisy.endpoints["target_yaw_deg"])
    assert other.truth["s0000"] != noisy.truth["s0000"]
    assert not other.recordings["head_yaw_deg"].equals(noisy.recordings["head_yaw_deg"])


def test_subject_does_not_depend_on_cohort_size_or_noise(noisy, clean):
    small = sample_cohort(7, 2, N_TRIALS, endpoints_only=True, noise=QUIET,
                          importance={"low": 2, "medium": 1, "high": 1})
    assert small.truth["s0001"] == noisy.truth["s0001"]
    ep = clean.endpoints[clean.endpoints.subject == "s0001"].reset_index(drop=True)
    small_ep = small.endpoints[small.endpoints.subject == "s0001"].reset_index(drop=True)
    pd.testing.assert_frame_equal(small_ep.drop(columns=["subject", "group", "importance"]),
                                  ep.drop(columns=["subject", "group", "importance"]))
    # noise changes the measurements, never the targets or the truth
    np.testing.assert_array_equal(noisy.endpoints["target_yaw_deg"],
                                  clean.endpoints["target_yaw_deg"])
    assert noisy.truth == clean.truth


def test_jax_key_seeds_are_accepted_and_distinct():
    import jax

    a = sample_cohort(jax.random.key(3), 2, 4, endpoints_only=True)
    b = sample_cohort(jax.random.key(3), 2, 4, endpoints_only=True)
    c = sample_cohort(3, 2, 4, endpoints_only=True)
    pd.testing.assert_frame_equal(a.endpoints, b.endpoints)
    assert a.truth != c.truth
    legacy = sample_cohort(jax.random.PRNGKey(3), 2, 4, endpoints_only=True)
    assert legacy.truth == a.truth  # the same key data either way


@pytest.mark.parametrize("bad", [-1, 1.5, "3", True])
def test_bad_seed_is_refused(bad):
    with pytest.raises((TypeError, ValueError)):
        sample_cohort(bad, 1, 1, endpoints_only=True)


# ---------------------------------------------------------------------------
# the population


def test_population_is_in_range_and_has_structure():
    c = sample_cohort(11, 600, 1, endpoints_only=True)
    s = c.summary
    yaw = s[["b1_deg", "b2_deg", "b3_deg", "b4_deg"]].to_numpy()
    pitch = s[["c1_deg", "c2_deg"]].to_numpy()
    assert np.all(np.diff(yaw, axis=1) > 0) and np.all(yaw > 0) and np.all(yaw <= 180)
    assert np.all(np.diff(pitch, axis=1) > 0) and np.all(pitch > 0) and np.all(pitch < 90)
    for w in ("alpha", "beta"):
        assert s[w].between(0.0, 1.0).all() and s[w].max() < 1.0
        assert 0.85 <= s[w].median() <= 0.98
    movers, non = s[s.head_mover], s[~s.head_mover]
    assert 0.3 < len(movers) / len(s) < 0.7
    assert movers.b1_deg.mean() < non.b1_deg.mean() - 2.0  # Fuller 1992
    assert movers.alpha.mean() < non.alpha.mean()
    assert s.b1_deg.std() > 2.0  # eye-only range varies by subject (Stahl 1999)
    by_group = s.groupby("group").mean(numeric_only=True)
    assert set(by_group.index) == {"child", "adult", "older"}
    assert by_group.loc["older", "head_latency_s"] > by_group.loc["adult", "head_latency_s"]
    assert by_group.loc["child", "t0_s"] > by_group.loc["adult", "t0_s"]
    assert by_group.loc["older", "eye_max_deg"] < by_group.loc["adult", "eye_max_deg"]
    for g, (lo, hi) in (("child", (7, 13)), ("adult", (20, 60)), ("older", (60, 81))):
        ages = s[s.group == g].age_years
        assert ages.between(lo, hi).all()
    # groups interleave: any prefix of the cohort is balanced
    assert set(s.group[:3]) == {"child", "adult", "older"}


def test_custom_age_groups():
    groups = (AgeGroup("young", (18.0, 30.0)), AgeGroup("old", (70.0, 90.0), weight=3.0))
    c = sample_cohort(1, 40, 2, endpoints_only=True, age_groups=groups)
    counts = c.summary.group.value_counts()
    assert set(counts.index) == {"young", "old"} and counts["old"] > counts["young"]
    with pytest.raises(ValueError):
        AgeGroup("bad", (50.0, 40.0))
    with pytest.raises(ValueError):
        Population(groups=(AgeGroup("a", (1.0, 2.0)), AgeGroup("a", (3.0, 4.0))))


# ---------------------------------------------------------------------------
# truth and the model


def test_truth_files_load_back_equal(written, noisy):
    out, _ = written
    for sid, params in noisy.truth.items():
        loaded = load_params(out / "truth" / f"{sid}.json")
        assert loaded.params == params
        assert loaded.provenance["extra"]["subject"] == sid
    summary = pd.read_csv(out / "truth" / "cohort.csv")
    assert list(summary.subject) == list(noisy.truth)
    np.testing.assert_allclose(summary.b1_deg,
                               [p.share.yaw_breakpoints_deg[0] for p in noisy.truth.values()])
    np.testing.assert_allclose(summary.t0_s, [p.transition.t0_s for p in noisy.truth.values()])


def test_endpoints_equal_the_share_model_without_noise(clean):
    ep = clean.endpoints
    assert ep.importance.nunique() > 1
    for sid, params in clean.truth.items():
        rows = ep[ep.subject == sid]
        scale = rows.importance.map(IMPORTANCE_SCALE).to_numpy(dtype=float)
        want = share_angles(rows.target_yaw_deg.to_numpy(), rows.target_pitch_deg.to_numpy(),
                            params, importance=scale)
        for k, col in enumerate(CHANNELS):
            np.testing.assert_allclose(rows[col].to_numpy(), want[k], atol=5.1e-5)


def test_recordings_follow_the_transition_model_without_noise(clean):
    rec = clean.recordings
    trials = clean.trials
    for sid, params in clean.truth.items():
        rows = rec[rec.subject == sid]
        tr = trials[trials.subject == sid].set_index("trial")
        want = transition_trajectories_np(
            rows.time_s.to_numpy(), rows.target_yaw_deg.to_numpy(),
            rows.target_pitch_deg.to_numpy(), params,
            onset_s=tr.loc[rows.trial, "eye_onset_s"].to_numpy(),
            importance=rows.importance.map(IMPORTANCE_SCALE).to_numpy(dtype=float))
        for k, col in enumerate(CHANNELS):
            np.testing.assert_allclose(rows[col].to_numpy(), want[k], atol=2e-3)
    # before onset the subject rests; at the end of the window it sits at the endpoint
    assert (rec.time_s < 0).any() and np.all(rec.loc[rec.time_s < 0, list(CHANNELS)] == 0)
    last = rec.groupby(["subject", "trial"], observed=True).tail(1).reset_index(drop=True)
    done = (trials.settled_s < last.time_s).to_numpy()
    assert done.mean() > 0.5
    for col in CHANNELS:
        np.testing.assert_allclose(last.loc[done, col], clean.endpoints.loc[done, col], atol=2e-3)


def test_table_columns_match_spec(noisy):
    spec = ["subject", "trial", "time_s", "target_yaw_deg", "target_pitch_deg", "eye_yaw_deg",
            "eye_pitch_deg", "head_yaw_deg", "head_pitch_deg", "torso_yaw_deg",
            "torso_pitch_deg", "root_yaw_deg", "age_years", "group", "importance"]
    assert list(noisy.recordings.columns) == spec
    assert list(noisy.endpoints.columns) == [c for c in spec if c != "time_s"]
    rec = noisy.recordings
    n = round(2.0 * 120.0)
    assert len(rec) == N_SUBJ * N_TRIALS * n
    t = rec.time_s.to_numpy().reshape(-1, n)
    assert np.all(np.diff(t, axis=1) > 0) and np.allclose(t[:, 0], -0.1, atol=0.4 / 120)
    assert set(rec.importance.unique()) <= {"low", "medium", "high"}
    for col in ("trial",):
        assert rec[col].dtype.kind == "i"


def test_csv_and_parquet_read_back(written, noisy):
    out, _ = written
    for name, df in (("recordings", noisy.recordings), ("endpoints", noisy.endpoints)):
        header = (out / f"{name}.csv").read_text().splitlines()[0]
        assert header == ",".join(df.columns)
        for back in (pd.read_csv(out / f"{name}.csv"), pd.read_parquet(out / f"{name}.parquet")):
            assert list(back.columns) == list(df.columns)
            assert list(back.subject.astype(str)) == list(df.subject.astype(str))
            for col in ("time_s", *CHANNELS):
                if col not in df:
                    continue
                a, b = back[col].to_numpy(float), df[col].to_numpy(float)
                np.testing.assert_array_equal(np.isnan(a), np.isnan(b))
                np.testing.assert_allclose(a, b, atol=1e-6, equal_nan=True)
    assert ",," in (out / "recordings.csv").read_text()  # lost samples are empty cells


# ---------------------------------------------------------------------------
# measurement noise


def test_white_noise_statistics(clean):
    c = sample_cohort(7, N_SUBJ, N_TRIALS, noise=only(eye_sd_deg=0.8, mocap_sd_deg=0.25,
                                                      endpoint_eye_sd_deg=0.6,
                                                      endpoint_mocap_sd_deg=0.1),
                      importance={"low": 2, "medium": 1, "high": 1}, lab=LabFormats(subjects=0))
    d = c.recordings[list(CHANNELS)].to_numpy(float) - clean.recordings[list(CHANNELS)].to_numpy(float)
    sd = d.std(axis=0)
    np.testing.assert_allclose(sd[:2], 0.8, rtol=0.08)
    np.testing.assert_allclose(sd[2:], 0.25, rtol=0.08)
    assert abs(d.mean()) < 0.02
    e = c.endpoints[list(CHANNELS)].to_numpy(float) - clean.endpoints[list(CHANNELS)].to_numpy(float)
    assert 0.4 < e[:, :2].std() < 0.8 and 0.06 < e[:, 2:].std() < 0.14


def test_offsets_are_constant_per_subject(clean):
    c = sample_cohort(7, N_SUBJ, N_TRIALS, noise=only(eye_offset_sd_deg=1.0,
                                                      mocap_offset_sd_deg=0.5),
                      importance={"low": 2, "medium": 1, "high": 1}, lab=LabFormats(subjects=0))
    d = c.recordings[list(CHANNELS)].to_numpy(float) - clean.recordings[list(CHANNELS)].to_numpy(float)
    per_subject = d.reshape(N_SUBJ, -1, len(CHANNELS))
    assert np.all(per_subject.std(axis=1) < 1e-3)
    assert np.any(np.abs(per_subject[:, 0, :]) > 0.05)


def test_drift_is_slow_and_timestamps_jitter(clean):
    c = sample_cohort(7, N_SUBJ, N_TRIALS, noise=only(eye_drift_sd_deg=1.0,
                                                      timestamp_jitter_s=0.001),
                      importance={"low": 2, "medium": 1, "high": 1}, lab=LabFormats(subjects=0))
    t = c.recordings.time_s.to_numpy().reshape(-1, 240)
    dt = np.diff(t, axis=1)
    assert np.all(dt > 0) and 0.0008 < dt.std() < 0.002
    # drift: eye rows at rest (before onset) show a slow offset, the same within a trial
    rest = c.recordings[c.recordings.time_s < 0]
    per_trial = rest.groupby(["subject", "trial"], observed=True).eye_yaw_deg
    assert per_trial.std().max() < 0.05 and per_trial.mean().abs().max() > 0.1
    assert np.all(rest.head_yaw_deg == 0)


def test_blinks_and_dropouts_are_nan_gaps(clean):
    c = sample_cohort(7, N_SUBJ, N_TRIALS, noise=only(blink_rate_hz=1.5,
                                                      blink_duration_s=(0.1, 0.3),
                                                      mocap_dropout_rate_hz=0.5),
                      importance={"low": 2, "medium": 1, "high": 1}, lab=LabFormats(subjects=0))
    rec, ev = c.recordings, c.events
    assert (ev.kind == "blink").sum() >= 5 and (ev.kind == "mocap_dropout").sum() >= 1
    want_eye = np.zeros(len(rec), dtype=bool)
    want_head = np.zeros(len(rec), dtype=bool)
    want_torso = np.zeros(len(rec), dtype=bool)
    t = rec.time_s.to_numpy()
    key = rec.subject.astype(str).to_numpy(), rec.trial.to_numpy()
    for e in ev.itertuples():
        inside = (key[0] == e.subject) & (key[1] == e.trial) & (t >= e.start_s) & (t < e.end_s)
        {"eye": want_eye, "head": want_head, "torso": want_torso}[e.channel][inside] = True
    np.testing.assert_array_equal(rec.eye_yaw_deg.isna(), want_eye)
    np.testing.assert_array_equal(rec.eye_pitch_deg.isna(), want_eye)
    np.testing.assert_array_equal(rec.head_yaw_deg.isna(), want_head)
    np.testing.assert_array_equal(rec.torso_pitch_deg.isna(), want_torso)
    assert want_eye.sum() > 50 and not rec.root_yaw_deg.isna().any()
    ok = ~want_eye
    np.testing.assert_allclose(rec.eye_yaw_deg[ok], clean.recordings.eye_yaw_deg[ok], atol=1e-4)


def test_spikes_and_marker_swaps(clean):
    c = sample_cohort(7, N_SUBJ, N_TRIALS, noise=only(spike_rate_hz=1.0, swap_rate_hz=0.5),
                      importance={"low": 2, "medium": 1, "high": 1}, lab=LabFormats(subjects=0))
    d = c.recordings[list(CHANNELS)].to_numpy(float) - clean.recordings[list(CHANNELS)].to_numpy(float)
    ev = c.events
    n_spikes = (ev.kind == "spike").sum()
    assert n_spikes >= 5
    jumps = np.abs(d[:, 0]) > 2.5  # spikes are 3-15 deg on one sample each
    assert jumps.sum() == n_spikes
    swaps = ev[ev.kind == "swap"]
    assert len(swaps) >= 1
    moved = (np.abs(d[:, 2]) > 5) | (np.abs(d[:, 4]) > 5)
    assert moved.any() and np.all(np.abs(d[~moved, 2:]) < 1e-3)


def test_endpoint_outliers_and_missing():
    c = sample_cohort(5, 20, 50, endpoints_only=True,
                      noise=only(endpoint_outlier_prob=0.1, endpoint_missing_prob=0.1))
    ref = sample_cohort(5, 20, 50, endpoints_only=True, noise=QUIET)
    d = c.endpoints[list(CHANNELS)].to_numpy(float) - ref.endpoints[list(CHANNELS)].to_numpy(float)
    missing = np.isnan(d[:, 0])
    assert 0.05 < missing.mean() < 0.15 and np.all(np.isnan(d[:, 1]) == missing)
    big = np.abs(np.nan_to_num(d)) > 4.9
    assert 0.04 < big.any(axis=1).mean() < 0.15 and big.sum(axis=1).max() == 1


def test_noise_model_helpers():
    assert NoiseModel().scaled(0.0).eye_sd_deg == 0.0
    assert NoiseModel().scaled(2.0).eye_sd_deg == pytest.approx(1.4)
    with pytest.raises(ValueError):
        NoiseModel(eye_sd_deg=-1.0)
    with pytest.raises(ValueError):
        NoiseModel(blink_duration_s=(0.3, 0.1))


# ---------------------------------------------------------------------------
# lab formats


def parse_bvh(path):
    """The file as the project's BVH importer reads it: joints (name, parent, channels
    exactly as written) and the motion (frame time, frame matrix)."""
    motion = read_bvh_motion(path)
    written = [ln.split()[2:] for ln in Path(path).read_text().splitlines()
               if ln.strip().startswith("CHANNELS")]
    sk = motion.skeleton
    assert [list(sk.joint(n).channels) for n in sk.order] == written
    joints = [{"name": n, "channels": list(sk.joint(n).channels), "parent": sk.joint(n).parent}
              for n in sk.order]
    return joints, motion


def test_bvh_parses_back_to_the_same_angles(written, noisy):
    out, _ = written
    sid = "s0000"
    rec = noisy.lab[sid]
    joints, motion = parse_bvh(out / "lab" / sid / "mocap.bvh")
    assert [j["name"] for j in joints] == ["Hips", "Spine", "Chest", "Neck", "Head"]
    assert [j["parent"] for j in joints] == [None, "Hips", "Spine", "Chest", "Neck"]
    assert joints[0]["channels"][:3] == ["Xposition", "Yposition", "Zposition"]
    assert all(j["channels"][-3:] == ["Zrotation", "Xrotation", "Yrotation"] for j in joints)
    assert motion.frame_time_s == pytest.approx(1 / 120, abs=1e-8)
    clocks = json.loads((out / "lab" / sid / "clocks.json").read_text())
    assert motion.motion.shape == (clocks["bvh"]["frames"], 18)
    # forward kinematics by the importer: torso on pelvis, head on torso, root yaw
    angles = bvh_angles(motion)
    assert angles["joints"] == {"pelvis": "Hips", "chest": "Chest", "head": "Head"}
    m = rec.mocap
    for c in ("torso_yaw_deg", "torso_pitch_deg", "head_yaw_deg", "head_pitch_deg",
              "root_yaw_deg"):
        np.testing.assert_allclose(angles[c], m[c], atol=1e-3, err_msg=c)
    assert np.abs(rec.mocap.head_yaw_deg).max() > 20  # real movement, not zeros


def test_gaze_csv_parses_back_with_pupil_conventions(written, noisy):
    out, _ = written
    sid = "s0000"
    text = (out / "lab" / sid / "gaze.csv").read_text()
    assert text.splitlines()[0] == PUPIL_HEADER
    g = pd.read_csv(out / "lab" / sid / "gaze.csv")
    eye = noisy.lab[sid].eye
    np.testing.assert_array_equal(g["timestamp [ns]"], eye.timestamp_ns)
    assert np.all(np.diff(g["timestamp [ns]"]) > 0)
    rate = 1e9 / np.median(np.diff(g["timestamp [ns]"]))
    assert rate == pytest.approx(200, rel=0.01)
    # Pupil azimuth is positive to the RIGHT, our yaw positive LEFT
    np.testing.assert_allclose(g["azimuth [deg]"], -eye.eye_yaw_deg, atol=1e-9)
    np.testing.assert_allclose(g["elevation [deg]"], eye.eye_pitch_deg, atol=1e-9)
    assert (g["gaze x [px]"][eye.eye_yaw_deg > 5] < 800).all()  # looking left: left of centre
    blinks = pd.read_csv(out / "lab" / sid / "blinks.csv")
    in_blink = g["blink id"].notna().to_numpy()
    np.testing.assert_array_equal(in_blink, eye.blink.to_numpy())
    assert set(g["blink id"].dropna().astype(int)) <= set(blinks["blink id"])
    assert g.loc[in_blink, "azimuth [deg]"].isna().all()
    for b in blinks.itertuples():
        ts = g["timestamp [ns]"]
        inside = (ts >= b[4]) & (ts < b[5])
        assert (g.loc[inside, "blink id"] == b[3]).all()


def test_lab_clocks_are_consistent_with_the_model(tmp_path):
    """Noise off: BVH frames and gaze samples, mapped through clocks.json, follow the model."""
    lab = LabFormats(subjects=1)
    c = sample_cohort(4, 1, N_TRIALS, noise=QUIET, lab=lab)
    write_cohort(c, tmp_path / "c")
    folder = tmp_path / "c" / "lab" / "s0000"
    clocks = json.loads((folder / "clocks.json").read_text())
    trials = pd.read_csv(folder / "trials.csv")
    params = c.truth["s0000"]
    onset = c.trials.set_index("trial").eye_onset_s
    period = clocks["session"]["trial_period_s"]
    base = clocks["session"]["baseline_s"]

    def model(session_s):
        k = np.clip(np.floor(session_s / period).astype(int), 0, N_TRIALS - 1)
        local = session_s - k * period - base
        tr = trials.set_index("trial")
        return transition_trajectories_np(local, tr.target_yaw_deg.to_numpy()[k],
                                          tr.target_pitch_deg.to_numpy()[k], params,
                                          onset_s=onset.to_numpy()[k])

    g = pd.read_csv(folder / "gaze.csv")
    session_s = (g["timestamp [ns]"] - clocks["gaze"]["timestamp_ns_at_session_zero"]) / 1e9
    want = model(session_s.to_numpy())
    np.testing.assert_allclose(-g["azimuth [deg]"], want.eye_yaw_deg, atol=2e-4)
    np.testing.assert_allclose(g["elevation [deg]"], want.eye_pitch_deg, atol=2e-4)
    _, motion = parse_bvh(folder / "mocap.bvh")
    frame_time, frames = motion.frame_time_s, motion.motion
    assert frame_time == pytest.approx(1 / clocks["bvh"]["rate_hz"], abs=1e-8)
    # the file's Frame Time is rounded (8 decimals); the exact rate is in clocks.json
    frame_s = clocks["bvh"]["frame0_session_s"] + np.arange(len(frames)) / clocks["bvh"]["rate_hz"]
    want = model(frame_s)
    np.testing.assert_allclose(frames[:, 8], want.torso_yaw_deg, atol=2e-4)  # Spine Yrotation
    np.testing.assert_allclose(frames[:, 16], -want.head_pitch_deg, atol=2e-4)  # Head Xrotation
    # the known offset between the clocks
    bvh0 = clocks["gaze_timestamp_ns_at_bvh_frame0"]
    for t in trials.itertuples():
        assert (t.onset_gaze_timestamp_ns - bvh0) / 1e9 == pytest.approx(
            t.onset_bvh_frame / clocks["bvh"]["rate_hz"], abs=1e-6)


# ---------------------------------------------------------------------------
# the BVH writer


def test_bvh_writer_general_skeleton(tmp_path):
    sk = BvhSkeleton((
        BvhJoint("root", (0, 0, 0), None, ("Xposition", "Yposition", "Zposition",
                                           "Yrotation", "Xrotation", "Zrotation")),
        BvhJoint("a", (0, 5, 0), "root", ("Xrotation", "Yrotation", "Zrotation")),
        BvhJoint("b", (1, 0, 0), "root", ("Zrotation", "Yrotation", "Xrotation")),
        BvhJoint("a2", (0, 3, 0), "a"),
    ))
    assert sk.order == ("root", "a", "a2", "b")
    rng = np.random.default_rng(0)
    frames = {"root": rng.uniform(-90, 90, (5, 6)), "b": rng.uniform(-90, 90, (5, 3))}
    path = write_bvh(tmp_path / "x.bvh", sk, frames, 1 / 30)
    joints, motion = parse_bvh(path)
    ft, back = motion.frame_time_s, motion.motion
    assert [j["name"] for j in joints] == ["root", "a", "a2", "b"]
    assert joints[3]["channels"] == ["Zrotation", "Yrotation", "Xrotation"]
    assert ft == pytest.approx(1 / 30, abs=1e-8)
    np.testing.assert_allclose(back[:, :6], frames["root"], atol=5e-5)
    np.testing.assert_allclose(back[:, 12:15], frames["b"], atol=5e-5)
    assert np.all(back[:, 6:12] == 0)
    assert "-0.0000" not in path.read_text()
    with pytest.raises(ValueError, match="more than once"):
        BvhSkeleton((BvhJoint("x"), BvhJoint("x", parent="x")))
    with pytest.raises(ValueError, match="not a joint"):
        BvhSkeleton((BvhJoint("x"), BvhJoint("y", parent="z")))
    with pytest.raises(ValueError, match="finite"):
        bvh_text(sk, {"root": np.full((2, 6), np.nan)}, 0.1)
    with pytest.raises(ValueError, match="shape"):
        bvh_text(sk, np.zeros((2, 3)), 0.1)
    assert len(SKELETON.channel_columns()) == 18


# ---------------------------------------------------------------------------
# writing and the command line


def test_write_refuses_non_empty_folder_and_overwrites_cleanly(tmp_path, noisy):
    out = tmp_path / "o"
    write_cohort(noisy, out, formats=("parquet",), lab_formats=False)
    with pytest.raises(InputError, match="not empty"):
        write_cohort(noisy, out)
    small = sample_cohort(1, 1, 2, endpoints_only=True)
    files = write_cohort(small, out, formats=("csv",), overwrite=True)
    present = {str(p.relative_to(out)) for p in out.rglob("*") if p.is_file()}
    assert present == set(files)  # stale files of the previous cohort are gone
    assert not list(tmp_path.glob(".o.*"))  # no temporary folder left behind
    with pytest.raises(ValueError):
        write_cohort(small, tmp_path / "p", formats=("xlsx",))


def _cli(*args, cwd=None):
    return subprocess.run([sys.executable, "-m", "gazeshare.cli.main", *args],
                          capture_output=True, text=True, cwd=cwd)


def test_cli_end_to_end(tmp_path):
    out = tmp_path / "cli"
    res = _cli("synth", "-o", str(out), "--subjects", "2", "--trials", "2", "--rate", "60",
               "--seed", "5", "--quiet", "--lab-subjects", "1")
    assert res.returncode == 0, res.stderr
    assert "wrote" in res.stdout
    for rel in ("recordings.csv", "recordings.parquet", "endpoints.csv", "truth/s0000.json",
                "truth/cohort.csv", "lab/s0000/mocap.bvh", "lab/s0000/gaze.csv",
                "manifest.json"):
        assert (out / rel).is_file(), rel
    assert not (out / "lab" / "s0001").exists()
    assert len(pd.read_csv(out / "recordings.csv")) == 2 * 2 * 120
    ep = tmp_path / "ep"
    res = _cli("synth", "-o", str(ep), "--subjects", "3", "--trials", "4", "--endpoints",
               "--format", "parquet", "--quiet")
    assert res.returncode == 0, res.stderr
    assert not (ep / "recordings.parquet").exists() and (ep / "endpoints.parquet").is_file()
    assert not (ep / "endpoints.csv").exists() and not (ep / "lab").exists()


@pytest.mark.parametrize("args, code, needle", [
    pytest.param(["--subjects", "0"], 1, "--subjects", id="zero-subjects"),
    pytest.param(["--trials", "x"], 1, "--trials", id="non-numeric-trials"),
    pytest.param(["--rate", "-5"], 1, "--rate", id="negative-rate"),
    pytest.param(["--rate", "nan"], 1, "--rate", id="nan-rate"),
    pytest.param(["--yaw-range", "10"], 1, "--yaw-range", id="bad-range"),
    pytest.param(["--pitch-range=-95,10"], 1, "--pitch-range", id="pitch-out-of-range"),
    pytest.param(["--duration", "0.001"], 1, "samples", id="too-short"),
    pytest.param(["--format", "xlsx"], 2, "--format", id="bad-format"),
    pytest.param(["--noise-scale", "1e300"], 1, "--noise-scale: must be at most 100",
                 id="noise-beyond-any-lab"),
])
def test_cli_bad_arguments_give_one_line(tmp_path, capsys, args, code, needle):
    assert _main("synth", "-o", str(tmp_path / "x"), *args) == code
    err = capsys.readouterr().err
    lines = err.strip().splitlines()
    assert len(lines) == 1 and needle in lines[0] and "Traceback" not in err
    assert not (tmp_path / "x").exists()


def _main(*argv):
    """The CLI in-process (exit code; argparse's SystemExit included)."""
    from gazeshare.cli.main import main

    try:
        return main(list(argv))
    except SystemExit as exc:
        return exc.code


def test_cli_refuses_non_empty_output(tmp_path, capsys):
    (tmp_path / "full").mkdir()
    (tmp_path / "full" / "keep.txt").write_text("mine")
    assert _main("synth", "-o", str(tmp_path / "full"), "--subjects", "1", "--trials", "1") == 1
    assert len(capsys.readouterr().err.strip().splitlines()) == 1
    assert (tmp_path / "full" / "keep.txt").read_text() == "mine"
    assert _main("synth", "--subjects", "1") == 2
    assert len(capsys.readouterr().err.strip().splitlines()) == 1


def test_csv_in_parallel_parts_is_the_same_bytes(noisy, monkeypatch):
    from gazeshare.data_synthetic import _write

    whole = _write.csv_bytes(noisy.recordings)
    monkeypatch.setattr(_write, "_CSV_ROWS_PER_PART", 1000)
    assert _write.csv_bytes(noisy.recordings) == whole
    assert whole.count(b"\n") == len(noisy.recordings) + 1


# ---------------------------------------------------------------------------
# the fast writing path gives the bytes of the straightforward one


def _reference_dumps(value, level=0):
    """The parameter-file layout as first written (kept here as the reference)."""
    if isinstance(value, dict):
        if not value:
            return "{}"
        if not any(isinstance(v, (dict, list)) for v in value.values()):
            inline = "{" + ", ".join(f"{json.dumps(k, ensure_ascii=False)}: "
                                     f"{_reference_dumps(v, 0)}" for k, v in value.items()) + "}"
            if len(inline) <= 72:
                return inline
        pad = "  " * (level + 1)
        items = [f"{pad}{json.dumps(k, ensure_ascii=False)}: {_reference_dumps(v, level + 1)}"
                 for k, v in value.items()]
        return "{\n" + ",\n".join(items) + "\n" + "  " * level + "}"
    if isinstance(value, list) and not any(isinstance(v, (dict, list)) for v in value):
        return "[" + ", ".join(_reference_dumps(v, level) for v in value) + "]"
    if isinstance(value, list):
        pad = "  " * (level + 1)
        return ("[\n" + ",\n".join(pad + _reference_dumps(v, level + 1) for v in value) + "\n"
                + "  " * level + "]")
    if isinstance(value, float) and not np.isfinite(value):
        raise ValueError(f"cannot write {value!r}: parameter files hold finite numbers only")
    return json.dumps(value, ensure_ascii=False)


def _outcome(fn, doc):
    try:
        return fn(doc)
    except (ValueError, TypeError) as exc:
        return type(exc)


def test_truth_files_are_the_bytes_save_params_writes(written, noisy, tmp_path):
    from gazeshare.data_synthetic._write import _truth_doc_provenance
    from gazeshare.model import save_params

    out, _ = written
    for row in noisy.summary.to_dict("records"):
        sid = row["subject"]
        path = save_params(tmp_path / f"{sid}.json", noisy.truth[sid],
                           provenance=_truth_doc_provenance(noisy, sid, row), durable=False)
        data = (out / "truth" / f"{sid}.json").read_bytes()
        assert path.read_bytes() == data
        doc = json.loads(data)
        assert data.decode("utf-8") == _reference_dumps(doc) + "\n"
    # every output gets the permissions open() and mkdir() give (mkstemp/mkdtemp do not)
    from gazeshare._io import UMASK

    assert (out.stat().st_mode & 0o777) == 0o777 & ~UMASK
    assert ((out / "truth" / "s0000.json").stat().st_mode & 0o777) == 0o666 & ~UMASK
    assert ((tmp_path / "s0000.json").stat().st_mode & 0o777) == 0o666 & ~UMASK


def _json_values():
    from hypothesis import strategies as st

    scalars = (st.none() | st.booleans() | st.integers(-10**20, 10**20)
               | st.floats(allow_nan=True, allow_infinity=True, width=64)
               | st.text(max_size=12) | st.sampled_from(["a\u00e9", "\u2028", 'q"\\', "\x00"]))
    return st.recursive(
        scalars | st.tuples(scalars, scalars),
        lambda inner: (st.lists(inner, max_size=5)
                       | st.dictionaries(st.text(max_size=8) | st.integers(0, 9), inner,
                                         max_size=6)),
        max_leaves=30)


def test_parameter_file_layout_matches_the_reference():
    from hypothesis import given, settings
    from hypothesis import strategies as st

    from gazeshare.model import dumps_params

    @settings(max_examples=400, deadline=None, derandomize=True)
    @given(st.dictionaries(st.text(max_size=10), _json_values(), max_size=8))
    def check(doc):
        want = _outcome(lambda d: _reference_dumps(d) + "\n", doc)
        assert _outcome(dumps_params, doc) == want

    check()
    # numpy scalars fall back to json.dumps exactly as before (float64 is a float)
    doc = {"x": np.float64(1.25), "y": [np.float64(2.0), 3], "z": {"w": np.float64(-0.0)}}
    assert dumps_params(doc) == _reference_dumps(doc) + "\n"
    with pytest.raises(ValueError, match="finite"):
        dumps_params({"a": {"b": [1.0, np.float64("nan")]}})


def test_a_failing_table_leaves_nothing_behind(tmp_path, monkeypatch):
    from gazeshare.data_synthetic import _write

    small = sample_cohort(2, 4, 3, endpoints_only=True)

    def broken(path, table):
        raise OSError("disk full (simulated)")

    monkeypatch.setattr(_write, "_new_parquet", broken)
    with pytest.raises(OSError, match="simulated"):
        write_cohort(small, tmp_path / "c")
    assert list(tmp_path.iterdir()) == []  # neither the folder nor its temporary sibling


def test_repeated_values_are_formatted_as_pyarrow_formats_them(monkeypatch):
    from gazeshare.data_synthetic import _write

    rng = np.random.default_rng(3)
    edge = np.array([0.0, -0.0, 1e-7, -2.5e-5, 1e16, 123456789012.5, 0.1 + 0.2, np.nan, 5.0,
                     -180.0, 1 / 3])
    n = 20_000
    df = pd.DataFrame({
        "few": rng.choice(edge, n),  # repeats: formatted once per distinct value
        "grid": np.round(rng.uniform(-180, 180, n), 1),
        "noisy": rng.normal(0, 100, n),  # mostly distinct: formatted directly
        "count": rng.integers(-3, 3, n),
        "f32": rng.choice(edge[:7], n).astype(np.float32),
    })
    assert _write._repetitive_columns(_write._arrow(df)) == (0, 1, 3, 4)
    fast = _write.csv_bytes(df)
    monkeypatch.setattr(_write, "_repetitive_columns", lambda table: ())
    assert _write.csv_bytes(df) == fast
    back = pd.read_csv(io.BytesIO(fast))
    for col in df.columns:  # shortest round-trip text: the values come back exactly
        np.testing.assert_array_equal(back[col].to_numpy().astype(df[col].dtype),
                                      df[col].to_numpy())
    lines = fast.split(b"\n")
    neg_zero = np.flatnonzero((df["few"] == 0) & np.signbit(df["few"]))[0]
    assert lines[1 + neg_zero].startswith(b"-0,")  # -0 stays -0 (hashing is bit-exact)
