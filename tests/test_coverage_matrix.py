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


def test_variance_degrees_of_freedom_are_those_of_the_residuals_that_inform_it():
    """A parameter informed by five of 40 samples has the degrees of freedom of a
    Welch difference (about 5), not 38: the analytic value, and the spread of its HC2
    variance over simulated noise (var(V) / E(V)^2 = 2 / dof)."""
    from gazeshare.fitting._profile import _satterthwaite_dof

    n = 40
    x = np.r_[np.zeros(35), np.ones(5)]
    j = x[:, None]
    welch = (1 / 35 + 1 / 5) ** 2 / ((1 / 35) ** 2 / 34 + (1 / 5) ** 2 / 4)
    dof = _satterthwaite_dof(j, np.ones(n), np.zeros((1, 1)), np.zeros(n, dtype=int))
    assert dof[0] == pytest.approx(welch, rel=1e-9)
    # a mean alone: n - 1
    assert _satterthwaite_dof(np.ones((n, 1)), np.ones(n), np.zeros((1, 1)))[0] == pytest.approx(n - 1)
    # a ramp (a breakpoint's slope) informed by a few samples, with an offset: Monte Carlo
    rng = np.random.default_rng(3)
    t = rng.uniform(0, 100, n)
    j = np.c_[np.clip((t - 85) / 10, 0, 1), t / 100]
    j = j - j.mean(axis=0)  # the offset is profiled out, as in the fit
    dof = _satterthwaite_dof(j, np.ones(n), np.zeros((2, 2)), np.zeros(n, dtype=int))
    xx = np.c_[j, np.ones(n)]
    a_inv = np.linalg.inv(xx.T @ xx)
    h = np.einsum("ij,jk,ik->i", xx, a_inv, xx)
    g = xx @ a_inv
    eps = rng.standard_normal((20000, n))
    e = eps - (eps @ xx) @ a_inv @ xx.T
    for k in range(2):
        v = (e ** 2 * (g[:, k] ** 2 / (1 - h))).sum(axis=1)
        assert 2 * v.mean() ** 2 / v.var() == pytest.approx(dof[k], rel=0.05)
    assert dof[0] < 12 and dof[1] > 1.5 * dof[0]  # the ramp rests on few samples
    # a clipped outlier (dpsi = 0) informs no variance: one sample fewer
    dpsi = np.ones(n)
    dpsi[0] = 0.0
    assert _satterthwaite_dof(np.ones((n, 1)), dpsi, np.zeros((1, 1)))[0] == pytest.approx(n - 2)
