"""Uncertainty of the share estimates (a step of the share fit).

Gauss-Newton covariance of the whitened, robust residuals (:func:`._batch_solver.covariance`),
inflated by the sandwich where a channel's noise is known only from the unit's own
residuals (:func:`._profile.sandwich_ratio`), with Student's t of the noise estimates'
degrees of freedom; what the held values leave uncertain is added (:func:`held_variance`);
then profile-likelihood intervals (:func:`._profile.profile_intervals`, the default) and,
where a profile found a lower optimum, one refit of those units and the intervals again.
``bootstrap=B`` replaces the intervals by a parametric bootstrap's.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np

from . import _layout as L
from ._batch_solver import BatchSolver, covariance
from ._identify import judge_identified
from ._layout import HUMAN_RANGE, N_PARAMS, PARAM_LABELS, PARAMETERS, UNIDENTIFIED_STD, Z95
from ._pooling import MIN_POOL_SUBJECTS, between_spread
from ._records import Design, Stage, replace_rows
from ._units import UnitData

FAILED_GAP = 1.0
"""A unit whose final Gauss-Newton gap (the whitened loss decrease a step still offers)
exceeds this is reported as failed: its estimate may be a standard error or more from
the optimum."""


HELD_DOMINATES = 3.0
"""A free parameter is not identified when the variance the held parameters add to it
exceeds this multiple of the variance its own data leave (its interval is then more
than twice as wide as the data alone would make it)."""


BETTER_TOL = 1e-3
"""A profile fit whose loss is lower than the estimate's by more than this (whitened loss
units; a likelihood-ratio change of about 0.002) means the solve ended in a local optimum."""



def held_spread(theta, std, ident, free, held_value, population_sd=None):
    """How uncertain each held value is (U, 8), in the parameter's units, and where it comes from.

    A held parameter is not known, only assumed: where at least :data:`MIN_POOL_SUBJECTS`
    units of this fit identify it, its spread is measured from them, ``sqrt(tau^2 +
    (held - median)^2)`` (``tau^2`` = their spread minus their own squared standard
    errors), so a held value away from this cohort's centre counts as uncertain by that
    much too; otherwise the plausible human range :data:`HUMAN_RANGE` is read as +-2 SD.
    Where ``population_sd`` (U, 8) is finite for a held value (the population model of
    :mod:`._population`), it is that value's spread instead. Returns ``(sd, source)`` with
    ``source`` (U, 8) "population", "cohort" or "human range"."""
    sd = np.full(theta.shape, np.nan)
    source = []
    for k in range(N_PARAMS):
        sel = ident[:, k] & free[:, k] & np.isfinite(theta[:, k]) & np.isfinite(std[:, k])
        wide = (HUMAN_RANGE[k, 1] - HUMAN_RANGE[k, 0]) / 4.0
        if sel.sum() >= MIN_POOL_SUBJECTS:
            med, t2, _ = between_spread(theta[sel, k], std[sel, k], k)
            sd[:, k] = np.sqrt(t2 + (held_value[:, k] - med) ** 2)
            source.append("cohort")
        else:
            sd[:, k] = wide
            source.append("human range")
    source = np.tile(np.array(source, dtype=object), (theta.shape[0], 1))
    if population_sd is not None:
        pop = np.isfinite(population_sd) & ~free
        sd = np.where(pop, population_sd, sd)
        source[pop] = "population"
    return sd, source


def held_variance(out, free, n_valid, n_off, held_sd):
    """Variance (U, 8) the held parameters add to the free ones' estimates.

    Holding ``h`` at a value that is off by ``d`` moves the free estimates by ``G d``,
    ``G = -I_ff^-1 I_fh`` (``I`` the information of the fit: data and pooling prior);
    a held value uncertain by ``held_sd`` adds ``G diag(held_sd^2) G^T`` to their
    covariance (linear propagation). Returned per held parameter: (U, 8 free, 8 held)
    variances, summed over the last axis for the total. The data's own curvature along a held parameter is
    not used to narrow ``held_sd``: it is held because that curvature is not trusted (a
    kink with too few trials on one side)."""
    u = free.shape[0]
    extra = np.zeros((u, N_PARAMS, N_PARAMS))  # [unit, free parameter, held parameter]
    n_off = np.broadcast_to(np.asarray(n_off), (u,))
    for i in range(u):
        f = free[i]
        h = ~f & np.isfinite(held_sd[i]) & (held_sd[i] > 0)
        if not f.any() or not h.any():
            continue
        dof = max(int(n_valid[i]) - int(f.sum()) - int(n_off[i]), 1)
        m = max(float(out["dpsi_mean"][i]), 1e-3)
        s2 = max(float(out["psi2"][i]) / dof / m ** 2, 1e-12)
        info = np.asarray(out["jtj_data"][i], dtype=float) / s2
        i_ff = info[np.ix_(f, f)] + np.diag(np.asarray(out["prior_info"][i], dtype=float)[f])
        i_fh = info[np.ix_(f, h)]
        try:
            g = -np.linalg.solve(i_ff, i_fh)
        except np.linalg.LinAlgError:
            g = -np.linalg.pinv(i_ff) @ i_fh
        extra[i, np.ix_(f, h)[0], np.ix_(f, h)[1]] = (g ** 2) * (held_sd[i, h] ** 2)[None, :]
    return extra


def critical_value(dof):
    """The two-sided 95% point of Student's t with ``dof`` (U, 8) degrees of freedom
    (the normal 1.96 where ``dof`` is not finite)."""
    from ._quantiles import t_ppf

    dof = np.asarray(dof, dtype=float)
    ok = np.isfinite(dof)
    crit = np.full(dof.shape, Z95)
    crit[ok] = t_ppf(0.975, np.maximum(dof[ok], 1.0))
    return crit


def intervals(theta, std, crit=Z95):
    """``theta -+ crit std`` inside the reported ranges."""
    return L.clip_interval(theta - crit * std, theta + crit * std)



@dataclass(frozen=True)
class Intervals:
    """The uncertainty step's record: the estimate and its intervals, per unit and parameter."""

    out: dict  # the solve the estimate comes from (after any refit from a lower optimum)
    theta: np.ndarray  # (U, P) weights clipped to [0, 1]
    std: np.ndarray  # (U, P) NaN where no interval is shown
    lo: np.ndarray
    hi: np.ndarray
    ident: np.ndarray  # (U, P) identified, before a failed fit withdraws its unit's
    reasons: np.ndarray
    failed: np.ndarray  # (U,)
    shown: np.ndarray  # (U, P) an interval is shown
    std_data: np.ndarray  # (U, P) the data's own share of std (NaN where not shown)
    inflate: np.ndarray  # (U, P) sandwich over model variance (>= 1)
    var_dof: np.ndarray  # (U, P) degrees of freedom of the variance (NaN where not shown)
    held_sd: np.ndarray  # (U, P) the spread assumed for each held value
    held_source: np.ndarray  # (U, P) where that spread comes from
    profile: object = None  # ._profile.Profile, or None (Wald intervals)
    refitted: np.ndarray | None = None  # (U,) refitted from a lower optimum
    notes: tuple = ()


