"""Two small numerical routines in plain numpy/Python: weighted isotonic regression (one
lock-step pass over a stack of series) and Brent's root finder.

They replace ``scipy.optimize.isotonic_regression`` (the model check,
:mod:`gazeshare.fitting._goodness`) and ``scipy.optimize.brentq`` (the group
statistics' tau interval, :mod:`gazeshare.fitting._groups`): importing
``scipy.optimize`` took about 0.3 s of a small study's 5 s on the project machine,
for two functions of a few lines; and scipy fits one series a call, where the model
check wants the fits of every prefix of thousands of series (one pass here). Both give
scipy's results (isotonic: to rounding, ~1e-15 relative; brentq: the same iterates, bit
for bit), checked in ``tests/test_numeric.py`` against scipy itself.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np


_FEW_ROWS = 16  # rows left pooling at which a Python loop is cheaper than numpy calls


class IsotonicHistory(NamedTuple):
    """What one lock-step pass of pool-adjacent-violators leaves per row and step ``i``:
    the block that step ``i`` closes (the new point pooled with the blocks before it)."""

    level: np.ndarray  # (S, N) its place on the stack of blocks (0: the first block)
    mean: np.ndarray  # (S, N) its mean: the fit of its points while it lasts
    sse: np.ndarray  # (S, N) weighted squared residuals of the fit of the first i + 1 points


def isotonic_history(y, w, n) -> IsotonicHistory:
    """The pool-adjacent-violators pass over the first ``n[s]`` points of every row of
    ``y``, ``w`` (S, N; ``w`` > 0 there), all rows in lock step: the non-decreasing
    weighted least-squares fit of every prefix at once (:func:`prefix_fit`).

    Left to right, each new point starts a block and is pooled with the blocks before it
    while their mean is not below its own; after ``L`` points the blocks are the fit of
    the first ``L`` (pooling never looks ahead). Every row does the arithmetic of the
    one-series algorithm in the same order, so its fit does not depend on the rows beside
    it. The prefix ``sse`` is summed block by block from non-negative terms (a merge adds
    ``w_a w_b / (w_a + w_b) (m_a - m_b)^2``): accurate to rounding, not bit for bit the
    sum over the points."""
    n_rows, width = np.shape(y)
    read = np.arange(width) < np.asarray(n)[:, None]
    # one row of these per step (contiguous); a row's padding is pooled harmlessly
    y_steps = np.where(read, y, 0.0).T.copy()
    w_steps = np.where(read, w, 1.0).T.copy()
    # the blocks of all rows, flat: row r's stack from base[r] up, below it a floor slot
    # (mean NaN: never pooled; squared residuals 0)
    sums, weights, means, sses, cums = (np.zeros(n_rows * (width + 1)) for _ in range(5))
    base = np.arange(n_rows) * (width + 1) + 1
    means[base - 1] = np.nan
    below = base - 1  # each row's top block
    level, mean, sse = (np.empty((width, n_rows), dtype=d) for d in (np.intp, float, float))
    with np.errstate(over="ignore", invalid="ignore"):  # absurd values: an SSE of inf
        for i in range(width):
            m, ww = y_steps[i].copy(), w_steps[i].copy()
            s, e = m * ww, np.zeros(n_rows)
            pool = np.flatnonzero(means[below] >= m)
            while pool.size > _FEW_ROWS:
                b = below[pool]
                wb, wp = weights[b], ww[pool]
                e[pool] += _merged_sse(sses[b], wb, wp, means[b], m[pool])
                s[pool] += sums[b]
                ww[pool] = wp + wb
                m[pool] = s[pool] / ww[pool]
                below[pool] = b - 1
                pool = pool[means[b - 1] >= m[pool]]
            for r in pool.tolist():  # the last few rows pool one at a time: the same sums
                below[r], s[r], ww[r], m[r], e[r] = _pool_row(
                    int(below[r]), s[r], ww[r], m[r], e[r], sums, weights, means, sses)
            below += 1
            # cums: the blocks' squared residuals summed up the stack
            total = e + cums[below - 1]
            for stack, value in ((sums, s), (weights, ww), (means, m), (sses, e), (cums, total)):
                stack[below] = value
            level[i], mean[i], sse[i] = below - base, m, total
    return IsotonicHistory(level.T, mean.T, sse.T)


def _merged_sse(sse_b, w_b, w, m_b, m):
    """The squared residuals a merge adds: block ``b``'s own and ``w_b w / (w_b + w)
    (m_b - m)^2`` (arrays or numbers)."""
    return sse_b + w_b * w / (w_b + w) * (m_b - m) ** 2


def _pool_row(b, s, w, m, e, sums, weights, means, sses) -> tuple:
    """One row's pooling of the points taken so far (sum ``s``, weight ``w``, mean ``m``,
    squared residuals ``e``) with block ``b`` and those below it while their mean is not
    below the pooled one: (the block below, s, w, m, e)."""
    while True:
        wb = weights[b]
        e += _merged_sse(sses[b], wb, w, means[b], m)
        s += sums[b]
        w = w + wb
        m = s / w
        b -= 1
        if not means[b] >= m:
            return b, s, w, m, e


def prefix_fit(history, lengths) -> np.ndarray:
    """(S, N) per row the fit of its first ``lengths[s]`` points from
    :func:`isotonic_history` (zeros after them; ``lengths`` at most the ``n`` passed).

    After ``L`` points, the block holding point ``p`` is the one that the last step in
    ``p ... L - 1`` with the lowest stack level closed: a block lasts until a later step
    pools down to its level."""
    n_rows, width = history.level.shape
    pos = np.arange(width)
    inside = pos < np.asarray(lengths)[:, None]
    # the lowest level first, of equals the latest step: one key, minimised right to left
    key = np.where(inside, history.level * (width + 1) + (width - pos), np.iinfo(np.intp).max)
    key = np.minimum.accumulate(key[:, ::-1], axis=1)[:, ::-1]
    step = width - np.where(inside, key, 0) % (width + 1)
    return np.where(inside, np.take_along_axis(history.mean, np.minimum(step, width - 1), 1), 0.0)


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
