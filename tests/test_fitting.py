"""Calibration: recovery of known truth, missing channels, pooling, identifiability, coverage.

Shapes are chosen so that most fits share one compile: at most 8 units of at most
384 trials (the solver pads to those buckets).
"""

import math
import warnings

import numpy as np
import pandas as pd
import pytest

from gazeshare.errors import InputError
from gazeshare.model import ShareParams, share_angles
from gazeshare.fitting import (CHANNELS, PAPER_THETA, PARAM_LABELS, check_table, fit_share,
                               settled_endpoints, validate_against_paper)

N_TRIALS = 300
TRUTH_MEAN = np.array([14.0, 31.0, 52.0, 125.0, 9.0, 21.0, 0.9, 0.9])
TRUTH_SD = np.array([2.0, 3.0, 4.0, 8.0, 1.5, 2.0, 0.04, 0.04])


def draw_truth(rng, n):
    t = TRUTH_MEAN + rng.standard_normal((n, 8)) * TRUTH_SD
    t[:, 6:] = np.clip(t[:, 6:], 0.0, 1.0)
    return t


_DRAW_ORDER = ("eye_yaw_deg", "head_yaw_deg", "torso_yaw_deg", "eye_pitch_deg", "head_pitch_deg",
               "torso_pitch_deg", "root_yaw_deg")
"""The order this generator draws the channels' noise in (fixed, so the tables and the
thresholds they were tuned on stay the same whatever order gazeshare keeps them in)."""


def make_table(truth, *, seed, n_trials=N_TRIALS, noise_deg=1.5, yaw_max=150.0,
               pitch_max=40.0, nan_frac=0.0, outlier_frac=0.0, drop=(), groups=None):
    """Endpoint table from the exact model plus Gaussian noise (own generator)."""
    rng = np.random.default_rng(seed)
    rows = []
    for i, th in enumerate(truth):
        sp = ShareParams(tuple(th[:4]), tuple(th[4:6]), th[6], th[7])
        yaw = rng.uniform(-yaw_max, yaw_max, n_trials)
        pitch = rng.uniform(-pitch_max, pitch_max, n_trials)
        a = share_angles(yaw, pitch, sp)
        obs = np.stack([getattr(a, c) for c in _DRAW_ORDER], axis=-1)
        obs = obs + rng.standard_normal(obs.shape) * noise_deg
        if nan_frac:
            obs[rng.random(obs.shape) < nan_frac] = np.nan
        if outlier_frac:
            bad = rng.random(obs.shape) < outlier_frac
            obs[bad] += rng.choice([-1, 1], bad.sum()) * rng.uniform(15, 30, bad.sum())
        df = pd.DataFrame({"subject": f"s{i:02d}", "trial": np.arange(n_trials),
                           "target_yaw_deg": yaw, "target_pitch_deg": pitch})
        for k, c in enumerate(_DRAW_ORDER):
            df[c] = obs[:, k]
        df = df[list(df.columns[:4]) + list(CHANNELS)]
        df["group"] = groups[i] if groups is not None else "g"
        rows.append(df)
    df = pd.concat(rows, ignore_index=True)
    return df.drop(columns=[c for c in df.columns if any(c.startswith(d) for d in drop)])


def fit(df, **kw):
    clean, info = check_table(df, "test", csv=False)
    return fit_share(clean, info=info, pad_trials=384, pad_units=8, **kw)


@pytest.fixture(scope="module")
def truth4():
    return draw_truth(np.random.default_rng(1), 4)


@pytest.mark.parametrize("noise_deg, bp_tol, w_tol", [(0.5, 0.25, 0.01), (1.5, 0.6, 0.02),
                                                      (3.0, 1.2, 0.04)])
def test_recovers_truth_at_several_noise_levels(truth4, noise_deg, bp_tol, w_tol):
    r = fit(make_table(truth4, seed=2, noise_deg=noise_deg), by="subject", pooling="none")
    err = np.abs(r.theta - truth4)
    assert r.identified.all()
    assert np.median(err[:, :6]) < bp_tol
    assert np.median(err[:, 6:]) < w_tol
    assert np.max(err[:, :6]) < 8 * bp_tol
    # the estimated noise is the injected one
    assert np.allclose(np.median(r.sigma_deg[:, :6]), noise_deg, rtol=0.15)


def test_nans_are_masked_and_outliers_do_not_drag(truth4):
    df = make_table(truth4, seed=3, noise_deg=1.0, nan_frac=0.15, outlier_frac=0.03)
    r = fit(df, by="subject", pooling="none")
    err = np.abs(r.theta - truth4)
    assert np.median(err[:, :6]) < 0.6 and np.median(err[:, 6:]) < 0.02
    # the same data with NaN zero-filled is clearly worse: masking is not zero-filling
    z = df.copy()
    z[list(CHANNELS)] = z[list(CHANNELS)].fillna(0.0)
    rz = fit(z, by="subject", pooling="none")
    assert np.median(np.abs(rz.theta - truth4)[:, :6]) > 1.3 * np.median(err[:, :6])


def test_eye_and_head_only_folds_torso(truth4):
    df = make_table(truth4, seed=4, noise_deg=1.0, drop=("torso_",))
    clean, info = check_table(df, "t", csv=False)
    assert info.fold_torso and info.joints == ("eye", "head")
    # the measured head of such a table is head-in-world = head + torso
    df2 = df.copy()
    tab = make_table(truth4, seed=4, noise_deg=1.0)
    df2["head_yaw_deg"] = tab["head_yaw_deg"] + tab["torso_yaw_deg"]
    df2["head_pitch_deg"] = tab["head_pitch_deg"] + tab["torso_pitch_deg"]
    r = fit(df2, by="subject", pooling="none")
    assert any("folded" in n for n in r.notes)
    idx = {k: i for i, k in enumerate(["b1", "b2", "b3", "b4", "c1", "c2", "alpha", "beta"])}
    for name in ("b3", "beta"):
        assert not r.identified[:, idx[name]].any()
        assert np.all(r.theta[:, idx[name]] == PAPER_THETA[idx[name]])
        assert np.all(np.isnan(r.std[:, idx[name]]))
    for name in ("b1", "b2", "b4", "c1", "c2", "alpha"):
        assert r.identified[:, idx[name]].all()
        assert np.median(np.abs(r.theta[:, idx[name]] - truth4[:, idx[name]])) < (
            0.03 if name == "alpha" else 0.8)


