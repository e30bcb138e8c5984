"""Share-ratio calibration: :func:`fit_share`, a pipeline of named steps over frozen records.

1. *Units* (:func:`._units.build_units`): the pooled cohort, each subject, or each group;
   trials padded to a shape bucket. One :class:`._batch_solver.BatchSolver` owns every
   solve that follows.
2. *Design* (:func:`judge_design`): which parameters the measured channels can inform.
3. *Initial solve* (:func:`initial_solve`): grid start, annealed robust (Huber) fit, the
   per-channel noise re-estimated after every temperature, exact polish; identification
   judged (:func:`._identify.judge_identified`).
4. *Holds* (:func:`hold_unidentified`): what a unit's data do not identify is held at the
   prior in the solve itself; :func:`check_holding` reports the all-free fit where
   holding is rejected by the data (likelihood ratio, p < 0.001).
5. *Pooling* (:func:`._pooling.pool_partially`, ``pooling="partial"``).
6. *Held posteriors* (:func:`._held.held_posteriors`): held values at their posterior
   mean given the unit's data and the population; then identification judged again
   where the free values moved (:func:`rejudge`).
7. *Uncertainty* (:func:`._uncertainty.uncertainty`): Gauss-Newton, sandwich, t, the held
   values' share, profile likelihood.
8. *Verdict* (:func:`verdict`): the :class:`FitResult`, with its model check
   (:mod:`._goodness`) and, with ``bootstrap=B``, bootstrap intervals.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field

import numpy as np
import pandas as pd

from gazeshare.model import Params, ShareParams, paper_params

from . import _layout as L
from . import _solver as S
from ._batch_solver import BatchSolver, covariance, exact_residuals, fit_padding
from ._held import held_posteriors
from ._identify import design_free, judge_identified
from ._layout import HUMAN_RANGE, N_PARAMS, PARAM_LABELS, UNIDENTIFIED_STD
from ._pooling import pool_partially
from ._records import Design, Stage, replace_rows
from ._tables import TableInfo
from ._uncertainty import Intervals, bootstrap_intervals, uncertainty
from ._units import UnitData, build_units

_SIGMA_FLOOR_DEG = 0.05
_SIGMA_INIT_DEG = 2.0


@dataclass(frozen=True)
class FitResult:
    """Calibrated share parameters for every unit, with uncertainty.

    ``theta`` (U, P) natural parameters in the order of :data:`PARAM_LABELS`
    (weights clipped to [0, 1]); ``std``, ``ci_low``, ``ci_high`` the same shape
    (NaN where not identified); ``identified`` (U, P) bool; ``prior`` (U, P) the
    value a non-identified parameter keeps; ``sigma_deg`` (U, 7) the estimated
    noise per channel (:data:`gazeshare.model.CHANNELS`). Frozen: :func:`fit_share`
    builds it once. A share fit has no timing, group statistics or inputs (``timing``,
    ``group_stats`` None, ``inputs`` empty): :func:`gazeshare.fitting.calibrate` returns a
    :class:`gazeshare.fitting.Calibration` that holds them beside the share fit.
    """

    timing = None  # class attributes, not fields: a Calibration carries these
    group_stats = None
    inputs = ()

    level: str
    pooling: str
    ids: list
    theta: np.ndarray
    std: np.ndarray
    ci_low: np.ndarray
    ci_high: np.ndarray
    identified: np.ndarray
    prior: np.ndarray
    sigma_deg: np.ndarray
    n_trials: np.ndarray
    converged: np.ndarray
    rms_deg: np.ndarray
    offsets_deg: np.ndarray
    info: TableInfo | None
    units: UnitData
    group_of: dict
    options: S.SolverOptions
    fold_torso: bool = False
    endpoints: pd.DataFrame | None = None
    recordings: pd.DataFrame | None = None
    bootstrap: int = 0
    notes: list = field(default_factory=list)
    free: np.ndarray | None = None  # (U, 8) fitted (True) or held at the prior (False)
    reasons: np.ndarray | None = None  # (U, 8) why a parameter is not identified ("" if it is)
    failed: np.ndarray | None = None  # (U,) the fit failed: nothing is written as fitted
    out_of_range: np.ndarray | None = None  # (U, 8) fitted outside HUMAN_RANGE (flagged)
    held_rejected: np.ndarray | None = None  # (U,) holding at the prior contradicts the data
    goodness: list = field(default_factory=list)  # per unit: provenance.goodness_of_fit
    profile: object = None  # ._profile.Profile of the profile intervals (None: Wald, bootstrap)
    refitted: np.ndarray | None = None  # (U,) refitted from a lower optimum its profile found
    std_data: np.ndarray | None = None  # (U, P) the data's own share of std (held values known)
    sandwich_ratio: np.ndarray | None = None  # (U, P) sandwich over model-based variance
    interval_dof: np.ndarray | None = None  # (U, P) degrees of freedom behind each interval
    held_sd: np.ndarray | None = None  # (U, P) the spread assumed for each held value
    held_source: np.ndarray | None = None  # (U, P) where it comes from (population/cohort/range)
    held_posterior: np.ndarray | None = None  # (U, P) held at the posterior mean given the data

    def __repr__(self) -> str:
        n_ident = int(np.asarray(self.identified).sum())
        n_failed = int(np.asarray(self.failed).sum()) if self.failed is not None else 0
        return (f"<FitResult {self.level} (pooling {self.pooling}): {len(self.ids)} unit(s), "
                f"{n_ident}/{np.asarray(self.identified).size} parameters identified, "
                f"{n_failed} failed, {self.interval_kind} intervals>")

    @property
    def interval_kind(self) -> str:
        """``"parametric bootstrap"``, ``"profile likelihood"`` or ``"gauss-newton"``."""
        return ("parametric bootstrap" if self.bootstrap else "profile likelihood"
                if self.profile is not None else "gauss-newton")

    def index(self, unit) -> int:
        return self.ids.index(unit)

    def share_params(self, unit) -> ShareParams:
        t = self.theta[self.index(unit)]
        return L.share_params(t, as_float=True)

    def params(self, unit) -> Params:
        """The unit's full :class:`Params`: the fitted share, the paper's rest."""
        return paper_params().replace(share=self.share_params(unit))

    def uncertainty(self, unit) -> dict:
        """Uncertainty entries for the parameter file (dotted field paths)."""
        i = self.index(unit)
        out = {}
        for name, sl in L.FIELD_POSITIONS.items():
            ident = self.identified[i, sl]
            entry = {k: _nan_none(getattr(self, a)[i, sl]) for k, a in
                     (("std", "std"), ("ci95_low", "ci_low"), ("ci95_high", "ci_high"))}
            entry["identified"] = ident.tolist() if np.ndim(ident) else bool(ident)
            out[name] = entry
        return out

    def table(self) -> pd.DataFrame:
        """One row per unit and parameter: estimate, std, interval, identified."""
        rows = []
        for i, u in enumerate(self.ids):
            for k, name in enumerate(PARAM_LABELS):
                rows.append({"unit": u, "group": self.group_of.get(u, ""), "parameter": name,
                             "estimate": self.theta[i, k], "std": self.std[i, k],
                             "ci95_low": self.ci_low[i, k], "ci95_high": self.ci_high[i, k],
                             "identified": bool(self.identified[i, k]),
                             "n_trials": int(self.n_trials[i])})
        return pd.DataFrame(rows)

    def predict(self, unit=None, yaw_deg=None, pitch_deg=None, importance=1.0):
        """Exact model channels (..., 7) of a unit's parameters (:data:`CHANNELS` order)."""
        from gazeshare.model import share_angles, stack_channels

        sp = self.share_params(self.ids[0] if unit is None else unit)
        a = share_angles(yaw_deg, pitch_deg, sp, importance=importance)
        return stack_channels(np, a, float(self.fold_torso))


