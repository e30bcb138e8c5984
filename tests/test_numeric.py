"""The numpy isotonic regression and the Python brentq (fitting/_numeric.py) against the
scipy functions they replace: the same fits to rounding, the same roots bit for bit, and
the model check's flexible fits unchanged."""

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


@pytest.mark.parametrize("increasing", [True, False])
def test_isotonic_equals_scipy(increasing):
    for y, w in _cases(1, 400):
        ours = _numeric.isotonic(y, w, increasing)
        ref = isotonic_regression(y, weights=w, increasing=increasing).x
        assert np.max(np.abs(ours - ref)) <= 1e-12 * np.max(np.abs(y)), (y, w)
        d = np.diff(ours)
        assert (d >= 0).all() if increasing else (d <= 0).all()


def test_isotonic_prefixes_are_the_fits_of_the_prefixes():
    for y, w in _cases(2, 100):
        lengths = sorted({0, 1, len(y) // 3, len(y) // 2, len(y)})
        for n, fit in zip(lengths, _numeric.isotonic_prefixes(y, w, lengths)):
            assert len(fit) == n
            if n:
                assert np.array_equal(fit, _numeric.isotonic(y[:n], w[:n]))
                ref = isotonic_regression(y[:n], weights=w[:n]).x
                assert np.max(np.abs(fit - ref)) <= 1e-12 * np.max(np.abs(y[:n]))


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
    """The model check's unimodal fit (prefix and suffix fits from one pass each way)
    against the 13 + 13 separate scipy fits it replaced."""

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
    for _ in range(60):
        n = int(rng.integers(8, 200))
        ax = np.sort(rng.uniform(0.5, 150.0, n))
        share = np.exp(-((ax - rng.uniform(0, 150)) / 40.0) ** 2) + rng.normal(0, 0.1, n)
        w = ax * ax
        for kind in ("down", "up", "peak"):
            ours = _goodness._flexible_fit(ax, share, w, kind)
            ref = old(share, w, kind)
            assert np.max(np.abs(ours - ref)) <= 1e-12 * np.max(np.abs(share))