def test_head_and_torso_only(truth4):
    df = make_table(truth4, seed=5, noise_deg=0.5, drop=("eye_",))
    r = fit(df, by="subject", pooling="none")
    assert any("no eye" in n for n in r.notes)
    err = np.abs(r.theta - truth4)
    assert r.identified.all()
    assert np.median(err[:, :6]) < 0.6 and np.median(err[:, 6:]) < 0.02


def test_pooled_and_per_subject_agree_for_identical_subjects():
    th = TRUTH_MEAN[None, :]
    one = make_table(th, seed=6, n_trials=150, noise_deg=1.0)
    two = pd.concat([one, one.assign(subject="twin")], ignore_index=True)
    per = fit(two, by="subject", pooling="none")
    pooled = fit(two, by="pooled")
    assert per.ids == ["s00", "twin"]
    assert np.allclose(per.theta[0], per.theta[1], atol=1e-6)
    assert np.allclose(pooled.theta[0], per.theta[0], atol=0.02)
    # twice the data: the pooled standard errors are about 1/sqrt(2) of each subject's
    ratio = pooled.std[0] / per.std[0]
    assert np.all((ratio > 0.6) & (ratio < 0.8))


def test_partial_pooling_shrinks_a_sparse_subject():
    rng = np.random.default_rng(7)
    truth = np.tile(TRUTH_MEAN, (6, 1)) + rng.standard_normal((6, 8)) * TRUTH_SD * 0.3
    truth[:, 6:] = np.clip(truth[:, 6:], 0, 1)
    full = make_table(truth[:5], seed=8, noise_deg=1.5)
    sparse = make_table(truth[5:], seed=9, n_trials=14, noise_deg=4.0).assign(subject="sparse")
    df = pd.concat([full, sparse], ignore_index=True)
    none = fit(df, by="subject", pooling="none")
    part = fit(df, by="subject", pooling="partial")
    i = none.ids.index("sparse")
    group_median = np.median(none.theta[:5], axis=0)
    d_none = np.abs(none.theta[i] - group_median)
    d_part = np.abs(part.theta[i] - group_median)
    shown = np.isfinite(part.std[i])
    # what the sparse subject's own data identify (the rest is held at the group's median)
    assert shown.sum() >= 5
    held = ~part.free[i]
    assert np.all(np.isnan(part.std[i, held]))
    assert np.allclose(part.theta[i, held], part.prior[i, held])
    # pulled toward the group, and more certain, on the parameters both report
    both = shown & np.isfinite(none.std[i])
    assert np.all(d_part[both] <= d_none[both] + 1e-9)
    assert np.sum(d_part[both]) < 0.6 * np.sum(d_none[both])
    assert np.all(part.std[i, both] < none.std[i, both])
    # and closer to its truth; the well-measured subjects are not made worse
    assert np.sum(np.abs(part.theta[i] - truth[5])[both]) < np.sum(
        np.abs(none.theta[i] - truth[5])[both])
    assert np.mean(np.abs(part.theta[:5] - truth[:5])) <= 1.1 * np.mean(
        np.abs(none.theta[:5] - truth[:5]))


def test_a_value_pooled_past_the_last_trial_is_not_identified():
    """Identification is judged where the written value is. A subject whose yaw stops at
    58 deg, with 4 trials beyond its own b3 (56 deg), is pulled by partial pooling toward
    its group's 60-66 deg, past its last trial: the file's b3 is then a value its data do
    not bound, so it is flagged (before, the check made before pooling let it stand as
    identified, with no trial beyond it)."""
    rng = np.random.default_rng(3)
    truth = np.tile(TRUTH_MEAN, (6, 1)) + rng.standard_normal((6, 8)) * TRUTH_SD * 0.5
    truth[:, 2] = [64.0, 60.0, 66.0, 62.0, 63.0, 54.0]
    full = make_table(truth[:5], seed=8, noise_deg=0.5)
    sp = ShareParams(tuple(truth[5, :4]), tuple(truth[5, 4:6]), truth[5, 6], truth[5, 7])
    n = 60
    yaw = np.r_[rng.uniform(-50, 50, n - 5), [55.5, -56.5, 57.2, 57.8, -58.3]]
    pitch = rng.uniform(-40, 40, n)
    a = share_angles(yaw, pitch, sp)
    edge = pd.DataFrame({"subject": "edge", "trial": np.arange(n), "target_yaw_deg": yaw,
                         "target_pitch_deg": pitch, "group": "g"})
    noise = rng.standard_normal((n, len(CHANNELS))) * 2.0
    for k, c in enumerate(_DRAW_ORDER):
        edge[c] = getattr(a, c) + noise[:, k]
    df = pd.concat([full, edge], ignore_index=True)
    r = fit(df, by="subject", pooling="partial")
    i = r.ids.index("edge")
    assert r.free[i, 2] and r.theta[i, 2] > 58.3  # pooled past the last trial
    assert not r.identified[i, 2]
    assert r.reasons[i, 2].startswith("no trial beyond 58 deg")
    assert np.isnan(r.ci_low[i, 2]) and np.isnan(r.ci_high[i, 2])
    # every breakpoint written as identified has trials on both sides of its value
    for j, u in enumerate(r.ids):
        ay = np.abs(df.loc[df["subject"] == u, "target_yaw_deg"].to_numpy())
        for k in range(4):
            if r.identified[j, k]:
                v = r.theta[j, k]
                assert (ay > v).sum() >= 3 and (ay < v).sum() >= 3, (u, k, v)


