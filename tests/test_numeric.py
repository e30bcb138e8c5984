"""The numpy isotonic regression and the Python brentq (fitting/_numeric.py) against the
scipy functions they replace: the same fits to rounding, the same roots bit for bit; and
the model check's stacked steps (fitting/_goodness.py) against the one-series scipy and
numpy functions."""

import numpy as np
import pytest
from scipy.optimize import brentq as scipy_brentq
from scipy.optimize import isotonic_regression

from gazeshare.fitting import _goodness, _numeric


def _cases(seed, count):
    rng = np.random.default_rng(seed)
    for _ in range(count):
        n = int(rng.integers(1, 160))
        y = rng.normal(size=n) * rng.choice([1e-3, 1.0, 100.0])
        y = y + rng.choice([0.0, 3.0]) * np.linspace(0.0, 1.0, n)
        if rng.random() < 0.3:
            y = np.round(y, 1)  # ties
        w = rng.uniform(0.01, 100.0, size=n) ** rng.choice([1, 2])
        yield y, w


def _stack(cases):
    """The cases as one zero-padded stack (rows, width) and their lengths."""
    cases = list(cases)
    n = np.array([len(y) for y, _ in cases])
    y, w = np.zeros((len(n), n.max())), np.ones((len(n), n.max()))
    for r, (yr, wr) in enumerate(cases):
        y[r, :n[r]], w[r, :n[r]] = yr, wr
    return y, w, n


