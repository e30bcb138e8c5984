"""Timing calibration from recordings: latencies and T_0 recovered from synthetic time series."""

import pytest

from gazeshare.data_synthetic import NoiseModel, sample_cohort
from gazeshare.fitting import (TIMING_FIELDS, Calibration, TimingOptions, check_table, fit_share,
                               fit_timing, validate_against_paper)


@pytest.fixture(scope="module")
def fitted():
    cohort = sample_cohort(11, 2, 30, rate_hz=60.0, duration_s=2.0,
                           yaw_range_deg=(-150.0, 150.0), noise=NoiseModel().scaled(0.5))
    rec, info = check_table(cohort.recordings, "rec", csv=False)
    share = fit_share(rec, info=info, by="subject", pooling="none", pad_trials=384, pad_units=8)
    timing = fit_timing(share, options=TimingOptions(max_trials=16))
    share = Calibration(share, timing=timing, recordings=share.recordings)
    return cohort, share, timing


def test_latencies_recovered(fitted):
    cohort, share, timing = fitted
    for i, s in enumerate(timing.ids):
        truth = cohort.truth[s].transition
        k = {f: j for j, f in enumerate(TIMING_FIELDS)}
        for f in ("head_latency_s", "torso_latency_s"):
            assert timing.identified[i, k[f]]
            assert abs(timing.values[i, k[f]] - getattr(truth, f)) < 0.010, f
        # T_0 is the centre of per-trial onsets spread by 30 ms: within 3 standard errors
        assert abs(timing.t0_s[i] - truth.t0_s) < max(3 * timing.t0_std[i], 0.010)
        assert timing.rms_deg[i] < 1.5


def test_timing_in_params_and_validation(fitted):
    cohort, share, timing = fitted
    unit = share.ids[0]
    p = share.params(unit)
    i = timing.ids.index(unit)
    assert p.transition.head_latency_s == pytest.approx(timing.values[i, 2])
    unc = share.uncertainty(unit)
    assert unc["transition.head_latency_s"]["identified"] is True
    assert unc["transition.t0_s"]["ci95_low"] <= p.transition.t0_s <= unc["transition.t0_s"][
        "ci95_high"]
    v = validate_against_paper(share)
    assert "torso_latency_s" in set(v["parameter"])


def test_timing_needs_recordings():
    from gazeshare.errors import InputError

    cohort = sample_cohort(1, 1, 20, endpoints_only=True)
    ends, info = check_table(cohort.endpoints, "ends", csv=False)
    share = fit_share(ends, info=info, by="pooled", pad_trials=384, pad_units=8)
    with pytest.raises(InputError, match="needs recordings"):
        fit_timing(share)


def test_trial_arrays_of_a_pooled_fit_name_one_unit():
    """--by pooled: every trial in the unit 'pooled' (was a TypeError: object zeros + str,
    the traceback of 'gazeshare calibrate RECORDINGS --by pooled')."""
    from gazeshare.fitting._timing import _trial_arrays

    cohort = sample_cohort(3, 2, 4, rate_hz=60.0, duration_s=1.0, noise=NoiseModel.off())
    rec, _ = check_table(cohort.recordings, "rec", csv=False)
    tr = _trial_arrays(rec, "pooled", TimingOptions())
    assert set(tr["unit"]) == {"pooled"} and len(tr["unit"]) == 8


@pytest.mark.parametrize("t0_s", [-0.04, 0.0, 1.5])
def test_t0_outside_model_range_is_not_identified(fitted, t0_s):
    # an onset estimate outside [t0_min_s, t0_max_s] (e.g. negative: the eye moved before
    # the segmented onset) keeps the prior and writes no interval, never a low end above
    # its high end
    import dataclasses
    import math

    import numpy as np

    from gazeshare.model import TransitionParams

    _, share, timing = fitted
    t = dataclasses.replace(timing, t0_s=np.full_like(timing.t0_s, t0_s),
                            t0_std=np.full_like(timing.t0_std, 0.01))
    unit = t.ids[0]
    unc = t.uncertainty(unit)["transition.t0_s"]
    assert unc["identified"] is False
    assert all(math.isnan(unc[k]) for k in ("std", "ci95_low", "ci95_high"))
    assert t.transition_params(unit).t0_s == TransitionParams().t0_s
    # inside the range: identified, with an ordered interval around the estimate
    ok = dataclasses.replace(timing, t0_s=np.full_like(timing.t0_s, 0.06),
                             t0_std=np.full_like(timing.t0_std, 0.02))
    u2 = ok.uncertainty(unit)["transition.t0_s"]
    assert u2["identified"] is True
    assert 0.0 <= u2["ci95_low"] <= 0.06 <= u2["ci95_high"]