def test_partial_pooling_does_not_shrink_by_an_unresolved_spread():
    """Six subjects with the same truth, measured noisily: their estimates spread by their
    own errors only, so the between-subject spread is not resolved above them. Shrinking
    would pull each subject most of the way to a median of noisy estimates with a prior
    treated as known; those parameters are left unpooled and the notes say so."""
    truth = np.tile(TRUTH_MEAN, (6, 1))
    df = make_table(truth, seed=41, noise_deg=3.0, n_trials=80)
    part = fit(df, by="subject", pooling="partial")
    none = fit(df, by="subject", pooling="none")
    note = [n for n in part.notes if n.startswith("partial pooling: not shrunk")]
    assert note, part.notes
    unpooled = [k for k, name in enumerate(PARAM_LABELS) if name in note[0]]
    assert len(unpooled) >= 3, note
    both = part.identified[:, unpooled] & none.identified[:, unpooled]
    assert both.sum() >= 10
    # no prior narrows them: their intervals are as wide as each subject's own data make them
    ratio = (part.std[:, unpooled] / none.std[:, unpooled])[both]
    assert np.median(ratio) > 0.9, ratio


def test_unidentifiable_breakpoints_are_flagged_and_held_where_the_data_allow(tmp_path):
    th = TRUTH_MEAN[None, :]
    df = make_table(th, seed=10, noise_deg=1.0, yaw_max=45.0)  # no trial beyond b3
    r = fit(df, by="pooled")
    assert not r.identified[0, 2] and not r.identified[0, 3]
    # held, not fitted: at the mean of what the data allow (the torso has not started by
    # 45 deg, so b3 is above that) under the human-range prior around the paper's 50 and 130
    assert not r.free[0, 2] and not r.free[0, 3]
    assert 45.0 < r.theta[0, 2] < 80.0 and 100.0 < r.theta[0, 3] < 160.0
    assert (r.prior[0, 2:4] == r.theta[0, 2:4]).all()
    assert "its mean given this unit's data" in r.reasons[0, 2]
    assert r.identified[0, [0, 1, 4, 5, 6]].all()
    unc = r.uncertainty(r.ids[0])["share.yaw_breakpoints_deg"]
    assert unc["identified"] == [True, True, False, False]
    assert unc["std"][2] != unc["std"][2]  # NaN: no fake precision
    from gazeshare.fitting import write_calibration
    from gazeshare.model._paramfile import load_params

    out = write_calibration(r, tmp_path / "cal", figures=False)
    pf = load_params(out / "params.json")
    assert pf.identified("share.yaw_breakpoints_deg") == (True, True, False, False)
    assert pf.uncertainty["share.yaw_breakpoints_deg"]["std"][2] is None
    v = validate_against_paper(r)
    assert set(v.loc[v.parameter.isin(["b3_deg", "b4_deg"]), "verdict"]) == {"not identified"}


def test_held_parameters_stay_held_in_the_solve():
    """A held breakpoint is exactly its value whatever the free ones below it do, and the
    free ones stay ordered around it (the reparametrisation of the solver)."""
    import jax.numpy as jnp

    from gazeshare.fitting import _solver as S

    rng = np.random.default_rng(3)
    raw = rng.normal(0.0, 2.0, (500, 8))
    free = rng.random((500, 8)) < 0.5
    fixed = np.tile(S.PAPER_THETA, (500, 1))
    th = np.asarray(S.theta_from_raw(jnp.asarray(raw), jnp.asarray(free), jnp.asarray(fixed)))
    assert np.all(th[~free] == fixed[~free])
    assert np.all(np.diff(th[:, :4], axis=1) > 0) and np.all(th[:, 5] > th[:, 4])
    assert np.all(th[:, 3] <= 180.0) and np.all(th[:, 5] <= 90.0)
    back = S.raw_from_theta(th, free, fixed)
    th2 = np.asarray(S.theta_from_raw(jnp.asarray(back), jnp.asarray(free), jnp.asarray(fixed)))
    assert np.allclose(th2, th, atol=1e-6)
    # in a fit: no trial beyond 80 deg, b4 is held at the paper's value exactly, b3 is free
    truth = TRUTH_MEAN[None, :].copy()
    truth[0, 3] = 130.0  # held at the right value: b3 is then unbiased
    r = fit(make_table(truth, seed=12, noise_deg=1.0, yaw_max=80.0), by="pooled")
    assert not r.identified[0, 3] and r.theta[0, 3] == 130.0 and not r.free[0, 3]
    assert "no trial beyond 80 deg" in r.reasons[0, 3]
    assert r.free[0, 2] and abs(r.theta[0, 2] - truth[0, 2]) < 1.0
    # ... but the ramp above b3 is read through the held b4, so whether b3 counts as
    # identified depends on how much b4's uncertainty (one unit: the human range) moves it
    # against the data's own precision; either way the reason names b4.
    if not r.identified[0, 2]:
        assert "held b4_deg" in r.reasons[0, 2], r.reasons[0, 2]
    else:
        assert r.std[0, 2] ** 2 <= (1 + 3.0) * r.std_data[0, 2] ** 2 + 1e-12


