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

The unit is *inadequate* when, in some channel with at least
:data:`MIN_SAMPLES` samples, the model's robust residual scale exceeds the
flexible one by more than the noise of the comparison allows:
``model / flexible > 1 + RATIO_MARGIN + RATIO_PER_ROOT_N / sqrt(n)`` and the
excess ``sqrt(model^2 - flexible^2)`` is at least :data:`MIN_EXCESS_DEG`. The
thresholds were set on synthetic cohorts drawn from the model (false
"inadequate" rate measured in ``benchmarks/bench_coverage.py``).
"""

from __future__ import annotations

import numpy as np

from ._numeric import isotonic, isotonic_prefixes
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


def _flexible_fit(ax, share, w, kind):
    """Weighted isotonic / unimodal fit of ``share`` against sorted ``ax``; returns the fit.

    Unimodal: the best (least weighted squares) of rising-then-falling fits split at
    :data:`_N_SPLITS` + 1 points; every split's rising part is a prefix fit and its
    falling part a suffix fit, all from one pass each way
    (:func:`gazeshare.fitting._numeric.isotonic_prefixes`)."""
    if kind == "down":
        return isotonic(share, w, False)
    if kind == "up":
        return isotonic(share, w, True)
    best, best_sse = None, np.inf
    n = len(share)
    splits = np.unique(np.linspace(0, n, _N_SPLITS + 1).astype(int)).tolist()
    rising = isotonic_prefixes(share, w, splits)
    # the falling fit of share[j:] is the rising fit of its reverse, reversed
    falling = isotonic_prefixes(share[::-1], w[::-1], [n - j for j in splits[::-1]])[::-1]
    for j, up, down in zip(splits, rising, falling):
        fit = np.concatenate([up, down[::-1]])
        sse = float(np.sum(w * (share - fit) ** 2))
        if sse < best_sse:
            best, best_sse = fit, sse
    return best


def _scale(r):
    r = r[np.isfinite(r)]
    if len(r) == 0:
        return np.nan
    return float(1.4826 * np.median(np.abs(r - np.median(r))))


def _flexible_scale(angle, y, kind, starts=None):
    """Robust scale (deg) of the flexible fit's two-fold cross-validated residuals.

    Trials sorted by ``|angle|`` are split alternately into two halves (each spans the
    whole range); each half is predicted from the fit to the other (linear
    interpolation in ``|angle|``). Cross-validation keeps the flexible fit, which
    has many more degrees of freedom than the paper's model, from passing its
    overfit for a lower noise.

    ``starts`` (n, k): each trial's start positions toward the target (degrees, positive
    when the joint already points toward it). With a start that varies, the flexible
    curve adds a linear term in them (degrees per degree of start), fitted by
    alternating with the share curve, so a split that depends on the start is not
    mistaken for misfit.
    """
    order = np.argsort(np.abs(angle), kind="stable")
    a = angle[order]
    ax = np.abs(a)
    y = y[order]
    x = None
    if starts is not None:
        x = np.asarray(starts, dtype=float)[order]
        x = x[:, np.std(x, axis=0) > 0.5] if len(x) else x
        if not x.size or not x.shape[1]:
            x = None
    w = a * a
    resid = np.empty_like(y)
    for fold in (0, 1):
        train = (np.arange(len(a)) % 2) != fold
        test = ~train
        coef = None
        yt = y[train]
        for _ in range(3 if x is not None else 1):
            target = yt if coef is None else yt - x[train] @ coef
            fit = _flexible_fit(ax[train], target / a[train], w[train], kind)
            if x is None:
                break
            left = yt - fit * a[train]
            xt = x[train] - x[train].mean(axis=0)
            coef, *_ = np.linalg.lstsq(xt, left - left.mean(), rcond=None)
        y_test = y[test] if coef is None else y[test] - x[test] @ coef
        resid[test] = (y_test / a[test] - np.interp(ax[test], ax[train], fit)) * a[test]
    return _scale(resid)


def toward(starts, angle, c):
    """(n, k) the starts that act on channel ``c``, signed toward the target of ``angle``:
    the eye's yaw start and the head's for the yaw channels, the eye's pitch start for
    the pitch channels (``starts`` (n, 3): eye yaw, eye pitch, head yaw)."""
    sgn = np.sign(angle)[:, None]
    cols = [0, 2] if c in _YAW else [1]
    return starts[:, cols] * sgn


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


def judge(ids, units, pred, offsets, failed_units=None, starts=None,
          model="the paper's model") -> list:
    """The verdicts of :func:`goodness_of_fit` for model channels ``pred`` (U, N, 7) of
    ``units`` (a :class:`UnitData`) with channel offsets ``offsets`` (U, 7); ``starts``
    (U, N, 3) the trial starts the flexible curve takes into account (None: rest);
    ``model`` names the model in the reasons."""
    out = []
    for i, unit in enumerate(ids):
        n_i = int(units.n_trials[i])
        chans = {}
        worst = None
        for c, name in enumerate(CHANNELS):
            angle = (units.yaw if c in _YAW else units.pitch)[i, :n_i]
            meas = units.obs[i, :n_i, c]
            y = meas + offsets[i, c]
            ok = np.isfinite(y) & (np.abs(angle) >= 0.5)
            n = int(ok.sum())
            if n < MIN_SAMPLES:
                continue
            kind = "down" if c in _EYE else "up" if c in _MONOTONE_UP else "peak"
            if c == 6 and np.nanmax(np.abs(y[ok])) == 0:
                continue
            s_model = _scale(pred[i, :n_i, c][ok] - y[ok])
            st = None if starts is None else toward(starts[i, :n_i][ok], angle[ok], c)
            s_flex = _flexible_scale(angle[ok], y[ok], kind, st)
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