def _nan_none(x):
    x = np.asarray(x, dtype=float)
    if x.ndim == 0:
        return float(x)
    return [float(v) for v in x]



# ---------------------------------------------------------------------------
# The pipeline.

@dataclass(frozen=True)
class ShareInput:
    """What every fit of a calibration reads: the checked endpoint table, its
    :class:`TableInfo`, the recording table it came from (None for an endpoint table) and
    its units (:func:`build_units`, padded as the fit's solves pad them:
    :func:`._batch_solver.fit_padding`). The share fit and the model selection both start
    from it (:func:`share_input`), so the table is settled and grouped once."""

    table: pd.DataFrame
    info: TableInfo
    recordings: pd.DataFrame | None
    units: UnitData
    by: str


def share_input(table, *, by: str = "subject", info=None, pad_trials: int | None = None,
                pad_units: int | None = None) -> ShareInput:
    """The :class:`ShareInput` of ``table`` (as :func:`fit_share` takes it) at level ``by``."""
    table, info, recordings = _endpoints(table, info)
    units = build_units(table, by, pad_trials, fold=bool(info.fold_torso),
                        pad_units=int(pad_units or 0))
    return ShareInput(table, info, recordings, fit_padding(units), by)


MAX_BOOTSTRAP = 100_000
"""Most bootstrap refits: far more than intervals need (1,000-10,000); a larger N is a typo
that would run for days."""


