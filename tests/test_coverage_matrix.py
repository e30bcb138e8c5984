"""A small coverage matrix: 95% intervals cover the truth in the designs where simpler
intervals were measured to undercover (benchmarks/bench_coverage.py runs the full one).

Synthetic cohorts with the realistic noise model (offsets, drift, outliers, lost eye
samples), fitted as ``gazeshare calibrate --by subject`` does. Each cell pools the intervals
of every identified parameter; the bounds are binomial (about 4 standard errors at 0.95).
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from gazeshare.data_synthetic import NoiseModel, sample_cohort
from gazeshare.fitting import check_table, fit_share

CELLS = {
    # few trials: Wald intervals read c1 0.83, alpha 0.84 here (held b1/b2 bias alpha, c1)
    "40 trials": dict(trials=40, yaw=180.0, noise=None, eye_head=False),
    # noisy kinks: Wald 0.88-0.91 for b1, b2, c1, c2
    "3 deg noise": dict(trials=200, yaw=180.0, noise=3.0, eye_head=False),
    # b4 out of reach: holding it at the paper's value read b3 0.63 (now flagged or widened)
    "yaw +-60": dict(trials=100, yaw=60.0, noise=None, eye_head=False),
}
N_COHORTS = 3  # x 8 subjects


def _cohort(cell, c):
    noise = NoiseModel()
    if cell["noise"] is not None:
        noise = dataclasses.replace(noise, endpoint_eye_sd_deg=cell["noise"],
                                    endpoint_mocap_sd_deg=cell["noise"])
    co = sample_cohort(7000 + c, 8, cell["trials"], endpoints_only=True,
                       yaw_range_deg=(-cell["yaw"], cell["yaw"]), noise=noise)
    df = co.endpoints.copy()
    df["subject"] = [f"c{c}-{s}" for s in df["subject"].astype(str)]
    truth = {f"c{c}-{s}": co.truth[s].share for s in co.truth}
    return df, truth


@pytest.mark.parametrize("name", list(CELLS))
def test_intervals_cover_in_hard_designs(name):
    import pandas as pd

    cell = CELLS[name]
    parts = [_cohort(cell, c) for c in range(N_COHORTS)]
    df = pd.concat([p[0] for p in parts], ignore_index=True)
    truth = {k: v for p in parts for k, v in p[1].items()}
    clean, info = check_table(df, name, csv=False)
    r = fit_share(clean, info=info, by="subject", pooling="none", pad_trials=224, pad_units=8)
    tm = np.array([[*truth[u].yaw_breakpoints_deg, *truth[u].pitch_breakpoints_deg,
                    truth[u].alpha, truth[u].beta] for u in r.ids])
    ident = r.identified
    assert ident.sum() >= 100, f"{name}: only {ident.sum()} identified parameters"
    hit = ((tm >= r.ci_low) & (tm <= r.ci_high))[ident]
    n = hit.size
    sd = math.sqrt(0.95 * 0.05 / n)
    cov = hit.mean()
    assert 0.95 - 4 * sd <= cov <= 0.995, f"{name}: coverage {cov:.3f} over {n} intervals"
    # Every interval contains its estimate, and an unidentified parameter has none.
    inside = (r.ci_low <= r.theta + 1e-9) & (r.theta <= r.ci_high + 1e-9)
    assert inside[ident].all()
    assert np.isnan(r.ci_low[~ident]).all()
    # A parameter flagged because its value rests on a held one names it.
    for i, k in zip(*np.nonzero(r.free & ~ident)):
        assert r.reasons[i, k], (r.ids[i], k)
    if name == "yaw +-60":
        # where the data reject holding at the paper's values, what stays held (b4, no
        # trial beyond 60 deg) is still read from the data and the cohort, not left at 130
        rejected = [i for i in range(len(r.ids))
                    if any("rejected by the data" in str(x) for x in r.reasons[i])]
        assert any(r.held_posterior[i].any() for i in rejected)


def test_profile_in_blocks_equals_one_solve(monkeypatch):
    """A large cohort is profiled in blocks of units (memory), and its held values' posteriors
    too; the held values and the intervals are the same."""
    from gazeshare.fitting import _profile

    df, _ = _cohort(CELLS["40 trials"], 0)
    clean, info = check_table(df, "blocks", csv=False)
    one = fit_share(clean, info=info, by="subject", pooling="none", pad_trials=224, pad_units=8)
    monkeypatch.setattr(_profile, "MAX_ROWS", 60)  # a few units per block
    many = fit_share(clean, info=info, by="subject", pooling="none", pad_trials=224,
                     pad_units=8)
    assert np.isfinite(one.ci_low).sum() >= 30
    assert one.held_posterior.sum() >= 2  # some units hold a parameter at its posterior mean
    np.testing.assert_allclose(many.theta, one.theta, rtol=0, atol=1e-9, equal_nan=True)
    np.testing.assert_allclose(many.ci_low, one.ci_low, rtol=0, atol=1e-9, equal_nan=True)
    np.testing.assert_allclose(many.ci_high, one.ci_high, rtol=0, atol=1e-9, equal_nan=True)


def test_variance_degrees_of_freedom_are_those_of_the_noise_sigmas_behind_it():
    """A model-based variance rests on the channels' noise sigmas, each a MAD of that
    channel's residuals (worth 0.37 n degrees of freedom): one channel of 40 trials gives
    about 15; two channels informing a parameter equally give twice that; a parameter that
    one channel informs almost alone has that channel's; the interval's quantile follows."""
    from gazeshare.fitting._profile import MAD_EFFICIENCY, _scale_dof
    from gazeshare.fitting._uncertainty import critical_value as _critical_value

    rng = np.random.default_rng(3)
    n = 40
    j1 = rng.standard_normal((n, 1))
    ch = np.zeros(n, dtype=int)
    v = np.linalg.inv(j1.T @ j1)
    assert _scale_dof(j1, ch, v)[0] == pytest.approx(MAD_EFFICIENCY * n)
    j2 = np.r_[j1, j1]  # the same information from a second channel
    ch2 = np.r_[ch, ch + 1]
    v2 = np.linalg.inv(j2.T @ j2)
    assert _scale_dof(j2, ch2, v2)[0] == pytest.approx(2 * MAD_EFFICIENCY * n)
    # a parameter informed by channel 0 (40 samples), another by channel 1 (300 samples)
    a = np.zeros((340, 2))
    a[:40, 0] = rng.standard_normal(40)
    a[40:, 1] = rng.standard_normal(300)
    chs = np.r_[np.zeros(40, int), np.ones(300, int)]
    dof = _scale_dof(a, chs, np.linalg.inv(a.T @ a))
    np.testing.assert_allclose(dof, [MAD_EFFICIENCY * 40, MAD_EFFICIENCY * 300])
    crit = _critical_value(np.array([[dof[0], dof[1], np.nan]]))
    assert crit[0, 0] > 2.1 and 1.96 < crit[0, 1] < 1.99 and crit[0, 2] == pytest.approx(1.959964)
