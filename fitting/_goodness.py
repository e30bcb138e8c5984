"""A verdict on the model itself: does the paper's share model describe this unit's data?

For every unit and measured channel the residuals of the fitted exact model are
compared with those of a flexible alternative that assumes only what every
plausible eye-head-torso split shares: each joint's *share* of the target
angle is a monotone or single-peaked function of ``|angle|`` (the eye's share
falls, the root's rises, the head's and torso's may rise and then fall). The
flexible fit is a weighted isotonic (or unimodal: best single peak over a grid)
regression of ``angle_c / A`` on ``|A|`` with weights ``A^2``, i.e. least squares
in degrees (pool-adjacent-violators, :mod:`gazeshare.fitting._numeric`). The robust scale (1.4826
MAD) of its two-fold cross-validated residuals estimates the measurement noise
without the paper's breakpoints.

Every checked (unit, channel) series of a calibration is fitted at once: the series are
stacked (each sorted by ``|A|``, padded at its end) and each step (one pool-adjacent-
violators pass over every series and its reverse, the choice of the peak, the start
term, the held-out predictions, the scales) runs over the whole stack, in chunks of
similar length. A series' verdict does not depend on the series beside it: its row gets
the arithmetic of the one-series algorithm, in the same order (the start term's least
squares: ``np.linalg.lstsq``'s solution to rounding).

The unit is *inadequate* when, in some channel with at least
:data:`MIN_SAMPLES` samples, the model's robust residual scale exceeds the
flexible one by more than the noise of the comparison allows:
``model / flexible > 1 + RATIO_MARGIN + RATIO_PER_ROOT_N / sqrt(n)`` and the
excess ``sqrt(model^2 - flexible^2)`` is at least :data:`MIN_EXCESS_DEG`. The
thresholds were set on synthetic cohorts drawn from the model (false
"inadequate" rate measured in ``benchmarks/bench_coverage.py``).
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from ._numeric import IsotonicHistory, isotonic_history, prefix_fit
from gazeshare.model import CHANNELS

MIN_SAMPLES = 8
RATIO_MARGIN = 0.15
RATIO_PER_ROOT_N = 1.5
MIN_EXCESS_DEG = 0.5
_N_SPLITS = 12
_FLOOR_DEG = 0.05  # scales below this (a channel that is exactly zero) are not compared
_EYE = tuple(k for k, c in enumerate(CHANNELS) if c.startswith("eye_"))
_MONOTONE_UP = tuple(k for k, c in enumerate(CHANNELS) if c.startswith("root_"))  # only grows
_YAW = tuple(k for k, c in enumerate(CHANNELS) if c.endswith("_yaw_deg"))
_ROOT = CHANNELS.index("root_yaw_deg")
_KINDS = ("down", "up", "peak")
_KIND = np.array([0 if c in _EYE else 1 if c in _MONOTONE_UP else 2
                  for c in range(len(CHANNELS))])
_CHUNK_VALUES = 1 << 17  # trials in one chunk (more: slower, the stacks outgrow the caches)


class CheckedSeries(NamedTuple):
    """The checked (unit, channel) series of a model check, one per row, each sorted by
    ``|target|`` (stable) with its ``n`` valid trials first and padding after them."""

    unit: np.ndarray  # (S,) unit index
    channel: np.ndarray  # (S,) channel index
    n: np.ndarray  # (S,) valid trials
    angle: np.ndarray  # (S, N) the target angle A (deg); padding 1
    y: np.ndarray  # (S, N) the measured channel plus its offset (deg); padding 0
    starts: np.ndarray | None  # (S, N, 2) the starts that vary, first columns; padding 0
    n_starts: np.ndarray  # (S,) columns of ``starts`` the flexible curve uses (0, 1, 2)
    model_scale: np.ndarray  # (S,) robust scale of the model's residuals (deg)


def robust_scales(r, valid) -> np.ndarray:
    """Per row the robust scale (1.4826 MAD) of the finite ``r`` where ``valid``; NaN where
    none. Medians by sorting (the middle value, or the mean of the two middle ones: what
    ``np.median`` returns)."""

    def medians(v, ok):
        m = ok.sum(axis=1)
        v = np.sort(np.where(ok, v, np.inf), axis=1)
        lo = np.take_along_axis(v, np.maximum(m - 1, 0)[:, None] // 2, axis=1)[:, 0]
        hi = np.take_along_axis(v, np.minimum(m // 2, v.shape[1] - 1)[:, None], axis=1)[:, 0]
        with np.errstate(invalid="ignore", over="ignore"):
            mid = np.where(m % 2 == 1, lo, (lo + hi) / 2)
        return np.where(m > 0, mid, np.nan)

    if not np.shape(r)[1]:  # no samples at all
        return np.full(np.shape(r)[0], np.nan)
    with np.errstate(invalid="ignore"):
        ok = valid & np.isfinite(r)
        dev = np.abs(r - medians(r, ok)[:, None])
    return 1.4826 * medians(dev, ok)


def _splits(nt) -> np.ndarray:
    """(R, 13) the split points of the unimodal fit of ``nt`` points: the rising part's
    lengths (repeats where ``nt`` is small: a repeated split is the same fit)."""
    return np.linspace(0, nt, _N_SPLITS + 1, axis=1).astype(int)


def _flexible_fits(share, w, nt, kind) -> np.ndarray:
    """(R, N) per row the weighted isotonic / unimodal fit of ``share[:nt]`` (sorted by
    ``|A|``) of its ``kind`` (index into :data:`_KINDS`): non-increasing (``"down"``),
    non-decreasing (``"up"``) or the best (least weighted squares, the first of equals)
    of rising-then-falling fits split at :func:`_splits` (``"peak"``). Every split's
    rising part is a prefix fit and its falling part the prefix fit of the reversed
    series: one pass over the rows and their reverses."""
    pos = np.arange(share.shape[1])
    down, up = kind == _KINDS.index("down"), kind == _KINDS.index("up")
    # a down curve is all falling (split at 0), an up curve all rising (split at nt)
    splits = np.where(down[:, None], 0, np.where(up[:, None], nt[:, None], _splits(nt)))
    # position p of a row is position nt - 1 - p of its reverse (padding stays put)
    rev = np.where(pos < nt[:, None], nt[:, None] - 1 - pos, pos)
    history = isotonic_history(
        np.concatenate([share, np.take_along_axis(share, rev, axis=1)]),
        np.concatenate([w, np.take_along_axis(w, rev, axis=1)]),
        np.concatenate([np.where(down, 0, nt), np.where(up, 0, nt)]))
    best = _best_splits(history, rev, share, w, nt, splits)
    return _split_fits(history, rev, nt, np.arange(len(nt)), best)


def _split_fits(history, rev, nt, rows, split) -> np.ndarray:
    """(len(rows), N) the fits of rows ``rows`` that rise up to ``split`` and fall after
    it, from the :func:`isotonic_history` of the rows (first) and their reverses."""
    def of(h):
        return IsotonicHistory(*(v[h] for v in history))

    pos = np.arange(rev.shape[1])
    rising = prefix_fit(of(rows), split)
    falling = prefix_fit(of(rows + len(nt)), nt[rows] - split)
    return np.where(pos < split[:, None], rising, np.take_along_axis(falling, rev[rows], 1))


def _best_splits(history, rev, share, w, nt, splits) -> np.ndarray:
    """(R,) per row the split (of ``splits`` (R, K)) whose fit has the least weighted
    squared residuals, the first of equals. The pass's prefix sums decide, to rounding;
    where two splits come within rounding of each other, their sums over the points
    (as the fit alone would sum them) do."""
    n_rows, width = share.shape
    r = np.arange(n_rows)[:, None]

    def prefix_sse(rows, length):
        return np.where(length > 0, history.sse[rows, np.maximum(length - 1, 0)], 0.0)

    approx = prefix_sse(r, splits) + prefix_sse(r + n_rows, nt[:, None] - splits)
    first = np.argmin(approx, axis=1)
    best = splits[r[:, 0], first]
    low = approx[r[:, 0], first]
    scale = np.sum(np.where(np.arange(width) < nt[:, None], w * share * share, 0.0), axis=1)
    near = approx <= (low + 1e-8 * low + 1e-20 * scale)[:, None]
    close = np.any(near & (splits != best[:, None]), axis=1)
    close |= ~np.all(np.isfinite(approx), axis=1)
    rows = np.flatnonzero(close)
    if rows.size:
        k = splits.shape[1]
        many = np.repeat(rows, k)
        fits = _split_fits(history, rev, nt, many, splits[rows].ravel())
        terms = w[many] * (share[many] - fits) ** 2
        sse = np.empty(len(many))
        for length in np.unique(nt[many]):  # summed over each series' own length, as alone
            at = nt[many] == length
            sse[at] = np.sum(terms[at, :length], axis=-1)
        sse = np.where(np.isnan(sse), np.inf, sse).reshape(len(rows), k)
        best[rows] = splits[rows, np.argmin(sse, axis=1)]
    return best


def _start_coefs(x, r, nt) -> np.ndarray:
    """(R, 2) per row the least-squares coefficients of ``r[:nt]`` on the centred columns
    of ``x[:nt]`` (R, N, 2; an unused column zero), both centred: as ``np.linalg.lstsq``.
    Gram-Schmidt for the (at most) two columns; a row whose columns are nearly dependent
    is solved by lstsq itself (its minimum-norm solution)."""
    valid = np.arange(x.shape[1]) < nt[:, None]
    xc = np.where(valid[..., None], x - x.sum(axis=1, where=valid[..., None],
                                              keepdims=True) / nt[:, None, None], 0.0)
    rc = np.where(valid, r - r.sum(axis=1, where=valid, keepdims=True) / nt[:, None], 0.0)
    with np.errstate(invalid="ignore", divide="ignore"):
        r11 = np.sqrt(np.sum(xc[..., 0] ** 2, axis=1))
        q1 = xc[..., 0] / r11[:, None]
        r12 = np.sum(q1 * xc[..., 1], axis=1)
        v = xc[..., 1] - r12[:, None] * q1
        r22 = np.sqrt(np.sum(v * v, axis=1))
        z1 = np.sum(q1 * rc, axis=1)
        z2 = np.sum(v / r22[:, None] * (rc - z1[:, None] * q1), axis=1)
        two = np.any(x[..., 1] != 0, axis=1)
        c1 = np.where(two, z2 / r22, 0.0)
        c0 = (z1 - r12 * c1) / r11
        # singular values of R = [[r11, r12], [0, r22]]; lstsq drops those below
        # eps * max(rows, columns) * the largest
        frob = r11 ** 2 + r12 ** 2 + r22 ** 2
        det = np.abs(r11 * r22)
        s_max = np.sqrt((frob + np.sqrt(np.maximum(frob ** 2 - 4 * det ** 2, 0.0))) / 2)
        s_min = np.where(two, det / s_max, r11)
    coef = np.stack([c0, c1], axis=1)
    near = ~(s_min > 1e3 * np.finfo(float).eps * np.maximum(nt, 2) * s_max) | \
        ~np.all(np.isfinite(coef), axis=1)
    for i in np.flatnonzero(near):
        k = 2 if two[i] else 1
        coef[i, :k] = np.linalg.lstsq(xc[i, :nt[i], :k], rc[i, :nt[i]], rcond=None)[0]
    return coef


def _start_term(x, coef) -> np.ndarray:
    """(R, N) the linear start term ``x @ coef`` per row."""
    return x[..., 0] * coef[:, :1] + x[..., 1] * coef[:, 1:]


def _interp(x, xp, fp, nxp, j) -> np.ndarray:
    """Per row ``np.interp(x, xp[:nxp], fp[:nxp])``, its arithmetic step for step, given
    ``j`` (R, M): the index of the last ``xp`` at or below each ``x`` (-1: none)."""
    last = (nxp - 1)[:, None]
    lo = np.clip(j, 0, last)
    hi = np.minimum(lo + 1, last)
    xl, xr = np.take_along_axis(xp, lo, axis=1), np.take_along_axis(xp, hi, axis=1)
    fl, fr = np.take_along_axis(fp, lo, axis=1), np.take_along_axis(fp, hi, axis=1)
    with np.errstate(all="ignore"):
        slope = (fr - fl) / (xr - xl)
        y = slope * (x - xl) + fl
        other = slope * (x - xr) + fr  # numpy's retry where one direction gives NaN
    y = np.where(np.isnan(y), np.where(np.isnan(other) & (fl == fr), fl, other), y)
    y = np.where(xl == x, fl, y)
    return np.where(j < 0, fp[:, :1], np.where(j >= last, np.take_along_axis(fp, last, 1), y))


def _fold_residuals(kind, train, test, j) -> np.ndarray:
    """(R, M) held-out residuals (deg) of one fold: the flexible curve fitted to ``train``
    predicts ``test`` (each ``(angle, y, starts or None, n)``; ``j``: see :func:`_interp`).
    With starts, the curve and the linear start term are fitted alternately (3 rounds)."""
    a, y, x, nt = train
    a_test, y_test, x_test, _ = test
    w = a * a
    fit = _flexible_fits(y / a, w, nt, kind)
    if x is not None:
        for _ in range(2):
            coef = _start_coefs(x, y - fit * a, nt)
            fit = _flexible_fits((y - _start_term(x, coef)) / a, w, nt, kind)
        coef = _start_coefs(x, y - fit * a, nt)
        y_test = y_test - _start_term(x_test, coef)
    pred = _interp(np.abs(a_test), np.abs(a), fit, nt, j)
    return (y_test / a_test - pred) * a_test


def _cv_residuals(series, rows, with_starts) -> np.ndarray:
    """(R, N) the two-fold cross-validated residuals of the flexible curve of ``series``
    rows ``rows``: sorted by ``|A|``, the trials alternate between the two
    halves (each spans the whole range) and each half is predicted from the fit to the
    other (linear interpolation in ``|A|``). Cross-validation keeps the flexible curve,
    which has many more degrees of freedom than the paper's model, from passing its
    overfit for a lower noise. Both folds are fitted as one stack."""
    n = series.n[rows]
    width = int(n.max())
    pos = np.arange(width)
    a, y = series.angle[rows, :width], series.y[rows, :width]
    x = series.starts[rows, :width] if with_starts else None
    # the last position of each trial's run of equal |A| (np.interp's xp <= x, with ties)
    ax = np.abs(a)
    end = np.concatenate([ax[:, 1:] != ax[:, :-1], np.ones((len(n), 1), bool)], axis=1)
    end = np.where(end | (pos >= n[:, None] - 1), pos, width)
    last_tie = np.minimum.accumulate(end[:, ::-1], axis=1)[:, ::-1]
    half = (width + 1) // 2

    def fold_rows(v, pad, odd_first):
        """v's odd positions' rows over its even positions' (or the reverse), padded."""
        even, odd = v[:, 0::2], v[:, 1::2]
        if odd.shape[1] < half:
            odd = np.concatenate([odd, np.full_like(even[:, :1], pad)], axis=1)
        return np.concatenate([odd, even] if odd_first else [even, odd])

    # fold 0 trains on the odd positions and tests the even ones; fold 1 the reverse
    train = [fold_rows(v, pad, True) for v, pad in ((a, 1.0), (y, 0.0))]
    test = [fold_rows(v, pad, False) for v, pad in ((a, 1.0), (y, 0.0))]
    xs = (None, None) if x is None else (fold_rows(x, 0.0, True), fold_rows(x, 0.0, False))
    nt = np.concatenate([n // 2, (n + 1) // 2])
    # training points at or below a test point: those at positions up to its last tie
    odd_train = np.repeat([1, 0], len(n))[:, None]
    j = (fold_rows(last_tie, width, False) - odd_train) // 2
    kind = np.tile(_KIND[series.channel[rows]], 2)
    r = _fold_residuals(kind, (*train, xs[0], nt), (*test, xs[1], None), j)
    resid = np.empty((len(n), width))
    resid[:, 0::2], resid[:, 1::2] = r[:len(n)], r[len(n):, :width // 2]
    return resid


def _flexible_scales(series) -> np.ndarray:
    """(S,) robust scale (deg) of each series' cross-validated flexible-curve residuals
    (:func:`_cv_residuals`), in chunks with or without starts and of similar lengths (a
    chunk is padded to its longest)."""
    out = np.full(len(series.n), np.nan)
    for with_starts in (False, True):
        rows = np.flatnonzero((series.n_starts > 0) == with_starts)
        if not rows.size:
            continue
        rows = rows[np.argsort(series.n[rows], kind="stable")]
        size = max(1, _CHUNK_VALUES // (int(series.n[rows[-1]]) + 1))
        for chunk in np.split(rows, np.arange(size, len(rows), size)):
            resid = _cv_residuals(series, chunk, with_starts)
            out[chunk] = robust_scales(resid, np.arange(resid.shape[1]) < series.n[chunk, None])
    return out


def goodness_of_fit(result) -> list:
    """Per unit: the ``provenance.goodness_of_fit`` object (see the module doc)."""
    from ._exact import exact_channels
    from ._starts import has_start_columns, unit_starts

    units = result.units
    pred = exact_channels(result.theta, units.yaw, units.pitch, units.importance, units.fold)
    starts = None
    if result.endpoints is not None and has_start_columns(result.endpoints):
        starts = unit_starts(result.endpoints, result.level, result.ids, units.yaw.shape[1])
    return judge(result.ids, units, pred, result.offsets_deg, result.failed, starts)


def _checked_series(units, pred, offsets, starts) -> CheckedSeries:
    """The series :func:`judge` checks: every (unit, channel) with at least
    :data:`MIN_SAMPLES` trials that have a finite measurement and ``|A| >= 0.5`` deg (a
    root channel that is zero throughout is not checked)."""
    width = units.yaw.shape[1]
    yaw = np.isin(np.arange(len(CHANNELS)), _YAW)
    angle = np.where(yaw[None, :, None], units.yaw[:, None], units.pitch[:, None])
    with np.errstate(invalid="ignore"):
        y = np.moveaxis(units.obs, 2, 1) + offsets[:, :, None]  # (U, 7, N)
        ok = ((np.arange(width) < units.n_trials[:, None])[:, None] & np.isfinite(y)
              & (np.abs(angle) >= 0.5))
    n = ok.sum(axis=2)
    zero = ~np.any(ok & (y != 0), axis=2) & (np.arange(len(CHANNELS)) == _ROOT)
    unit, channel = np.nonzero((n >= MIN_SAMPLES) & ~zero)
    angle, y, ok, n = angle[unit, channel], y[unit, channel], ok[unit, channel], n[unit, channel]
    model_scale = robust_scales(pred[unit, :, channel] - y, ok)
    # stable by |A|, the valid trials first (NaN sorts last, after an infinite |A|)
    order = np.argsort(np.where(ok, np.abs(angle), np.nan), axis=1, kind="stable")
    valid = np.arange(width) < n[:, None]
    angle = np.where(valid, np.take_along_axis(angle, order, axis=1), 1.0)
    y = np.where(valid, np.take_along_axis(y, order, axis=1), 0.0)
    x, n_starts = None, np.zeros(len(n), dtype=int)
    if starts is not None:
        x, n_starts = _varying_starts(starts, unit, channel, order, angle, valid)
    return CheckedSeries(unit, channel, n, angle, y, x, n_starts, model_scale)


def _varying_starts(starts, unit, channel, order, angle, valid) -> tuple:
    """((S, N, 2), (S,)) each series' starts that act on its channel, signed toward its
    target (the eye's yaw start and the head's for the yaw channels, the eye's pitch start
    for the pitch channels; ``starts`` (U, N, 3): eye yaw, eye pitch, head yaw), of them
    those whose standard deviation exceeds 0.5 deg (first), and how many."""
    yaw = np.isin(channel, _YAW)
    x = np.stack([starts[unit, :, np.where(yaw, 0, 1)],
                  np.where(yaw[:, None], starts[unit, :, 2], 0.0)], axis=2)
    x = np.take_along_axis(x, order[..., None], axis=1) * np.sign(angle)[..., None]
    x = np.where(valid[..., None], x, 0.0)
    n = valid.sum(axis=1)[:, None]
    with np.errstate(invalid="ignore"):
        dev = np.where(valid[..., None], x - x.sum(axis=1, keepdims=True) / n[..., None], 0.0)
        keep = np.sqrt(np.sum(dev * dev, axis=1) / n) > 0.5  # (S, 2)
    first = np.where(keep[:, :1], x[..., 0], x[..., 1])
    second = np.where(keep.all(axis=1)[:, None], x[..., 1], 0.0)
    x = np.where(valid[..., None], np.stack([first, second], axis=2), 0.0)
    return x, keep.sum(axis=1)


def judge(ids, units, pred, offsets, failed_units=None, starts=None,
          model="the paper's model") -> list:
    """The verdicts of :func:`goodness_of_fit` for model channels ``pred`` (U, N, 7) of
    ``units`` (a :class:`UnitData`) with channel offsets ``offsets`` (U, 7); ``starts``
    (U, N, 3) the trial starts the flexible curve takes into account (None: rest);
    ``model`` names the model in the reasons."""
    series = _checked_series(units, pred, offsets, starts)
    flexible = _flexible_scales(series)
    found = {(int(i), int(c)): k for k, (i, c) in enumerate(zip(series.unit, series.channel))}
    out = []
    for i, unit in enumerate(ids):
        chans = {}
        worst = None
        for c, name in enumerate(CHANNELS):
            k = found.get((i, c))
            if k is None:
                continue
            n = int(series.n[k])
            s_model, s_flex = float(series.model_scale[k]), float(flexible[k])
            ratio = max(s_model, _FLOOR_DEG) / max(s_flex, _FLOOR_DEG)
            # sqrt(s_model^2 - s_flex^2) without squaring: scales near 1e300 (absurd but
            # finite angles) would overflow
            excess = (float(s_model * np.sqrt(1.0 - min(s_flex / s_model, 1.0) ** 2))
                      if s_model > 0 else 0.0)
            limit = 1.0 + RATIO_MARGIN + RATIO_PER_ROOT_N / np.sqrt(n)
            bad = bool(ratio > limit and excess >= MIN_EXCESS_DEG)
            chans[name] = {"model_scale_deg": round(s_model, 4),
                           "flexible_scale_deg": round(s_flex, 4), "ratio": round(ratio, 3),
                           "ratio_limit": round(limit, 3), "excess_deg": round(excess, 3),
                           "samples": n, "misfit": bad}
            if worst is None or ratio / limit > chans[worst]["ratio"] / chans[worst][
                    "ratio_limit"]:
                worst = name
        if not chans:
            out.append({"verdict": "inadequate", "residual_scale_deg": None, "noise_deg": None,
                        "reason": f"fewer than {MIN_SAMPLES} samples in every channel: "
                                  "the model cannot be checked",
                        "channels": {}})
            continue
        sm = np.sqrt(np.mean([v["model_scale_deg"] ** 2 for v in chans.values()]))
        sf = np.sqrt(np.mean([v["flexible_scale_deg"] ** 2 for v in chans.values()]))
        bad = [k for k, v in chans.items() if v["misfit"]]
        failed = failed_units is not None and bool(failed_units[i])
        if bad:
            reason = (f"{model} leaves more than noise in " + ", ".join(
                f"{k.replace('_deg', '')} ({chans[k]['model_scale_deg']:.2g} deg against "
                f"{chans[k]['flexible_scale_deg']:.2g} deg for a flexible share curve)"
                for k in bad))
        else:
            reason = "residuals at the level of the flexible share curves in every channel"
        if failed:
            reason = "the fit failed (did not converge); at its last iterate " + reason
        out.append({"verdict": "inadequate" if (bad or failed) else "adequate",
                    "residual_scale_deg": round(float(sm), 4), "noise_deg": round(float(sf), 4),
                    "reason": reason, "worst_channel": worst,
                    "flexible_model": "per channel, isotonic or single-peaked regression of "
                                      "the share (angle / target) on |target|, weights "
                                      "target^2" + ("" if starts is None else
                                                    ", plus a linear term in the start "
                                                    "toward the target"),
                    "channels": chans})
    return out