def check_bootstrap(bootstrap) -> None:
    """Refuses a bootstrap count that is not a whole number in [0, :data:`MAX_BOOTSTRAP`]."""
    import numbers

    if isinstance(bootstrap, bool) or not isinstance(bootstrap, numbers.Integral) or not (
            0 <= bootstrap <= MAX_BOOTSTRAP):
        raise ValueError(f"bootstrap must be a whole number of refits in 0..{MAX_BOOTSTRAP:,}, "
                         f"got {bootstrap!r}")


def fit_share(table, *, by: str = "subject", pooling: str | None = None, info=None,
              options: S.SolverOptions | None = None, starts=None, bootstrap: int = 0,
              seed: int = 0, pad_trials: int | None = None,
              pad_units: int | None = None, intervals: str = "profile",
              goodness: bool = True, also_unpooled: bool = False):
    """Fit the share parameters of eq. 3-8 to a measurement table.

    ``table``: a checked endpoint frame, a raw frame (checked here), a
    recording frame (settled poses extracted, see
    :func:`gazeshare.fitting.settled_endpoints`), or a :class:`ShareInput` (whose level
    and padding are then used). ``by``: ``"pooled"``,
    ``"subject"`` or ``"group"``. ``pooling``: ``"none"`` or ``"partial"``
    (subjects shrunk toward their group; default ``"partial"`` for
    ``by="subject"``). ``starts``: (K, P) starting points in natural units
    (default :data:`gazeshare.fitting.DEFAULT_STARTS`). ``bootstrap``: number of
    parametric bootstrap refits (percentile intervals replace the Gauss-Newton
    ones). ``pad_trials`` / ``pad_units``: pad to at least this many trials per
    unit / units, so that fits of different sizes share one compiled solver
    (padding carries zero weight). ``intervals``: ``"profile"`` (profile likelihood,
    the default) or ``"wald"`` (Gauss-Newton). ``goodness=False`` skips the model check
    (``result.goodness`` stays empty; for a fit whose verdicts nobody reads, as the group
    statistics' unpooled fit). Returns a :class:`FitResult`; with ``also_unpooled``,
    ``(result, unpooled)``: the same subjects without pooling (Wald intervals, no model
    check; what the group statistics read), from the same solves up to the pooling step,
    or None where the fit itself is unpooled.
    """
    check_bootstrap(bootstrap)
    inp = table if isinstance(table, ShareInput) else share_input(
        table, by=by, info=info, pad_trials=pad_trials, pad_units=pad_units)
    table, info, recordings, units, by = inp.table, inp.info, inp.recordings, inp.units, inp.by
    pooling = _pooling_of(by, pooling)
    solver = BatchSolver.of(units, options or S.SolverOptions(), starts)
    design = judge_design(solver)
    first = initial_solve(solver, design, info)
    stage = hold_unidentified(solver, design, first)
    stage = check_holding(solver, design, first, stage)
    finish = dict(level=by, info=info, table=table, recordings=recordings,
                  bootstrap=bootstrap, seed=seed)
    unpooled = None
    if also_unpooled and pooling == "partial":
        unpooled = _finish(solver, design, stage, pooling="none", intervals="wald",
                           goodness=False, **finish)
    if pooling == "partial":
        stage = pool_partially(solver, design, stage)
    result = _finish(solver, design, stage, pooling=pooling, intervals=intervals,
                     goodness=goodness, **finish)
    return (result, unpooled) if also_unpooled else result