def _widen(std, std_data, held_parts, held_var, free, ident, reasons):
    """Withdraw identification where the interval is mostly what the held values leave
    open (wider than :data:`UNIDENTIFIED_STD`, or more than :data:`HELD_DOMINATES` x the
    data's own variance), saying which held values it rests on (in place)."""
    widened = free & ident & ((std > UNIDENTIFIED_STD) | (held_var > HELD_DOMINATES * std_data ** 2))
    for i, k in zip(*np.nonzero(widened)):
        ident[i, k] = False
        big = [j for j in np.argsort(-held_parts[i, k]) if held_parts[i, k, j] > 0.1 * held_var[i, k]]
        names = " and ".join(PARAM_LABELS[j] for j in big[:3])
        unit = PARAMETERS[k].suffix
        if std[i, k] > UNIDENTIFIED_STD[k]:
            reasons[i, k] = (f"with the held {names} uncertain, its 95% interval is wider than "
                             f"+-{Z95 * UNIDENTIFIED_STD[k]:.3g}{unit}")
        else:
            reasons[i, k] = (f"its value rests on the held {names} more than on the data "
                             f"(interval +-{Z95 * std[i, k]:.3g}{unit} with "
                             f"{names} uncertain, +-{Z95 * std_data[i, k]:.3g}"
                             f"{unit} if they were known)")