def test_the_trial_jackknife_is_the_exact_leave_one_trial_out_refit():
    """For a linear model the one-step jackknife of the timing fit's standard errors is the
    exact delete-one-trial jackknife: refit without each trial, spread of the refits."""
    import numpy as np

    from gazeshare.fitting._timing import _jackknife

    rng = np.random.default_rng(3)
    n_trials, rows, p = 9, 30, 3
    x = rng.normal(size=(n_trials, rows, p))
    # a shared error per trial: the samples of a trial are not independent
    y = x @ np.array([1.0, -2.0, 0.5]) + rng.normal(size=(n_trials, 1)) \
        + 0.3 * rng.normal(size=(n_trials, rows))
    beta = np.linalg.lstsq(x.reshape(-1, p), y.reshape(-1), rcond=None)[0]
    r = y - x @ beta
    info_m = np.einsum("mrp,mrq->mpq", x, x)
    score_m = np.einsum("mrp,mr->mp", x, r)
    loo = np.array([np.linalg.lstsq(np.delete(x, m, 0).reshape(-1, p),
                                    np.delete(y, m, 0).reshape(-1), rcond=None)[0]
                    for m in range(n_trials)])
    exact = (n_trials - 1) / n_trials * (loo - beta).T @ (loo - beta)
    np.testing.assert_allclose(_jackknife(info_m.sum(0), info_m, score_m), exact, rtol=1e-9)


def test_a_field_no_trial_moves_or_one_trial_alone_moves_is_not_identified():
    """No information: no standard error (the estimate is wherever it started); one trial
    alone informing it: no jackknife. Neither reads as identified."""
    import numpy as np

    from gazeshare.fitting._timing import N_TIMING, _not_pinned, _timing_std

    m = 4
    info = np.zeros((1, m, N_TIMING, N_TIMING))
    info[0, :, np.arange(N_TIMING), np.arange(N_TIMING)] = 1.0
    info[0, :, 1, 1] = 0.0  # eye_max_deg: no trial reaches the eye's range
    info[0, 1:, 3, 3] = 0.0  # head_duration_base_s: trial 0 alone
    out = {"trial_info": info, "trial_score": np.full((1, m, N_TIMING), 0.1),
           "share_cross": np.zeros((1, N_TIMING, 8))}
    free = np.ones((1, N_TIMING + m), bool)
    std, dof = _timing_std(out, free, np.full((1, 8), np.nan))
    assert np.allclose(dof[0, [0, 2]], m - 1)  # every trial alike: n - 1
    assert np.isnan(std[0, 1]) and np.isposinf(std[0, 3])
    assert np.all(np.isfinite(np.delete(std[0], [1, 3])))
    assert "one trial alone" in _not_pinned(std[0, 3], 0.2)
    assert "do not move it" in _not_pinned(std[0, 1], 45.0)
    one = {k: v[:, :1] if k != "share_cross" else v for k, v in out.items()}
    std, _ = _timing_std(one, np.ones((1, N_TIMING + 1), bool), np.full((1, 8), np.nan))
    assert np.all(np.isposinf(std))  # a unit with one trial used: no jackknife at all


def test_the_report_says_which_shares_the_timing_holds():
    from types import SimpleNamespace

    from gazeshare.fitting._report import _timing_lines

    def chose(*models, fold=False):
        return SimpleNamespace(selection=[SimpleNamespace(selected=m) for m in models],
                               share=SimpleNamespace(fold_torso=fold))

    text = "\n".join(_timing_lines(chose("paper", "eye_range", "eye_range"), ()))
    assert "clustered by trial" in text
    assert "the eye-range model for 2 unit(s), with each trial from its recorded start" in text
    assert "one joint" not in text
    assert "eye-range" not in "\n".join(_timing_lines(chose("paper"), ()))
    assert "timed as one joint" in "\n".join(_timing_lines(chose("paper", fold=True), ()))


_CACHED_TIMING = """
import json, sys
import numpy as np
from gazeshare.data_synthetic import NoiseModel, sample_cohort
from gazeshare.fitting import TimingOptions, check_table, fit_share, fit_timing
from gazeshare.fitting import _compile
from gazeshare.fitting._api import enable_compile_cache

enable_compile_cache(sys.argv[-1])
cohort = sample_cohort(11, 2, 30, rate_hz=60.0, duration_s=2.0,
                       yaw_range_deg=(-150.0, 150.0), noise=NoiseModel().scaled(0.5))
rec, info = check_table(cohort.recordings, "rec", csv=False)
share = fit_share(rec, info=info, by="subject", pooling="none", intervals="wald",
                  goodness=False)
traced = []
export = _compile._export
_compile._export = lambda key, name, *a: traced.append(name) or export(key, name, *a)
t = fit_timing(share, options=TimingOptions(max_trials=16))
print(json.dumps({"traced": traced, "values": t.values.tolist(), "std": t.std.tolist()}))
"""


def test_the_timing_programs_come_from_the_cache_in_a_later_process(tmp_path):
    """The timing fit's programs are kept like the share solver's: a second process
    traces none of them and fits the same values and standard errors."""
    import json
    import os
    import subprocess
    import sys

    import numpy as np

    env = dict(os.environ, GAZESHARE_CACHE_DIR="off")
    env.pop("XLA_FLAGS", None)

    def run():
        out = subprocess.run([sys.executable, "-c", _CACHED_TIMING, str(tmp_path / "c")],
                             env=env, capture_output=True, text=True, timeout=600)
        assert out.returncode == 0, out.stderr[-3000:]
        return json.loads(out.stdout.strip().splitlines()[-1])

    first, second = run(), run()
    assert sorted(first["traced"]) == ["timing_pred_batch", "timing_refine_batch",
                                       "timing_solve_batch"]
    assert second["traced"] == []
    np.testing.assert_array_equal(np.array(first["values"]), np.array(second["values"]))
    np.testing.assert_array_equal(np.array(first["std"], float), np.array(second["std"], float))