def _finish(solver, design, stage, *, pooling, intervals, goodness, level, info, table,
            recordings, bootstrap, seed) -> FitResult:
    """The steps after pooling: held posteriors, identification again, uncertainty, the
    verdict, the model check and the bootstrap."""
    stage = held_posteriors(solver, design, stage)
    if pooling == "partial" or stage.held_post.any():
        stage = rejudge(solver, stage)
    unc = uncertainty(solver, design, stage, intervals)
    result = verdict(solver, stage, unc, level=level, pooling=pooling, info=info,
                     table=table, recordings=recordings)
    if goodness:
        from ._goodness import goodness_of_fit

        result = dataclasses.replace(result, goodness=goodness_of_fit(result))
    if bootstrap:
        result = bootstrap_intervals(result, int(bootstrap), seed)
    return result


def _endpoints(table, info):
    """``(endpoint table, info, recordings or None)``: the table checked, and a recording
    table's settled poses."""
    from ._tables import check_table, settled_endpoints

    recordings = None
    if info is None:
        table, info = check_table(table, "table")
    if info.kind == "recordings":
        recordings = table
        table, unsettled = settled_endpoints(table)
        info = dataclasses.replace(info, unsettled_trials=unsettled)
        if len(table) == 0:
            from gazeshare.errors import InputError

            raise InputError(f"{info.source}: no trial settles within its recording "
                             "(the last 0.3 s still moves faster than 10 deg/s, or its "
                             "time_s does not span that window)")
    return table, info, recordings


def _pooling_of(by, pooling):
    pooling = pooling or ("partial" if by == "subject" else "none")
    if pooling not in ("none", "partial"):
        raise ValueError(f"pooling must be 'none' or 'partial', got {pooling!r}")
    return pooling if by == "subject" else "none"  # only subjects are pooled toward groups


def judge_design(solver: BatchSolver) -> Design:
    """What the measured channels allow, before any solve."""
    units = solver.units
    u = len(units.ids)
    reasons = np.full((u, N_PARAMS), "", dtype=object)
    free = design_free(units, units.fold, reasons)
    valid = units.valid
    n_off = (valid.any(axis=1).sum(axis=1) if solver.opts.fit_offsets
             else np.zeros(u, dtype=int))
    return Design(free=free, reasons=reasons, paper=np.tile(L.PAPER_THETA, (u, 1)),
                  n_valid=valid.sum(axis=(1, 2)), n_off=n_off)


def initial_solve(solver: BatchSolver, design: Design, info=None) -> Stage:
    """Every parameter the channels can inform is free; identification judged."""
    units, opts, zeros = solver.units, solver.opts, design.zeros
    free, paper = design.free, design.paper
    inv_sigma = np.full((len(units.ids), S.N_CHANNELS), 1.0 / _SIGMA_INIT_DEG)
    out = solver.solve(free, paper, inv_sigma, zeros, zeros)
    if not opts.estimate_sigma:  # the noise from the residuals of a first solve
        resid, _, _ = exact_residuals(units, out["theta"], opts)
        out = solver.solve(free, paper, 1.0 / _sigma(resid), zeros, zeros,
                           solver.warm(out["theta"]))
        out = dict(out, sigma=_sigma(exact_residuals(units, out["theta"], opts)[0]))
    std = covariance(out, free, design.n_valid, design.n_off)
    reasons = design.reasons.copy()
    ident = judge_identified(units, out["theta"], std, free, reasons)
    u = len(units.ids)
    return Stage(out=out, free=free, std=std, ident=ident, reasons=reasons, prior=paper,
                 sigma=out["sigma"], mu=zeros, isd=zeros,
                 held_rejected=np.zeros(u, dtype=bool),
                 held_post=np.zeros((u, N_PARAMS), dtype=bool),
                 pop_sd=np.full((u, N_PARAMS), np.nan),
                 notes=tuple(info.notes) if info is not None else ())