def test_isotonic_history_gives_scipys_fit_of_every_prefix():
    y, w, n = _stack(_cases(1, 400))
    history = _numeric.isotonic_history(y, w, n)
    rng = np.random.default_rng(2)
    for lengths in (n, rng.integers(0, n + 1), n // 3):
        fits = _numeric.prefix_fit(history, lengths)
        for r, length in enumerate(lengths):
            assert not fits[r, length:].any()
            if length:
                ref = isotonic_regression(y[r, :length], weights=w[r, :length]).x
                assert np.max(np.abs(fits[r, :length] - ref)) <= 1e-12 * np.max(
                    np.abs(y[r, :length]))
                sse = np.sum(w[r, :length] * (y[r, :length] - fits[r, :length]) ** 2)
                scale = np.sum(w[r, :length] * y[r, :length] ** 2)  # rounding's floor
                assert history.sse[r, length - 1] == pytest.approx(sse, rel=1e-10,
                                                                  abs=1e-20 * scale)
    # a row's fit does not depend on the rows stacked with it
    alone = _numeric.prefix_fit(_numeric.isotonic_history(y[7:8], w[7:8], n[7:8]), n[7:8])
    assert np.array_equal(alone[0, :n[7]], _numeric.prefix_fit(history, n)[7, :n[7]])


def test_brentq_is_scipys_iteration():
    rng = np.random.default_rng(3)
    checked = 0
    for _ in range(400):
        c = rng.normal(size=4)

        def f(x, c=c):
            return c[0] + c[1] * x + c[2] * x ** 3 + np.expm1(c[3] * x)

        if np.sign(f(-10.0)) == np.sign(f(10.0)):
            continue
        xtol = 10 ** rng.uniform(-15, -2)
        rtol = max(10 ** rng.uniform(-15, -8), 4 * np.finfo(float).eps)
        assert _numeric.brentq(f, -10.0, 10.0, xtol=xtol, rtol=rtol) == \
            scipy_brentq(f, -10.0, 10.0, xtol=xtol, rtol=rtol)
        checked += 1
    assert checked > 100
    with pytest.raises(ValueError):
        _numeric.brentq(lambda x: x * x + 1.0, -1.0, 1.0)
    assert _numeric.brentq(lambda x: x - 0.25, 0.25, 1.0) == 0.25


def test_flexible_fits_equal_the_scipy_ones():
    """The model check's flexible fits, a stack of series of every kind and length at
    once (prefix and suffix fits from one pass each way), against separate scipy fits:
    one per curve, 13 + 13 per unimodal one."""

    def old(share, w, kind):
        def iso(y, ww, inc):
            return y if len(y) == 0 else isotonic_regression(y, weights=ww, increasing=inc).x

        if kind != "peak":
            return iso(share, w, kind == "up")
        best, best_sse = None, np.inf
        for j in np.unique(np.linspace(0, len(share), _goodness._N_SPLITS + 1).astype(int)):
            fit = np.concatenate([iso(share[:j], w[:j], True), iso(share[j:], w[j:], False)])
            sse = float(np.sum(w * (share - fit) ** 2))
            if sse < best_sse:
                best, best_sse = fit, sse
        return best

    rng = np.random.default_rng(4)
    cases, kinds = [], []
    for _ in range(60):
        n = int(rng.integers(4, 200))
        ax = np.sort(rng.uniform(0.5, 150.0, n))
        share = np.exp(-((ax - rng.uniform(0, 150)) / 40.0) ** 2) + rng.normal(0, 0.1, n)
        if rng.random() < 0.2:
            share = np.round(share, 1)  # ties, and equal splits
        for kind in range(len(_goodness._KINDS)):
            cases.append((share, ax * ax))
            kinds.append(kind)
    share, w, n = _stack(cases)
    ours = _goodness._flexible_fits(share, w, n, np.array(kinds))
    for r, kind in enumerate(kinds):
        ref = old(share[r, :n[r]], w[r, :n[r]], _goodness._KINDS[kind])
        assert np.max(np.abs(ours[r, :n[r]] - ref)) <= 1e-12 * np.max(np.abs(share[r]))


def test_the_model_checks_stacked_steps_are_numpys():
    """Held-out predictions: np.interp, bit for bit (ties in |A| included); the start
    term: np.linalg.lstsq (one column, two, two that are dependent); the scale: 1.4826
    MAD of the finite values."""
    rng = np.random.default_rng(5)
    rows, width = 50, 40
    xp = np.sort(np.round(rng.uniform(0.5, 20.0, (rows, width)), 0), axis=1)
    fp = rng.normal(size=(rows, width))
    x = np.sort(np.round(rng.uniform(0.0, 21.0, (rows, width)), 0), axis=1)
    nxp = rng.integers(1, width + 1, rows)
    j = np.array([np.searchsorted(xp[r, :nxp[r]], x[r], side="right") - 1 for r in range(rows)])
    ours = _goodness._interp(x, xp, fp, nxp, j)
    for r in range(rows):
        assert np.array_equal(ours[r], np.interp(x[r], xp[r, :nxp[r]], fp[r, :nxp[r]]))

    nt = rng.integers(4, width + 1, rows)
    starts = rng.normal(0, 5, (rows, width, 2))
    starts[:10, :, 1] = 0.0  # one column
    starts[10:20, :, 1] = -2.0 * starts[10:20, :, 0]  # two, dependent
    resid = rng.normal(size=(rows, width)) + 0.3 * starts[..., 0]
    coef = _goodness._start_coefs(starts, resid, nt)
    for r in range(rows):
        k = 1 if r < 10 else 2
        xc = starts[r, :nt[r], :k] - starts[r, :nt[r], :k].mean(axis=0)
        rc = resid[r, :nt[r]] - resid[r, :nt[r]].mean()
        ref = np.linalg.lstsq(xc, rc, rcond=None)[0]
        assert np.allclose(coef[r, :k], ref, rtol=1e-10, atol=1e-12), r

    values = rng.normal(size=(rows, width))
    values[0, 3] = np.nan
    values[1, :] = np.inf
    valid = np.arange(width) < nt[:, None]
    scales = _goodness.robust_scales(values, valid)
    for r in range(rows):
        v = values[r, :nt[r]]
        v = v[np.isfinite(v)]
        want = 1.4826 * np.median(np.abs(v - np.median(v))) if len(v) else np.nan
        assert np.array_equal(scales[r], want, equal_nan=True)
