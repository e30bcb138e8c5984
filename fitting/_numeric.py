"""Two small numerical routines in plain numpy/Python: weighted isotonic regression and
Brent's root finder.

They replace ``scipy.optimize.isotonic_regression`` (the model check,
:mod:`gazeshare.fitting._goodness`) and ``scipy.optimize.brentq`` (the group
statistics' tau interval, :mod:`gazeshare.fitting._groups`): importing
``scipy.optimize`` took about 0.3 s of a small study's 5 s on the project machine,
for two functions of a few lines. Both give scipy's results (isotonic: to rounding,
~1e-15 relative; brentq: the same iterates, bit for bit), checked in
``tests/test_numeric.py`` against scipy itself.
"""

from __future__ import annotations

import math

import numpy as np


def isotonic_prefixes(y, w, lengths) -> list:
    """Weighted non-decreasing least-squares fits of ``y[:L]`` for every ``L`` in
    ``lengths`` (ascending), in one pass of the pool-adjacent-violators algorithm.

    Left to right, each new point starts a block and is pooled with the blocks before
    it while their mean is not below its own; after ``L`` points the blocks are the
    fit of the first ``L`` (pooling never looks ahead), so one pass gives every
    prefix. Returns one array per length."""
    yl = np.asarray(y, dtype=float).tolist()
    wl = np.asarray(w, dtype=float).tolist()
    sums, weights, counts, means = [], [], [], []
    out = []
    want = list(lengths)
    j = 0
    while j < len(want) and want[j] <= 0:
        out.append(np.empty(0))
        j += 1
    for i, (yi, wi) in enumerate(zip(yl, wl)):
        s, ww, c, m = yi * wi, wi, 1, yi
        while means and means[-1] >= m:
            s += sums.pop()
            ww += weights.pop()
            c += counts.pop()
            means.pop()
            m = s / ww
        sums.append(s)
        weights.append(ww)
        counts.append(c)
        means.append(m)
        while j < len(want) and want[j] == i + 1:
            out.append(np.repeat(np.array(means), counts))
            j += 1
    return out


def isotonic(y, w, increasing=True) -> np.ndarray:
    """Weighted isotonic least-squares fit of ``y`` (``w`` > 0), non-decreasing or, with
    ``increasing=False``, non-increasing (the fit of the reversed sequence, reversed:
    as ``scipy.optimize.isotonic_regression`` does)."""
    y = np.asarray(y, dtype=float)
    if len(y) == 0:
        return y
    w = np.asarray(w, dtype=float)
    if increasing:
        return isotonic_prefixes(y, w, [len(y)])[0]
    return isotonic_prefixes(y[::-1], w[::-1], [len(y)])[0][::-1]


def brentq(f, a, b, xtol=2e-12, rtol=4 * np.finfo(float).eps, maxiter=100) -> float:
    """A root of ``f`` in ``[a, b]`` (``f(a)``, ``f(b)`` of opposite signs) by Brent's
    method: the iteration of ``scipy.optimize.brentq`` (scipy's ``brentq.c``), step for
    step, so the root is the same to the last bit. Raises ValueError where the signs do
    not differ and RuntimeError where ``maxiter`` iterations do not converge."""
    xpre, xcur = float(a), float(b)
    xblk = fblk = spre = scur = 0.0
    fpre, fcur = float(f(xpre)), float(f(xcur))
    if fpre == 0:
        return xpre
    if fcur == 0:
        return xcur
    if math.copysign(1.0, fpre) == math.copysign(1.0, fcur):
        raise ValueError("f(a) and f(b) must have different signs")
    for _ in range(maxiter):
        if fpre != 0 and fcur != 0 and math.copysign(1.0, fpre) != math.copysign(1.0, fcur):
            xblk, fblk = xpre, fpre
            spre = scur = xcur - xpre
        if abs(fblk) < abs(fcur):
            xpre, xcur, xblk = xcur, xblk, xcur
            fpre, fcur, fblk = fcur, fblk, fcur
        delta = (xtol + rtol * abs(xcur)) / 2
        sbis = (xblk - xcur) / 2
        if fcur == 0 or abs(sbis) < delta:
            return xcur
        if abs(spre) > delta and abs(fcur) < abs(fpre):
            if xpre == xblk:  # interpolate
                stry = -fcur * (xcur - xpre) / (fcur - fpre)
            else:  # extrapolate
                dpre = (fpre - fcur) / (xpre - xcur)
                dblk = (fblk - fcur) / (xblk - xcur)
                stry = -fcur * (fblk * dblk - fpre * dpre) / (dblk * dpre * (fblk - fpre))
            if 2 * abs(stry) < min(abs(spre), 3 * abs(sbis) - delta):  # good short step
                spre, scur = scur, stry
            else:  # bisect
                spre = scur = sbis
        else:  # bisect
            spre = scur = sbis
        xpre, fpre = xcur, fcur
        if abs(scur) > delta:
            xcur += scur
        else:
            xcur += delta if sbis > 0 else -delta
        fcur = float(f(xcur))
    raise RuntimeError(f"brentq: no convergence in {maxiter} iterations")