def hold_unidentified(solver: BatchSolver, design: Design, stage: Stage) -> Stage:
    """What this unit's data do not identify is held at the prior in the solve itself, so
    the file's values are the ones that produced its residuals (at most two passes, each
    solving again only the units that hold something more). A free parameter that still
    fails the check keeps its fitted value (it produced the residuals), flagged not
    identified, without an interval."""
    for _ in range(2):
        idx = np.nonzero((stage.ident != stage.free).any(axis=1))[0]
        if not len(idx):
            break
        free = (stage.free & stage.ident)[idx]
        sub = solver.subset(idx)
        out = sub.solve(free, stage.prior[idx], 1.0 / stage.sigma[idx], design.zeros[idx],
                        design.zeros[idx],
                        sub.warm(np.where(free, stage.theta[idx], stage.prior[idx])))
        std = covariance(out, free, design.n_valid[idx], design.n_off[idx])
        reasons = stage.reasons[idx].copy()  # a parameter once held stays held, with its reason
        ident = judge_identified(sub.units, out["theta"], std, free, reasons)
        stage = dataclasses.replace(
            stage, out=replace_rows(stage.out, idx, out), free=_rows(stage.free, idx, free),
            std=_rows(stage.std, idx, std), ident=_rows(stage.ident, idx, ident),
            reasons=_rows(stage.reasons, idx, reasons))
    return stage


def check_holding(solver: BatchSolver, design: Design, first: Stage, held: Stage) -> Stage:
    """Holding at the prior must not contradict the data: where the held fit is rejected
    against the all-free fit ``first`` (likelihood ratio, p < 0.001), the unit is refitted
    with every parameter free that the data bear on at all (finite curvature in ``first``;
    a direction with no curvature stays at the prior), its unidentified values flagged
    (they are one-sided bounds)."""
    rejected = _holding_rejected(solver, design, first, held)
    if not rejected.any():
        return dataclasses.replace(held, held_rejected=rejected)
    flat = ~np.isfinite(first.std) | (first.std > 10.0 * UNIDENTIFIED_STD)
    free_fb = design.free & ~flat
    idx = np.nonzero(rejected)[0]
    sub = solver.subset(idx)
    out_fb = sub.solve(free_fb[idx], held.prior[idx], 1.0 / held.sigma[idx], design.zeros[idx],
                       design.zeros[idx],
                       sub.warm(np.where(free_fb, first.theta, held.prior)[idx]))
    std_fb = covariance(out_fb, free_fb[idx], design.n_valid[idx], design.n_off[idx])
    reasons_fb = first.reasons[idx].copy()
    ident_fb = judge_identified(sub.units, out_fb["theta"], std_fb, free_fb[idx], reasons_fb)
    for j, i in enumerate(idx):
        for k in np.nonzero(free_fb[i] & ~ident_fb[j])[0]:
            reasons_fb[j, k] += ("; holding it at the paper's value is rejected by the data "
                                 "(likelihood ratio, p < 0.001), so the fitted value is written")
    return dataclasses.replace(
        held, out=replace_rows(held.out, idx, out_fb), held_rejected=rejected,
        free=_rows(held.free, idx, free_fb[idx]), std=_rows(held.std, idx, std_fb),
        ident=_rows(held.ident, idx, ident_fb), reasons=_rows(held.reasons, idx, reasons_fb))


def _holding_rejected(solver, design: Design, first: Stage, held: Stage) -> np.ndarray:
    """(U,) the likelihood-ratio test of the held fit against the all-free one rejects it."""
    q = (design.free & ~held.free).sum(axis=1)
    if not q.any():
        return np.zeros(len(q), dtype=bool)
    from ._quantiles import chi2_ppf

    units, opts, out_a = solver.units, solver.opts, first.out
    la = _robust_loss(exact_residuals(units, out_a["theta"], opts)[0], held.sigma, opts)
    lb = _robust_loss(exact_residuals(units, held.out["theta"], opts)[0], held.sigma, opts)
    s2 = np.maximum(out_a["psi2"] / np.maximum(design.n_valid - design.free.sum(1)
                                               - design.n_off, 1)
                    / np.maximum(out_a["dpsi_mean"], 1e-3) ** 2, 1e-12)
    stat = 2.0 * (lb - la) / s2
    return (q > 0) & (stat > chi2_ppf(0.999, np.maximum(q, 1)))