def _wald(solver: BatchSolver, design: Design, stage: Stage, out, ident, reasons, std):
    """Wald intervals of the solve ``out``: sandwich-inflated, t-quantile, widened by the
    held values. Returns a dict of the arrays the profile step and the record need."""
    from ._profile import sandwich_ratio

    free, opts = stage.free, solver.opts
    theta = np.array(out["theta"], dtype=float)
    failed = ~np.isfinite(theta).all(axis=1) | ~np.isfinite(out["loss"]) | (
        np.asarray(out["gap"]) > FAILED_GAP)
    # Channel noise known only from this unit's residuals: the sandwich says how much
    # wider a parameter's interval must be than the pooled scale makes it.
    fit_sigma = np.asarray(out.get("sigma", stage.sigma), dtype=float)
    inflate, var_dof = sandwich_ratio(solver.units, np.asarray(out["theta"], float), free,
                                      1.0 / fit_sigma, np.asarray(out["prior_info"], float),
                                      opts, opts.fit_offsets)
    inflate = np.where(np.isfinite(inflate), np.maximum(inflate, 1.0), 1.0)
    # ... and those noise sigmas, MADs of this unit's residuals, are estimates: where few
    # residuals inform a parameter, its interval takes the t quantile of their degrees of
    # freedom.
    crit = critical_value(var_dof)
    # What the held values leave uncertain goes into the free parameters' intervals.
    std_gn = std
    std_data = std * np.sqrt(inflate)
    held_sd, held_source = held_spread(theta, std_data, ident, free, stage.prior, stage.pop_sd)
    held_parts = held_variance(out, free, design.n_valid, design.n_off, held_sd)
    held_var = held_parts.sum(axis=2)
    std = np.sqrt(std_data ** 2 + held_var)
    _widen(std, std_data, held_parts, held_var, free, ident, reasons)
    shown = ident & free & ~failed[:, None]
    std = np.where(shown & np.isfinite(std), std, np.nan)
    L.clip_weights(theta)
    lo, hi = intervals(theta, std, crit)
    lo = np.where(np.isfinite(std), lo, np.nan)
    hi = np.where(np.isfinite(std), hi, np.nan)
    return dict(theta=theta, std=std, std_gn=std_gn, std_data=std_data, lo=lo, hi=hi,
                ident=ident, reasons=reasons, failed=failed, shown=shown, inflate=inflate,
                var_dof=var_dof, crit=crit, held_sd=held_sd, held_source=held_source,
                held_var=held_var, fit_sigma=fit_sigma)


def _profiled(solver: BatchSolver, design: Design, stage: Stage, out, w, redo, prev):
    """Profile-likelihood intervals of the rows ``redo`` (the others from ``prev``),
    widened by the sandwich and the held values as the Wald ones are. Returns
    ``(profile, lo, hi)``."""
    from ._profile import _OUT_KEYS, profile_intervals

    idx = np.nonzero(redo)[0]
    sub = solver if redo.all() else solver.subset(idx)
    o_sub = out if redo.all() else {k: np.asarray(out[k])[idx] for k in _OUT_KEYS if k in out}
    part = profile_intervals(sub, np.asarray(out["theta"], float)[idx], w["std_gn"][idx],
                             stage.free[idx], w["shown"][idx], stage.prior[idx],
                             (1.0 / w["fit_sigma"])[idx], stage.mu[idx], stage.isd[idx], o_sub,
                             design.n_valid[idx], design.n_off[idx], w["crit"][idx])
    profile = part if redo.all() else prev.with_rows(idx, part)
    theta, inflate = w["theta"], w["inflate"]
    pm = np.isfinite(profile.lo) & np.isfinite(profile.hi)
    z2 = Z95 ** 2 * w["held_var"]
    lo = np.where(pm, theta - np.sqrt(inflate * (theta - profile.lo) ** 2 + z2), w["lo"])
    hi = np.where(pm, theta + np.sqrt(inflate * (profile.hi - theta) ** 2 + z2), w["hi"])
    L.clip_interval(lo, hi)
    return profile, lo, hi


def refit_better(solver: BatchSolver, out, profile, stage: Stage, fit_sigma, failed):
    """Refit the units whose profile found a lower loss, from that point (exact model, the
    fit's noise weights). Returns ``(out, mask)``: the outputs with the rows of the units
    whose refit ends lower than the estimate replaced, and the (U,) mask of those; or None."""
    idx = np.nonzero((profile.better < -BETTER_TOL) & ~failed)[0]
    if len(idx) == 0:
        return None
    free, prior = stage.free, stage.prior
    start = np.where(free[idx], profile.better_theta[idx], prior[idx])
    o = solver.refit(idx, free[idx], prior[idx], 1.0 / fit_sigma[idx], stage.mu[idx],
                     stage.isd[idx], start)
    gain = np.asarray(out["loss"], dtype=float)[idx] - np.asarray(o["loss"], dtype=float)
    ok = np.isfinite(gain) & (gain > BETTER_TOL) & np.isfinite(o["theta"]).all(axis=1)
    if not ok.any():
        return None
    take = idx[ok]
    mask = np.zeros(len(solver.units.ids), dtype=bool)
    mask[take] = True
    return replace_rows(out, take, {k: np.asarray(v)[ok] for k, v in o.items()},
                        keep=("sigma",)), mask