def test_interval_coverage():
    """95% Gauss-Newton intervals cover the truth at a binomially plausible rate."""
    hits = []
    for rep in range(4):
        truth = draw_truth(np.random.default_rng(100 + rep), 8)
        r = fit(make_table(truth, seed=200 + rep, noise_deg=1.5), by="subject", pooling="none")
        hits.append((truth >= r.ci_low) & (truth <= r.ci_high))
    hits = np.concatenate(hits)
    n = hits.size  # 256 intervals (correlated within a subject: tolerant bound)
    sd = math.sqrt(0.95 * 0.05 / n)
    assert 0.95 - 4.5 * sd <= hits.mean() <= 1.0


def test_bootstrap_intervals():
    th = TRUTH_MEAN[None, :]
    df = make_table(th, seed=11, n_trials=150, noise_deg=1.0)
    df = pd.concat([df, df.assign(subject="twin")], ignore_index=True)
    gn = fit(df, by="pooled")
    bs = fit(df, by="pooled", bootstrap=7, seed=3)
    assert bs.bootstrap == 7
    assert np.all(bs.ci_low <= bs.theta + 1e-9) and np.all(bs.theta <= bs.ci_high + 1e-9)
    ratio = bs.std[0] / gn.std[0]
    assert np.all((ratio > 0.2) & (ratio < 3.0))


def test_groups_from_age_bands(truth4):
    df = make_table(truth4, seed=12, n_trials=150, noise_deg=1.0).drop(columns=["group"])
    df["age_years"] = np.repeat([10.0, 30.0, 45.0, 70.0], 150)
    r = fit(df, by="group")
    assert sorted(r.ids) == ["adult", "child", "older"]
    i = r.ids.index("adult")
    assert r.n_trials[i] == 300


# ---------------------------------------------------------------------------
# Tables (no JAX work).

def _base():
    return make_table(TRUTH_MEAN[None, :], seed=13, n_trials=20, noise_deg=0.5)


@pytest.mark.parametrize("mutate, message", [
    pytest.param(lambda d: d.drop(columns=["target_yaw_deg"]), "missing column 'target_yaw_deg'",
                 id="missing-column"),
    pytest.param(lambda d: d.rename(columns={"eye_yaw_deg": "eye_yaw_rad"}), "radians",
                 id="rad-column"),
    pytest.param(lambda d: d.rename(columns={"head_yaw_deg": "head_yaw"}), "no known unit",
                 id="no-unit"),
    pytest.param(lambda d: d.assign(target_yaw_deg=np.deg2rad(d.target_yaw_deg),
                                    target_pitch_deg=np.deg2rad(d.target_pitch_deg)),
                 "look like radians", id="radian-values"),
    pytest.param(lambda d: d.assign(target_yaw_deg=np.nan), "no row has finite", id="no-rows"),
    pytest.param(lambda d: pd.concat([d, d.iloc[:2].assign(subject="ghost", trial=[0, 1],
                                                           target_yaw_deg=np.nan)]),
                 "subject 'ghost' has no trial", id="empty-subject"),
    pytest.param(lambda d: d.assign(importance="urgent"), "not one of low, medium, high",
                 id="bad-importance"),
    pytest.param(lambda d: d.assign(trial=1.5), "is not an integer", id="bad-trial"),
    pytest.param(lambda d: pd.concat([d, d.iloc[:1]]), "appears twice", id="duplicate-trial"),
    pytest.param(lambda d: d.drop(columns=[c for c in d.columns if c.startswith(("eye_", "torso_"))]),
                 "measured joints: head", id="head-only"),
    pytest.param(lambda d: d.assign(age_years=np.inf), "line 2: column age_years: inf is not an "
                 "age in years (0 <= age < 200)", id="infinite-age"),
    pytest.param(lambda d: d.assign(age_years=-1e300), "column age_years: -1e+300 is not an age",
                 id="negative-age"),
    pytest.param(lambda d: d.assign(group=np.where(np.arange(len(d)) % 2, "a", "b")),
                 "line 3: subject 's00' is in group 'a' but in 'b' on line 2: a subject belongs "
                 "to one group", id="subject-in-two-groups"),
    pytest.param(lambda d: d.drop(columns=["group"], errors="ignore").assign(
        age_years=np.where(np.arange(len(d)) % 2, 17.0, 30.0)),
                 "(groups from the age_years bands): a subject belongs", id="age-in-two-bands"),
    pytest.param(lambda d: d.assign(group="g", age_years=np.where(np.arange(len(d)) % 2, 17.0,
                                                                  30.0)),
                 "a subject's ages lie in one age band", id="age-in-two-bands-with-groups"),
    pytest.param(lambda d: d.assign(eye_yaw_deg=np.where(np.arange(len(d)) == 3, np.inf,
                                                         d.eye_yaw_deg)),
                 "line 5: column eye_yaw_deg: 'inf' is not a measurement", id="infinite-angle"),
    pytest.param(lambda d: d.assign(root_yaw_deg=1e300),
                 "column root_yaw_deg: 1e+300 is not an angle in degrees (|angle| <= 100000)",
                 id="root-yaw-overflow"),
    pytest.param(lambda d: d.assign(target_pitch_deg=200.0),
                 "column target_pitch_deg: 200 is not an angle in degrees (|angle| <= 90)",
                 id="pitch-beyond-90"),
    pytest.param(lambda d: d.assign(eye_start_yaw_deg=1e300),
                 "column eye_start_yaw_deg: 1e+300 is not an angle", id="start-overflow"),
    pytest.param(lambda d: d.assign(quality=np.where(np.arange(len(d)) == 2, "lokomotion", "ok")),
                 "line 4: column quality: unknown flag 'lokomotion'", id="unknown-quality-flag"),
])
def test_bad_tables_are_one_line_errors(mutate, message):
    with pytest.raises(InputError) as exc:
        check_table(mutate(_base()), "cohort.csv")
    text = str(exc.value)
    assert message in text and text.startswith("cohort.csv") and "\n" not in text