def _rows(a, idx, rows):
    """A copy of ``a`` with rows ``idx`` replaced by ``rows``."""
    a = a.copy()
    a[idx] = rows
    return a


def rejudge(solver: BatchSolver, stage: Stage) -> Stage:
    """Identification judged again where partial pooling and the held values' posterior
    means moved the free values: a value pooled past the last trial (b3 at 60.7 deg, no
    trial beyond 58.9) is not written as identified, and one without curvature there has
    no interval."""
    reasons = stage.reasons.copy()
    ident = stage.ident & judge_identified(solver.units, stage.theta, stage.std, stage.free,
                                           reasons)
    return dataclasses.replace(stage, ident=ident, reasons=reasons)


def verdict(solver: BatchSolver, stage: Stage, unc: Intervals, *, level, pooling, info,
            table, recordings) -> FitResult:
    """The :class:`FitResult` of the fit: a failed unit identifies nothing; an estimate
    outside :data:`HUMAN_RANGE` is flagged, never replaced; residuals of the exact model."""
    units, free, theta = solver.units, stage.free, unc.theta
    resid, _, offsets = exact_residuals(units, theta, solver.opts)
    with np.errstate(all="ignore"):
        rms = np.sqrt(np.nanmean(resid ** 2, axis=(1, 2)))
    return FitResult(
        level=level, pooling=pooling, ids=list(units.ids), theta=theta, std=unc.std,
        ci_low=unc.lo, ci_high=unc.hi, identified=unc.ident & free & ~unc.failed[:, None],
        prior=stage.prior, sigma_deg=stage.sigma, n_trials=np.asarray(units.n_trials),
        converged=np.asarray(unc.out["converged"], bool), rms_deg=rms, offsets_deg=offsets,
        info=info, units=units, group_of=dict(zip(units.ids, units.group)),
        options=solver.opts, fold_torso=units.fold, endpoints=table, recordings=recordings,
        notes=list(stage.notes + unc.notes), free=free, reasons=unc.reasons,
        failed=unc.failed,
        out_of_range=free & ((theta < HUMAN_RANGE[:, 0]) | (theta > HUMAN_RANGE[:, 1])),
        held_rejected=stage.held_rejected, profile=unc.profile, refitted=unc.refitted,
        std_data=unc.std_data, sandwich_ratio=unc.inflate, interval_dof=unc.var_dof,
        held_sd=unc.held_sd, held_source=unc.held_source, held_posterior=stage.held_post)


# ---------------------------------------------------------------------------
# Losses and noise (numpy twins of the solver's).

def _robust_loss(resid, sigma, opts):
    """Sum over valid samples of rho(r / sigma) (numpy twin of the solver's loss)."""
    r = np.where(np.isfinite(resid), resid / sigma[:, None, :], 0.0)
    k = opts.loss_scale
    a = np.abs(r)
    if opts.loss == "huber":
        rho = np.where(a <= k, 0.5 * r * r, k * a - 0.5 * k * k)
    elif opts.loss == "cauchy":
        rho = 0.5 * k * k * np.log1p((r / k) ** 2)
    else:
        rho = 0.5 * r * r
    return rho.sum(axis=(1, 2))


def _sigma(resid, fallback=None):
    """Robust per-unit, per-channel noise sigma (1.4826 MAD), floored."""
    med = np.nanmedian(resid, axis=1, keepdims=True) if np.isfinite(resid).any() else 0.0
    with np.errstate(all="ignore"):
        mad = 1.4826 * np.nanmedian(np.abs(resid - med), axis=1)
    count = np.isfinite(resid).sum(axis=1)
    if fallback is None:
        with np.errstate(all="ignore"):
            fallback = np.nanmedian(np.where(count >= 10, mad, np.nan), axis=0)
        fallback = np.where(np.isfinite(fallback), fallback, _SIGMA_INIT_DEG)
    sig = np.where((count >= 10) & np.isfinite(mad), mad, fallback[None, :])
    return np.maximum(sig, _SIGMA_FLOOR_DEG)