def uncertainty(solver: BatchSolver, design: Design, stage: Stage, how: str) -> Intervals:
    """The intervals of the fit ``stage``: Wald, then (``how="profile"``) profile likelihood.
    When a profile fit finds a lower loss than the estimate (the solve ended in a local
    optimum), that unit is refitted from there and the intervals are computed again, once,
    so the estimate written is the best optimum found."""
    out, std_in = stage.out, stage.std
    u = len(solver.units.ids)
    refitted = np.zeros(u, dtype=bool)
    profile = prev_shown = None
    notes = ()
    for attempt in (0, 1):
        ident, reasons = stage.ident.copy(), stage.reasons.copy()
        if refitted.any():  # what the new optimum's data constrain
            r2 = stage.reasons.copy()
            j2 = judge_identified(solver.units, out["theta"], std_in, stage.free, r2)
            ident[refitted] = stage.ident[refitted] & j2[refitted]
            reasons[refitted] = r2[refitted]
        w = _wald(solver, design, stage, out, ident, reasons, std_in)
        lo, hi = w["lo"], w["hi"]
        prev_profile, profile = profile, None
        if how == "profile":
            # again (after a refit), only the units whose profile inputs changed: the
            # refitted ones and those whose shown parameters changed (the others' rows
            # would come out the same: every refit row is solved on its own)
            redo = np.ones(u, dtype=bool) if prev_profile is None else (
                refitted | (w["shown"] != prev_shown).any(axis=1))
            profile, lo, hi = _profiled(solver, design, stage, out, w, redo, prev_profile)
            prev_shown = w["shown"]
        if attempt or profile is None:
            break
        better = refit_better(solver, out, profile, stage, w["fit_sigma"], w["failed"])
        if better is None:
            break
        out, mask = better
        refitted |= mask
        std_in = covariance(out, stage.free, design.n_valid, design.n_off)
        notes += (f"{int(mask.sum())} unit(s) refitted from a lower optimum that their "
                  "profile likelihood found (the first solve had ended in a local optimum)",)
    shown = w["shown"]
    return Intervals(out=out, theta=w["theta"], std=w["std"], lo=lo, hi=hi, ident=w["ident"],
                     reasons=w["reasons"], failed=w["failed"], shown=shown,
                     std_data=np.where(shown, w["std_data"], np.nan), inflate=w["inflate"],
                     var_dof=np.where(shown, w["var_dof"], np.nan), held_sd=w["held_sd"],
                     held_source=w["held_source"], profile=profile, refitted=refitted,
                     notes=notes)


def bootstrap_intervals(result, n_boot: int, seed: int):
    """Parametric bootstrap: refit ``n_boot`` simulated copies of every unit at once (from
    the estimate, with the estimated noise); percentile intervals replace the others.
    Returns the new :class:`._share_fit.FitResult`."""
    from ._batch_solver import exact_residuals

    units, opts = result.units, result.options
    rng = np.random.default_rng(seed)
    _, pred, offsets = exact_residuals(units, result.theta, opts)
    pred = pred - offsets[:, None, :]
    u = len(units.ids)
    reps = []
    for b in range(n_boot):
        sim = pred + rng.standard_normal(pred.shape) * result.sigma_deg[:, None, :]
        reps.append(np.where(units.valid, sim, np.nan))
    big = UnitData(
        ids=[f"{i}#{b}" for b in range(n_boot) for i in units.ids],
        yaw=np.tile(units.yaw, (n_boot, 1)), pitch=np.tile(units.pitch, (n_boot, 1)),
        importance=np.tile(units.importance, (n_boot, 1)), obs=np.concatenate(reps),
        n_trials=np.tile(units.n_trials, n_boot), group=units.group * n_boot,
        subjects=units.subjects * n_boot, fold=units.fold, pad_units=units.pad_units)
    solver = BatchSolver.of(big, opts)
    prior = np.tile(result.prior, (n_boot, 1))
    zeros = np.zeros_like(prior)
    bo = solver.solve(np.tile(result.free, (n_boot, 1)), prior,
                      np.tile(1.0 / result.sigma_deg, (n_boot, 1)), zeros, zeros,
                      solver.warm(np.tile(result.theta, (n_boot, 1))))
    est = bo["theta"].reshape(n_boot, u, N_PARAMS)
    L.clip_weights(est)
    shown = np.isfinite(result.std)
    return dataclasses.replace(
        result, std=np.where(shown, est.std(axis=0, ddof=1), np.nan),
        ci_low=np.where(shown, np.percentile(est, 2.5, axis=0), np.nan),
        ci_high=np.where(shown, np.percentile(est, 97.5, axis=0), np.nan), bootstrap=n_boot)