def test_subject_ids_have_one_spelling():
    """" s00" is subject s00 (a CSV reader strips spaces from numbers, not from text), and a
    numeric id read as a float is written without its ".0"."""
    d = _base()
    d.loc[3, "subject"] = " s00"
    clean, _ = check_table(d, "c.csv")
    assert set(clean["subject"]) == {"s00"}
    clean, _ = check_table(_base().assign(subject=7.0), "c.csv")
    assert set(clean["subject"]) == {"7"}


def test_a_short_row_in_a_csv_is_refused(tmp_path):
    """pandas fills a short row with NaN (lost samples): one cut in the middle of a file is
    refused, naming its line, with or without quoted fields."""
    from gazeshare.fitting import read_table

    text = _base().to_csv(index=False).splitlines()
    text[5] = ",".join(text[5].split(",")[:6])
    for quote in ("", '"'):
        path = tmp_path / "short.csv"
        rows = [text[0].replace("subject", f"{quote}subject{quote}")] + text[1:]
        path.write_text("\n".join(rows) + "\n")
        with pytest.raises(InputError, match=r"short.csv: line 6: the row has 6 of the header's"):
            read_table(path)


def test_a_latin1_table_and_a_link_loop_are_named(tmp_path):
    """Bytes that are not UTF-8: their offset and line; a loop of links: said so."""
    from gazeshare.fitting import load_measurements, read_table

    path = tmp_path / "latin1.csv"
    text = _base().to_csv(index=False)
    path.write_bytes(text.replace("s00", "s\xe900", 1).encode("latin-1"))
    at = text.index("s00") + 1
    with pytest.raises(InputError, match=rf"not UTF-8 text \(byte 0xe9 at offset {at}, line 2\)"):
        read_table(path)
    (tmp_path / "a.csv").symlink_to(tmp_path / "b.csv")
    (tmp_path / "b.csv").symlink_to(tmp_path / "a.csv")
    with pytest.raises(InputError, match=r"a.csv: a loop of symbolic links"):
        load_measurements([tmp_path / "a.csv"])


def test_csv_line_numbers_in_errors(tmp_path):
    d = _base()
    d["trial"] = d["trial"].astype(object)
    d.loc[4, "trial"] = "x"
    with pytest.raises(InputError, match="line 6: column trial"):
        check_table(d, "c.csv", csv=True)


def test_settled_pose_from_recordings():
    from gazeshare.data_synthetic import NoiseModel, sample_cohort

    c = sample_cohort(5, 2, 6, rate_hz=60.0, duration_s=2.0, noise=NoiseModel.off(),
                      yaw_range_deg=(-150, 150))
    rec, info = check_table(c.recordings, "rec", csv=False)
    assert info.kind == "recordings"
    ends, unsettled = settled_endpoints(rec)
    assert unsettled == 0 and len(ends) == 12
    truth = c.endpoints.set_index(["subject", "trial"])
    got = ends.set_index(["subject", "trial"])
    for ch in ("eye_yaw_deg", "head_yaw_deg", "torso_yaw_deg", "root_yaw_deg"):
        assert np.allclose(got[ch], truth.loc[got.index, ch], atol=0.05)


# ---------------------------------------------------------------------------
# Solver pieces.


def test_a_recorded_trial_with_two_targets_is_refused():
    from gazeshare.data_synthetic import NoiseModel, sample_cohort

    rec = sample_cohort(5, 1, 3, rate_hz=60.0, duration_s=1.0, noise=NoiseModel.off()).recordings
    check_table(rec, "rec.csv")  # one target per trial
    rec.loc[rec.index[5], "target_pitch_deg"] += 1.0
    with pytest.raises(InputError, match=r"^rec.csv: line 7: column target_pitch_deg: .* earlier "
                       r"in trial 0 of subject 's0000': a trial has one target$"):
        check_table(rec, "rec.csv")


def test_settled_pose_of_a_trial_without_samples_over_its_window():
    # a trial whose samples share one time stamp has no first half of the settling window:
    # counted as unsettled (was a KeyError from pandas when no trial had one)
    from gazeshare.data_synthetic import NoiseModel, sample_cohort

    c = sample_cohort(5, 2, 6, rate_hz=60.0, duration_s=2.0, noise=NoiseModel.off(),
                      yaw_range_deg=(-150, 150))
    rec, _ = check_table(c.recordings, "rec", csv=False)
    good, _ = settled_endpoints(rec)
    one = rec.copy()
    first = (one["subject"] == one["subject"].iloc[0]) & (one["trial"] == one["trial"].iloc[0])
    one.loc[first, "time_s"] = 1.0
    ends, unsettled = settled_endpoints(one)
    assert unsettled == 1 and len(ends) == len(good) - 1
    pd.testing.assert_frame_equal(ends, good.iloc[1:].reset_index(drop=True))
    ends, unsettled = settled_endpoints(rec.assign(time_s=0.0))
    assert unsettled == 12 and len(ends) == 0

def test_exact_jax_model_matches_the_numpy_model():
    import jax.numpy as jnp

    from gazeshare.fitting._solver import predict_exact

    rng = np.random.default_rng(14)
    yaw, pitch = rng.uniform(-180, 180, 400), rng.uniform(-60, 60, 400)
    imp = rng.choice([0.7, 1.0, 1.2], 400)
    th = np.array([12.0, 28.0, 47.0, 120.0, 8.0, 22.0, 0.9, 0.8])
    a = share_angles(yaw, pitch, ShareParams(tuple(th[:4]), tuple(th[4:6]), th[6], th[7]),
                     importance=imp)
    ref = np.stack([getattr(a, c) for c in CHANNELS], axis=-1)
    got = np.asarray(predict_exact(jnp.asarray(th), jnp.asarray(yaw), jnp.asarray(pitch),
                                   jnp.asarray(imp)))
    assert np.abs(got - ref).max() < 1e-9
    folded = np.asarray(predict_exact(jnp.asarray(th), jnp.asarray(yaw), jnp.asarray(pitch),
                                      jnp.asarray(imp), 1.0))
    head, torso = CHANNELS.index("head_yaw_deg"), CHANNELS.index("torso_yaw_deg")
    assert np.allclose(folded[:, head], ref[:, head] + ref[:, torso])


def test_masked_median_is_the_exact_median_of_valid_entries():
    import jax

    from gazeshare.fitting._solver import _masked_median

    rng = np.random.default_rng(15)
    x = rng.standard_normal((3, 51, 7)) * 5
    x[0, :, 0] = np.round(x[0, :, 0])  # ties
    ok = rng.random(x.shape) > 0.3
    ok[1, :, 2] = False  # an empty column
    ok[2, :, 3] = False
    ok[2, :2, 3] = True  # two entries: even count
    got = np.asarray(jax.vmap(_masked_median)(x, ok))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # the all-NaN column
        ref = np.nanmedian(np.where(ok, x, np.nan), axis=1)
    assert np.array_equal(np.isnan(got), np.isnan(ref))
    assert np.allclose(got[~np.isnan(ref)], ref[~np.isnan(ref)], atol=1e-12)


def test_solver_reports_steps_and_converges(truth4):
    """The optimistix-built LM stops early (statistical rule) and every unit ends converged."""
    r = fit(make_table(truth4, seed=16, noise_deg=1.0), by="subject", pooling="none")
    assert r.converged.all()
    # a short repr (the arrays are for the attributes), and a frozen record
    text = repr(r)
    assert text.startswith("<FitResult subject (pooling none): 4 unit(s), ") and len(text) < 200
    assert "profile likelihood intervals" in text
    import dataclasses

    with pytest.raises(dataclasses.FrozenInstanceError):
        r.theta = None
    with pytest.raises(ValueError, match="linear_solver"):
        from gazeshare.fitting import SolverOptions

        SolverOptions(linear_solver="lu")


def test_goodness_of_fit_names_data_the_model_does_not_describe(truth4):
    """Model data: adequate. An eye share that decays smoothly with |yaw| (no plateau,
    no breakpoints) is a monotone share the flexible curve follows and the paper's
    piecewise model cannot: inadequate, with the channel named."""
    good = fit(make_table(truth4, seed=21, noise_deg=0.5), by="subject", pooling="none")
    assert [g["verdict"] for g in good.goodness] == ["adequate"] * 4
    df = make_table(truth4[:2], seed=22, noise_deg=0.5)
    rng = np.random.default_rng(5)
    yaw = df["target_yaw_deg"].to_numpy()
    eye = yaw * np.exp(-np.abs(yaw) / 25.0)
    head = yaw - eye
    df["eye_yaw_deg"] = eye + rng.normal(0, 0.5, len(df))
    df["head_yaw_deg"] = head + rng.normal(0, 0.5, len(df))
    df["torso_yaw_deg"] = rng.normal(0, 0.5, len(df))
    df["root_yaw_deg"] = np.nan
    bad = fit(df, by="subject", pooling="none")
    for g in bad.goodness:
        assert g["verdict"] == "inadequate"
        assert g["residual_scale_deg"] > 2 * g["noise_deg"]
        assert "eye_yaw" in g["reason"]
    v = validate_against_paper(bad)
    # never "adequate"; a unit whose solve also did not converge is reported as failed
    assert set(v["model_fit"]) <= {"inadequate", "failed"}


def test_a_breakpoint_pair_with_no_trial_in_its_ramp_is_not_identified():
    """c1 and c2 fitted into the gap between two trials: only the gap is known."""
    from gazeshare.fitting._identify import judge_identified
    from gazeshare.fitting._units import build_units

    th = TRUTH_MEAN[None, :]
    df = make_table(th, seed=21, noise_deg=1.0)
    clean, _ = check_table(df, "t", csv=False)
    units = build_units(clean, "subject")
    ap = np.sort(np.abs(units.pitch[0, :units.n_trials[0]]))
    j = int(np.argmax(np.diff(ap) * ((ap[:-1] > 6) & (ap[1:] < 30))))  # widest gap 6-30 deg
    lo_gap, hi_gap = ap[j], ap[j + 1]
    theta = np.array(PAPER_THETA, dtype=float)[None, :].copy()
    theta[0, 4] = lo_gap + 0.25 * (hi_gap - lo_gap)
    theta[0, 5] = lo_gap + 0.75 * (hi_gap - lo_gap)
    std = np.full((1, 8), 0.1)
    free = np.ones((1, 8), dtype=bool)
    reasons = np.full((1, 8), "", dtype=object)
    ident = judge_identified(units, theta, std, free, reasons)
    assert not ident[0, 4] and not ident[0, 5]
    assert "no trial between c1_deg and c2_deg" in reasons[0, 4]
    # with a trial inside the ramp, the same check passes
    theta[0, 5] = hi_gap + 0.5
    reasons[:] = ""
    ident = judge_identified(units, theta, std, free, reasons)
    assert ident[0, 4], reasons[0, 4]


def test_a_refit_runs_in_calls_of_the_fits_own_shape(monkeypatch):
    """BatchSolver.refit (a held parameter's grid, a lower optimum) calls the solver in
    chunks of the fit's call shape (8 units up to 8, else a large fit's chunk), so a
    cohort whose data need a refit compiles no program a smaller cohort did not."""
    import dataclasses

    from gazeshare.fitting import SolverOptions
    from gazeshare.fitting._batch_solver import BatchSolver, fit_padding, units_per_call

    seen = []

    def spy(self, *args, chunk_units=None, **kwargs):
        seen.append((len(self.units.ids), chunk_units))
        return {}

    monkeypatch.setattr(BatchSolver, "solve", spy)
    truth = draw_truth(np.random.default_rng(23), 2)
    from gazeshare.fitting._share_fit import share_input

    clean, info = check_table(make_table(truth, seed=23, noise_deg=1.0), "test", csv=False)
    units = share_input(clean, info=info).units
    z = np.zeros((2, 8))
    for n_fit, chunk in ((1, 8), (2, 8), (8, 8), (9, units_per_call()), (1000, units_per_call())):
        fitted = fit_padding(dataclasses.replace(units, pad_units=0,
                                                 ids=[f"u{i}" for i in range(n_fit)]))
        solver = BatchSolver.of(dataclasses.replace(units, pad_units=fitted.pad_units),
                                SolverOptions())
        seen.clear()
        solver.refit(np.array([0, 1, 1]), z[[0, 1, 1]].astype(bool), z[[0, 1, 1]],
                     np.ones((3, 7)), z[[0, 1, 1]], z[[0, 1, 1]], z[[0, 1, 1]])
        assert seen == [(3, chunk)], (n_fit, seen)


def test_an_estimate_in_a_local_optimum_is_refitted_from_the_lower_one():
    """refit_better replaces a unit's solve by the refit from a lower point its profile
    found, and leaves a unit alone where that point is not lower."""
    import dataclasses

    from gazeshare.fitting._batch_solver import BatchSolver
    from gazeshare.fitting._profile import Profile
    from gazeshare.fitting._records import Stage
    from gazeshare.fitting._uncertainty import refit_better

    truth = draw_truth(np.random.default_rng(22), 2)
    df = make_table(truth, seed=22, noise_deg=1.0)
    r = fit(df, by="subject", pooling="none")
    units, free, u = r.units, r.free, len(r.ids)
    sig = np.asarray(r.sigma_deg)
    z = np.zeros((u, 8))
    solver = BatchSolver.of(units, r.options)
    good = solver.refit(np.arange(u), free, r.prior, 1.0 / sig, z, z, r.theta)
    # pretend the first solve had stopped 3 deg off in b2 for unit 0, at a higher loss
    out = {k: np.array(v, copy=True) for k, v in good.items()}
    out["theta"][0, 1] += 3.0
    out["loss"][0] += 5.0
    nan = np.full((u, 8), np.nan)
    prof = Profile(nan, nan, nan.astype(bool), nan.astype(bool),
                   better=np.array([-5.0, 0.0]), better_theta=r.theta.copy())
    stage = Stage(out=out, free=free, std=nan, ident=free, reasons=nan.astype(object),
                  prior=r.prior, sigma=sig, mu=z, isd=z, held_rejected=np.zeros(u, dtype=bool),
                  held_post=np.zeros((u, 8), dtype=bool), pop_sd=nan)
    before = dataclasses.replace(stage).out["theta"].copy()
    out, mask = refit_better(solver, out, prof, stage, sig, np.zeros(u, dtype=bool))
    assert mask.tolist() == [True, False]
    assert np.array_equal(stage.out["theta"], before)  # the stage's own record is untouched
    assert abs(out["theta"][0, 1] - r.theta[0, 1]) < 0.05
    assert out["loss"][0] <= float(good["loss"][0]) + 1e-6


def test_an_optimum_on_a_bound_is_converged_not_failed():
    """Eyes that carry more than the whole shift (alpha 1.2, beyond the fitted range's
    upper end 1.05) put the optimum on that bound: the Gauss-Newton step still on offer
    points across it, a gain the unit cannot have, so the fit is converged, not failed."""
    from gazeshare.fitting import _solver as S

    rng = np.random.default_rng(5)
    theta = np.array([15.0, 30.0, 50.0, 130.0, 10.0, 20.0, 1.2, 0.9])
    n = 200
    yaw, pitch = rng.uniform(-150, 150, n), rng.uniform(-40, 40, n)
    obs = np.asarray(S.predict_exact(theta, yaw, pitch, np.ones(n)), dtype=float)
    obs = obs[:, [CHANNELS.index(c) for c in _DRAW_ORDER]]
    obs = obs + rng.standard_normal(obs.shape) * 1.0
    df = pd.DataFrame({"subject": "s00", "trial": np.arange(n), "target_yaw_deg": yaw,
                       "target_pitch_deg": pitch, "group": "g"})
    for k, c in enumerate(_DRAW_ORDER):
        df[c] = obs[:, k]
    r = fit(df, by="subject", pooling="none")
    assert r.theta[0, 6] == 1.0  # reported clipped to [0, 1]
    assert not r.failed[0] and r.converged[0]
    assert r.identified[0, 7]


def test_a_held_breakpoint_takes_the_side_its_data_allow(tmp_path):
    """No trial below 13 deg: b1 cannot be identified, but trials at 13-20 deg show the
    ramp has begun, so the data disfavour the paper's 15 and allow anything below ~13. The
    held value is the mean of that posterior (prior around the held value times this
    unit's likelihood), below 15, and it is the value the solve used."""
    truth = TRUTH_MEAN[None, :].copy()
    truth[0, 0] = 11.0
    # few, noisy trials: the data disfavour 15 without rejecting it (with 300 trials they
    # reject it, and the all-free fit is written instead)
    df = make_table(truth, seed=21, noise_deg=2.0, n_trials=80)
    df = df[np.abs(df.target_yaw_deg) >= 13.0].reset_index(drop=True)
    df["trial"] = np.arange(len(df))
    r = fit(df, by="pooled")
    assert not r.free[0, 0] and not r.identified[0, 0]
    assert r.theta[0, 0] < 13.5, r.theta[0, 0]
    assert "its mean given this unit's data" in r.reasons[0, 0]
    assert r.prior[0, 0] == r.theta[0, 0]  # held in the solve at the value reported
    # alpha trades against the held b1: with one unit, b1's spread is the whole human range,
    # so alpha either rests on it (flagged, naming b1) or covers the truth
    if r.identified[0, 6]:
        assert abs(r.theta[0, 6] - truth[0, 6]) < 3 * r.std[0, 6]
    else:
        assert "held b1_deg" in r.reasons[0, 6], r.reasons[0, 6]
    # the file says what it was held at and where its spread came from
    import json

    from gazeshare.fitting import write_calibration

    out = write_calibration(r, tmp_path / "cal", figures=False)
    pf = json.loads((out / "params.json").read_text())
    assert pf["share"]["yaw_breakpoints_deg"][0] == pytest.approx(r.theta[0, 0])
    held = pf["provenance"]["extra"]["held_parameter_sd"]["b1_deg"]
    assert held["held_at"] == "posterior mean" and held["from"] in ("cohort", "human range")


def test_a_yaw_only_design_holds_the_pitch_breakpoints_before_any_solve():
    """Identification from the design: with pitch channels measured but no trial shifting
    in pitch, c1 and c2 are held from the start (no solve spent on them), with the reason;
    a unit that does shift in pitch keeps them free."""
    from gazeshare.fitting._identify import MIN_TRIALS_SIDE, design_free
    from gazeshare.fitting._units import build_units

    df = make_table([PAPER_THETA, PAPER_THETA], seed=3, n_trials=40)
    df.loc[df["subject"] == "s00", "target_pitch_deg"] = 0.0
    clean, _ = check_table(df, "test", csv=False)
    units = build_units(clean, "subject")
    reasons = np.full((2, len(PARAM_LABELS)), "", dtype=object)
    free = design_free(units, False, reasons)
    c = [PARAM_LABELS.index("c1_deg"), PARAM_LABELS.index("c2_deg")]
    i0, i1 = units.ids.index("s00"), units.ids.index("s01")
    assert not free[i0, c].any() and free[i1, c].all()
    assert all(f"fewer than {2 * MIN_TRIALS_SIDE} measured trials shift in pitch" in r
               for r in reasons[i0, c])
    assert free[i0, :4].all()  # the yaw breakpoints stay free


def test_a_warm_refit_row_is_moved_only_where_the_program_moved_it():
    """In float32 (the CLI's) a warm refit from the optimum is not 'moved' (its next pass
    would reject the same steps), and one from a perturbed start is."""
    import jax

    from gazeshare.fitting import SolverOptions
    from gazeshare.fitting._batch_solver import BatchSolver
    from gazeshare.fitting._exact import exact_channels
    from gazeshare.fitting._layout import paper_theta
    from gazeshare.fitting._units import UnitData

    u, n = 2, 40
    theta = np.tile(paper_theta(), (u, 1))
    yaw = np.tile(np.linspace(-150.0, 150.0, n), (u, 1))
    pitch = np.tile(np.linspace(-40.0, 40.0, n), (u, 1))
    imp = np.ones((u, n))
    obs = exact_channels(theta, yaw, pitch, imp)
    units = UnitData(ids=list("ab"), yaw=yaw, pitch=pitch, importance=imp, obs=obs,
                     n_trials=np.full(u, n), group=[""] * u, subjects=[["s"]] * u)
    start = theta.copy()
    start[1, 0] += 2.0  # b1 two degrees off
    z = np.zeros((u, 8))
    with jax.enable_x64(False):
        solver = BatchSolver.of(units, SolverOptions())
        out = solver._warm_pass(np.ones((u, 8), bool), theta, np.ones((u, 7)), z, z,
                                start, 3)
    assert out["moved"].tolist() == [False, True]


def test_a_warm_refit_row_that_accepted_no_step_is_not_run_again(monkeypatch):
    """A row short of the stopping rule goes on in a next pass only where its pass accepted
    a step: from the same point with the same damping it would reject the same steps."""
    from gazeshare.fitting import SolverOptions
    from gazeshare.fitting._batch_solver import BatchSolver
    from gazeshare.fitting._units import UnitData

    u, n = 4, 8
    units = UnitData(ids=list("abcd"), yaw=np.zeros((u, n)), pitch=np.zeros((u, n)),
                     importance=np.ones((u, n)), obs=np.zeros((u, n, 7)),
                     n_trials=np.full(u, n), group=[""] * u, subjects=[["s"]] * u)
    solver = BatchSolver(units, SolverOptions(), np.zeros((u, 16, 8)))
    calls = []

    def one_pass(self, free, fixed, inv_sigma, mu, prior_isd, start, steps):
        first = not calls
        calls.append([str(i) for i in self.units.ids])
        moved = np.array([i in "ac" for i in self.units.ids]) & first
        return {"theta": np.array(start, dtype=float), "loss": np.zeros(moved.shape),
                "steps": np.full(moved.shape, steps), "done": np.zeros(moved.shape, bool),
                "moved": moved}

    monkeypatch.setattr(BatchSolver, "_warm_pass", one_pass)
    z = np.zeros((u, 8))
    out = solver.warm_refit(z.astype(bool), z, np.ones((u, 7)), z, z, z)
    assert calls == [list("abcd"), ["a", "c"]]  # b and d stopped; a and c stopped moving
    assert out["steps"].tolist() == [6, 3, 6, 3]


@pytest.mark.parametrize("n", [-1, 2.5, True, "100", 100_001])
def test_a_bootstrap_count_out_of_range_is_refused_by_the_library(n):
    """The CLI's bound holds for the library too: a count of refits that is not a whole
    number in 0..100,000 would run for days or fail deep inside the fit."""
    from gazeshare.fitting import calibrate

    with pytest.raises(ValueError, match="bootstrap must be a whole number"):
        calibrate(pd.DataFrame(), bootstrap=n)
