"""Share-ratio calibration: levels, partial pooling, uncertainty, identifiability.

:func:`fit_share` turns a checked endpoint table into a :class:`FitResult`:

1. *Units*: the pooled cohort, each subject, or each group; trials of a unit
   are padded to a shape bucket (so repeated fits reuse the compile).
2. *Identifiability by design*: a parameter is fitted only when the data can
   inform it (enough trials on both sides of the paper's breakpoint, the
   channels that carry it measured); otherwise it is held at the prior (the
   paper's value, or the group's under partial pooling) and marked
   ``identified = false``.
3. One batched solve: grid start, then an annealed robust (Huber) fit; the
   per-unit, per-channel noise sigma (1.4826 x MAD of the residuals) is
   re-estimated after every temperature stage and the residuals are whitened
   by it (so the eye tracker and the mocap get their own weights), with a
   final polish at the last temperature and the final sigmas.
4. Partial pooling (``pooling="partial"``): per group, ``mu`` is the median of
   the identified subject estimates and ``tau^2`` the spread left after their
   own standard errors (method of moments, floored); a second batched solve
   refits every subject with prior residuals ``(theta - mu) / tau``.
5. Uncertainty: Gauss-Newton covariance ``s^2 (J^T J)^-1`` of the whitened,
   robust residuals at the optimum, with ``J`` taken directly with respect to
   the natural parameters (the delta method applied to the raw-space
   covariance, without its breakdown when a weight sits at 0 or 1), ``s^2``
   the residual variance per degree of freedom; 95% intervals
   ``theta +- t std`` (weights clipped to [0, 1]), ``t`` the 97.5% point of Student's t
   with the degrees of freedom of the channel noise estimates behind ``std``; held values
   at their posterior mean given the unit's data where the data resolve it. A parameter whose
   standard error exceeds ``unidentified_std`` is also reported as not
   identified. ``bootstrap=B`` adds a parametric bootstrap (B refits of data
   simulated from the fit with the estimated noise; percentile intervals).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field

import numpy as np
import pandas as pd

from gazeshare.model import (PITCH_CHANNELS, YAW_CHANNELS, Params, ShareParams, channel_index,
                             paper_params)

from . import _batched
from . import _layout as L
from . import _solver as S
from ._exact import exact_channels
from ._layout import (HUMAN_RANGE, N_PARAMS, PARAM_LABELS, PARAMETERS, TAU_FLOOR,
                      UNIDENTIFIED_STD, Z95)
from ._tables import TableInfo

MIN_TRIALS_SIDE = 3
_SIGMA_FLOOR_DEG = 0.05
_SIGMA_INIT_DEG = 2.0
CHUNK_UNITS = 32
FAILED_GAP = 1.0
"""A unit whose final Gauss-Newton gap (the whitened loss decrease a step still offers)
exceeds this is reported as failed: its estimate may be a standard error or more from
the optimum."""
_BUCKETS = (8, 16, 32, 48, 64, 96, 128, 160, 192, 224, 256, 320, 384, 448, 512, 640, 768, 1024,
            1536, 2048, 3072, 4096)


def _bucket(n):
    for b in _BUCKETS:
        if n <= b:
            return b
    return int(np.ceil(n / 2048) * 2048)


@dataclass
class UnitData:
    """Trials of each unit, padded: arrays with leading axis = unit."""

    ids: list
    yaw: np.ndarray  # (U, N)
    pitch: np.ndarray
    importance: np.ndarray
    obs: np.ndarray  # (U, N, 7) NaN where missing
    n_trials: np.ndarray  # (U,)
    group: list  # group of each unit ("" for pooled/group units)
    subjects: list  # subjects in each unit
    fold: bool = False  # no torso columns: head is head + torso
    pad_units: int = 0  # pad the unit axis to at least this (compile reuse)

    @property
    def valid(self):
        return np.isfinite(self.obs)

    @property
    def measured_trials(self):
        """``(yaw, pitch)``, each (U, N) bool: the trials with a yaw (pitch) channel
        measured, padding excluded."""
        valid = self.valid
        trial = np.arange(valid.shape[1])[None, :] < np.asarray(self.n_trials)[:, None]
        yaw = channel_index(*YAW_CHANNELS)
        pitch = channel_index(*PITCH_CHANNELS)
        return valid[..., yaw].any(-1) & trial, valid[..., pitch].any(-1) & trial

    def axis(self, name):
        """``(|angle|, measured)``, each (U, N): the target angle of axis ``name`` ("yaw"
        or "pitch") and the trials with a channel of that axis measured."""
        yaw_ok, pitch_ok = self.measured_trials
        return (np.abs(self.yaw), yaw_ok) if name == "yaw" else (np.abs(self.pitch), pitch_ok)

    def trials_beside(self, value):
        """``(below, above)``, each (U, P) int: the measured trials whose |yaw| (for b1-b4)
        or |pitch| (c1, c2) lies below / above each breakpoint of ``value`` (U, P); 0 for
        the weights."""
        below = np.zeros((len(self.ids), N_PARAMS), dtype=int)
        above = np.zeros((len(self.ids), N_PARAMS), dtype=int)
        for k in np.flatnonzero(L.IS_BREAKPOINT):
            a, ok = self.axis(L.AXIS[k])
            v = np.asarray(value, dtype=float)[:, k][:, None]
            below[:, k] = ((a < v) & ok).sum(axis=1)
            above[:, k] = ((a > v) & ok).sum(axis=1)
        return below, above


@dataclass
class FitResult:
    """Calibrated share parameters for every unit, with uncertainty.

    ``theta`` (U, 8) natural parameters in the order of :data:`PARAM_LABELS`
    (weights clipped to [0, 1]); ``std``, ``ci_low``, ``ci_high`` the same shape
    (NaN where not identified); ``identified`` (U, 8) bool; ``prior`` (U, 8) the
    value a non-identified parameter keeps; ``sigma_deg`` (U, 7) the estimated
    noise per channel (:data:`gazeshare.fitting.CHANNELS`).
    """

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
    timing: object = None
    notes: list = field(default_factory=list)
    inputs: list = field(default_factory=list)
    group_stats: object = None  # fitting._groups.GroupStats (calibrate: subject / group level)
    free: np.ndarray | None = None  # (U, 8) fitted (True) or held at the prior (False)
    reasons: np.ndarray | None = None  # (U, 8) why a parameter is not identified ("" if it is)
    failed: np.ndarray | None = None  # (U,) the fit failed: nothing is written as fitted
    out_of_range: np.ndarray | None = None  # (U, 8) fitted outside HUMAN_RANGE (flagged)
    held_rejected: np.ndarray | None = None  # (U,) holding at the prior contradicts the data
    goodness: list = field(default_factory=list)  # per unit: provenance.goodness_of_fit

    def index(self, unit) -> int:
        return self.ids.index(unit)

    def share_params(self, unit) -> ShareParams:
        t = self.theta[self.index(unit)]
        return L.share_params(t, as_float=True)

    def params(self, unit) -> Params:
        """The unit's full :class:`Params`: fitted share (and timing, if fitted), paper rest."""
        p = paper_params().replace(share=self.share_params(unit))
        if self.timing is not None and unit in self.timing.ids:
            p = p.replace(transition=self.timing.transition_params(unit))
        return p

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
        if self.timing is not None and unit in self.timing.ids:
            out.update(self.timing.uncertainty(unit))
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
# Units.

def build_units(endpoints: pd.DataFrame, by: str, pad_trials: int | None = None) -> UnitData:
    """Group a checked endpoint table into padded units (pooled / subject / group)."""
    if by not in ("pooled", "subject", "group"):
        raise ValueError(f"by must be 'pooled', 'subject' or 'group', got {by!r}")
    df = endpoints
    if by == "pooled":
        keys = np.zeros(len(df), dtype=np.int64)
        ids = ["pooled"]
    else:
        col = df[by].astype(str).to_numpy()
        ids = list(pd.unique(col))
        keys = pd.Categorical(col, categories=ids).codes.astype(np.int64)
    order = np.argsort(keys, kind="stable")
    keys_s = keys[order]
    counts = np.bincount(keys_s, minlength=len(ids))
    n = _bucket(int(counts.max()))
    if pad_trials is not None:
        n = max(n, int(pad_trials))
    u_count = len(ids)
    pos = np.arange(len(order)) - np.repeat(np.cumsum(counts) - counts, counts)
    yaw = np.zeros((u_count, n))
    pitch = np.zeros((u_count, n))
    imp = np.ones((u_count, n))
    obs = np.full((u_count, n, S.N_CHANNELS), np.nan)
    yaw[keys_s, pos] = df["target_yaw_deg"].to_numpy()[order]
    pitch[keys_s, pos] = df["target_pitch_deg"].to_numpy()[order]
    imp[keys_s, pos] = df["importance_scale"].to_numpy()[order]
    obs[keys_s, pos] = df[list(S.CHANNELS)].to_numpy(dtype=float)[order]
    subj = df["subject"].astype(str).to_numpy()
    grp = df["group"].astype(str).to_numpy()
    subjects = [list(pd.unique(subj[keys == u])) for u in range(u_count)]
    if by == "subject":
        group = [str(grp[keys == u][0]) for u in range(u_count)]
    elif by == "group":
        group = list(ids)
    else:
        group = [""]
    return UnitData(ids=ids, yaw=yaw, pitch=pitch, importance=imp, obs=obs,
                    n_trials=counts, group=group, subjects=subjects)


def _measured(units: UnitData, *channels) -> np.ndarray:
    """(U,) bool: every one of ``channels`` (names) has a measured sample in the unit."""
    valid = units.valid
    return np.logical_and.reduce([valid[..., S.CHANNELS.index(c)].any(-1) for c in channels])


def _any_measured(units: UnitData, channels) -> np.ndarray:
    """(U,) bool: at least one of ``channels`` (names) has a measured sample in the unit."""
    return np.logical_or.reduce([_measured(units, c) for c in channels])


_NO_TORSO = "no torso measured: head and torso shares cannot be told apart"
YAW_SHARE_CHANNELS = tuple(c for c in YAW_CHANNELS if c != "root_yaw_deg")


def _informed(units: UnitData, fold_torso: bool):
    """Per parameter label, ``(informed (U,) bool, reason where not)``: which measured
    channels the parameter's formula needs (b3 splits head from torso, beta weighs the
    head against the torso; the other breakpoints need their axis, alpha either)."""
    yaw = _any_measured(units, YAW_SHARE_CHANNELS)
    pitch = _any_measured(units, PITCH_CHANNELS)
    head_torso = _measured(units, "head_yaw_deg", "torso_yaw_deg")
    head_torso_p = _measured(units, "head_pitch_deg", "torso_pitch_deg")
    none = np.zeros_like(yaw)
    on_yaw, on_pitch = (yaw, "no yaw channel measured"), (pitch, "no pitch channel measured")
    return {"b1_deg": on_yaw, "b2_deg": on_yaw, "b4_deg": on_yaw,
            "b3_deg": (none, _NO_TORSO) if fold_torso else (yaw & head_torso,
                                                            "head or torso yaw not measured"),
            "c1_deg": on_pitch, "c2_deg": on_pitch, "alpha": (yaw | pitch, ""),
            "beta": (none, _NO_TORSO) if fold_torso else (head_torso | head_torso_p,
                                                          "head or torso not measured")}


def design_free(units: UnitData, fold_torso: bool, reasons=None) -> np.ndarray:
    """(U, P) bool: which parameters the measured channels of each unit can inform.

    Only the channels are judged here (whether the data can inform a parameter at
    all); whether this unit's trials constrain it is judged after the fit
    (:func:`judge_identified`). ``reasons``: an optional (U, P) object array that
    receives the reason of every parameter that is not free.
    """
    informed = _informed(units, fold_torso)
    free = np.zeros((len(units.ids), N_PARAMS), dtype=bool)
    why = np.full(free.shape, "", dtype=object)
    for k, p in enumerate(PARAMETERS):
        ok, reason = informed[p.label]
        free[:, k] = ok
        why[~ok, k] = reason
    if reasons is not None:
        reasons[...] = np.where(free, reasons, why)
    return free


WEIGHT_REGIONS = {
    "alpha": ("<", "b2_deg", "c2_deg", "where the eye takes a share (|yaw| < b2 or |pitch| < c2)"),
    "beta": (">", "b1_deg", "c1_deg", "where the head takes a share (|yaw| > b1 or |pitch| > c1)"),
}
"""Where each weight acts (its formula, eq. 3-8): below (``<``) or above (``>``) a yaw and a
pitch breakpoint, and the region's description."""


def _side_rule(axes, i, k, theta, n_below, n_above):
    """Why breakpoint ``k`` of unit ``i`` is not constrained by the trials ("" if it is):
    :data:`MIN_TRIALS_SIDE` measured trials on each side, and one inside its ramp.
    ``axes``: axis name -> ``(|angle|, measured)`` (:meth:`UnitData.axis`)."""
    a, ok = axes[L.AXIS[k]]
    a, ok = a[i], ok[i]
    v = float(theta[i, k])
    below, above = int(n_below[i, k]), int(n_above[i, k])
    amax = float(a[ok].max()) if ok.any() else 0.0
    if above == 0:
        return f"no trial beyond {amax:.0f} deg"
    if above < MIN_TRIALS_SIDE:
        return f"only {above} trial(s) beyond the fitted {v:.1f} deg"
    if below < MIN_TRIALS_SIDE:
        return f"only {below} trial(s) with |{L.AXIS[k]}| below the fitted {v:.1f} deg"
    # the ramp this breakpoint bounds must hold a trial: with none between the pair, only
    # the gap between two trials is known, not where in it each lies
    pair = L.partner(k)
    lo_v, hi_v = sorted((v, float(theta[i, pair])))
    if not ((a > lo_v) & (a < hi_v) & ok).any():
        return (f"no trial between {PARAM_LABELS[min(k, pair)]} and "
                f"{PARAM_LABELS[max(k, pair)]} ({lo_v:.1f}-{hi_v:.1f} deg, the ramp they bound)")
    return ""


def _region_rule(axes, i, k, theta):
    """Why weight ``k`` of unit ``i`` is not constrained ("" if it is): fewer than
    :data:`MIN_TRIALS_SIDE` measured trials where it acts (:data:`WEIGHT_REGIONS`)."""
    side, by_yaw, by_pitch, region = WEIGHT_REGIONS[PARAM_LABELS[k]]
    n = 0
    for axis, label in (("yaw", by_yaw), ("pitch", by_pitch)):
        a, ok = axes[axis]
        edge = theta[i, L.INDEX[label]]
        n += int((((a[i] < edge) if side == "<" else (a[i] > edge)) & ok[i]).sum())
    return f"fewer than {MIN_TRIALS_SIDE} trials {region}" if n < MIN_TRIALS_SIDE else ""


def _interval_rule(k, v, sd):
    """Why parameter ``k`` at ``v`` with standard error ``sd`` is not identified by its
    interval ("" if it is): finite, narrower than :data:`UNIDENTIFIED_STD` x 1.96, and for a
    breakpoint inside its axis."""
    p = PARAMETERS[k]
    if not np.isfinite(sd) or sd <= 1e-9:
        return "the data do not bound it (no curvature of the fit along it)"
    if sd > UNIDENTIFIED_STD[k]:
        return f"95% interval wider than +-{Z95 * UNIDENTIFIED_STD[k]:.3g}{p.suffix}"
    if L.IS_BREAKPOINT[k] and (v - Z95 * sd <= 0.0 or v + Z95 * sd >= L.SIDE_LIMIT[k]):
        return f"95% interval reaches outside 0-{L.SIDE_LIMIT[k]:.0f} deg"
    return ""


def judge_identified(units: UnitData, theta, std, free, reasons):
    """Identified = this unit's data constrain the parameter (docs/calibration.md):
    the 95% interval is finite, narrower than :data:`UNIDENTIFIED_STD` x 1.96 and
    inside 0-180 deg (0-90 for pitch), and at least :data:`MIN_TRIALS_SIDE` measured
    trials lie on each side of a fitted breakpoint (in the region a weight acts on).
    Returns the (U, P) bool array and writes the reason of every failure into
    ``reasons`` (U, P) object array (kept where already set)."""
    ident = np.array(free, dtype=bool, copy=True)
    n_below, n_above = units.trials_beside(theta)
    axes = {name: units.axis(name) for name in ("yaw", "pitch")}
    for i, k in zip(*np.nonzero(free)):
        why = (_side_rule(axes, i, k, theta, n_below, n_above) if L.IS_BREAKPOINT[k]
               else _region_rule(axes, i, k, theta))
        why = why or _interval_rule(k, float(theta[i, k]), float(std[i, k]))
        if why:
            ident[i, k] = False
            if not reasons[i, k]:
                reasons[i, k] = why
    return ident


# ---------------------------------------------------------------------------
# Solving.

def _pad_units(arrs, u_pad):
    out = []
    for a in arrs:
        if a.shape[0] == u_pad:  # nothing to pad (np.pad would copy it all)
            out.append(a)
            continue
        pad = [(0, u_pad - a.shape[0])] + [(0, 0)] * (a.ndim - 1)
        out.append(np.pad(a, pad, mode="edge") if a.shape[0] else a)
    return out


def _run(units, free, prior_theta, inv_sigma, mu, prior_isd, starts_theta, opts,
         chunk_units=None):
    """One batched solve; returns numpy dict for the real units. ``chunk_units``: units
    per compiled call (default :data:`CHUNK_UNITS`)."""
    u = len(units.ids)
    # Unit axis: multiples of 8 up to one chunk (few shapes, little padding), then
    # whole chunks.
    u_pad = max(units.pad_units or 1, -(-u // 8) * 8 if u > 1 else 1)
    valid = units.valid
    w = valid.astype(float)
    obs = np.where(valid, units.obs, 0.0)
    fixed = np.asarray(prior_theta, dtype=float)
    starts = S.raw_from_theta(starts_theta, free[:, None, :], fixed[:, None, :])  # (U, K, 8)
    # One start (a warm start, a profile refit) is annealed as it is; several are ranked
    # first. The start axis is padded (repeating the last: the ranking keeps the first of
    # equal losses) to the fit's count, so both run one compiled program (_solver.schedule).
    sched = _batched.host_arrays(S.schedule(opts, grid=starts.shape[1] > 1))
    k_pad = S.start_count(starts.shape[1])
    starts = np.pad(starts, [(0, 0), (0, k_pad - starts.shape[1]), (0, 0)], mode="edge")
    fold = np.full(u, float(units.fold))
    arrs = [units.yaw, units.pitch, units.importance, obs, w, inv_sigma, mu, prior_isd, fold,
            free, fixed, starts]
    arrs = _pad_units(arrs, u_pad)
    if u_pad > u:  # padding units carry no data
        arrs[4][u:] = 0.0
    # Large fits go in chunks of CHUNK_UNITS units (one compiled shape for any cohort
    # size; a unit that needs many steps only holds up its own chunk). With several JAX
    # devices, one call takes one chunk per device (gazeshare.fitting._batched).
    chunk = min(u_pad, chunk_units or CHUNK_UNITS)
    step = chunk * (_batched.unit_multiple() if u_pad > chunk else 1)
    outs = []
    for lo in range(0, u_pad, step):
        sl = [a[lo:lo + step] for a in arrs]
        if sl[0].shape[0] < step:  # last call: pad with data-free units
            n_real = sl[0].shape[0]
            sl = _pad_units(sl, step)
            sl[4][n_real:] = 0.0
        sl = _batched.host_arrays(sl)
        outs.append(_batched.call("solve_units", S.solve_scheduled,
                                  (sl[11], S.SolveData(*sl[:9]), sl[9], sl[10], sched),
                                  static={"opts": S.program(opts)}, per_device=chunk))
    outs = [S.unpack(o) for o in _batched.fetch(outs)]
    return {k: np.concatenate([o[k] for o in outs])[:u] for k in outs[0]}


def _residuals(units, theta, opts):
    """Residuals (model - measured + offset; NaN where not measured) of the exact model,
    the model channels and the per-channel offsets (the mean residual of each channel)."""
    pred = exact_channels(theta, units.yaw, units.pitch, units.importance, units.fold)
    resid = np.where(units.valid, pred - units.obs, np.nan)
    offsets = np.zeros((len(units.ids), S.N_CHANNELS))
    if opts.fit_offsets:
        # channels with no finite residual (e.g. torso in an eye+head table) get no offset
        finite = np.isfinite(resid)
        total = np.where(finite, resid, 0.0).sum(axis=1)
        offsets = np.where(finite.any(axis=1), -total / np.maximum(finite.sum(axis=1), 1), 0.0)
        resid = resid + offsets[:, None, :]
    return resid, pred, offsets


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


def _covariance(out, free, n_valid, n_offsets=0):
    """Standard errors (U, 8) over the free parameters; NaN elsewhere.

    Huber's M-estimator covariance: ``s^2 (J^T J)^-1`` with ``J`` the Jacobian of
    the whitened residuals (before the robust loss) and ``s^2 = [sum psi^2 / (n - p)]
    / mean(psi')^2``; with a prior (partial pooling) its information ``1/tau^2`` is
    added to ``J^T J / s^2``.
    """
    u = free.shape[0]
    std = np.full((u, N_PARAMS), np.nan)
    n_off = np.broadcast_to(np.asarray(n_offsets), (u,))
    for i in range(u):
        f = free[i]
        p = int(f.sum())
        if p == 0:
            continue
        dof = max(int(n_valid[i]) - p - int(n_off[i]), 1)
        m = max(float(out["dpsi_mean"][i]), 1e-3)
        s2 = float(out["psi2"][i]) / dof / m ** 2
        info = out["jtj_data"][i][np.ix_(f, f)] / max(s2, 1e-12) + np.diag(
            out["prior_info"][i][f])
        try:
            cov = np.linalg.inv(info)
        except np.linalg.LinAlgError:
            cov = np.linalg.pinv(info)
        # a parameter with no information at all (no trial where it acts, no prior) has no
        # standard error; the pseudo-inverse gives it rounding noise (0, or +-1e-34 from
        # the SVD), whose sign would otherwise decide whether it counts as flat
        d = np.where(np.diag(info) > 0, np.diag(cov), np.nan)
        std[i, f] = np.sqrt(np.where(d > 0, d, np.nan))
    return std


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
            med, t2, _ = _between_spread(theta[sel, k], std[sel, k], k)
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


def _held_variance(out, free, n_valid, n_off, held_sd):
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


def _critical_value(dof):
    """The two-sided 95% point of Student's t with ``dof`` (U, 8) degrees of freedom
    (the normal 1.96 where ``dof`` is not finite)."""
    from ._quantiles import t_ppf

    dof = np.asarray(dof, dtype=float)
    ok = np.isfinite(dof)
    crit = np.full(dof.shape, Z95)
    crit[ok] = t_ppf(0.975, np.maximum(dof[ok], 1.0))
    return crit


def _intervals(theta, std, crit=Z95):
    return L.clip_interval(theta - crit * std, theta + crit * std)


def fit_share(table, *, by: str = "subject", pooling: str | None = None, info=None,
              options: S.SolverOptions | None = None, starts=None, bootstrap: int = 0,
              seed: int = 0, pad_trials: int | None = None,
              pad_units: int | None = None, intervals: str = "profile",
              goodness: bool = True) -> FitResult:
    """Fit the share parameters of eq. 3-8 to a measurement table.

    ``table``: a checked endpoint frame, a raw frame (checked here), or a
    recording frame (settled poses extracted, see
    :func:`gazeshare.fitting.settled_endpoints`). ``by``: ``"pooled"``,
    ``"subject"`` or ``"group"``. ``pooling``: ``"none"`` or ``"partial"``
    (subjects shrunk toward their group; default ``"partial"`` for
    ``by="subject"``). ``starts``: (K, 8) starting points in natural units
    (default :data:`gazeshare.fitting.DEFAULT_STARTS`). ``bootstrap``: number of
    parametric bootstrap refits (percentile intervals replace the Gauss-Newton
    ones). ``pad_trials`` / ``pad_units``: pad to at least this many trials per
    unit / units, so that fits of different sizes share one compiled solver
    (padding carries zero weight). ``intervals``: ``"profile"`` (profile likelihood,
    the default) or ``"wald"`` (Gauss-Newton). ``goodness=False`` skips the model check
    (``result.goodness`` stays empty; for a fit whose verdicts nobody reads, as the group
    statistics' unpooled fit). Returns a :class:`FitResult`.
    """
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
                             "(the last 0.3 s still moves faster than 10 deg/s)")
    pooling = pooling or ("partial" if by == "subject" else "none")
    if pooling not in ("none", "partial"):
        raise ValueError(f"pooling must be 'none' or 'partial', got {pooling!r}")
    if pooling == "partial" and by != "subject":
        pooling = "none"  # only subjects are pooled toward groups
    opts = options or S.SolverOptions()
    units = build_units(table, by, pad_trials)
    units.fold = bool(info.fold_torso)
    units.pad_units = int(pad_units or 0)
    u = len(units.ids)
    starts_theta = np.asarray(S.DEFAULT_STARTS if starts is None else starts, dtype=float)
    starts_u = np.broadcast_to(starts_theta, (u,) + starts_theta.shape)
    reasons = np.full((u, N_PARAMS), "", dtype=object)
    free0 = design_free(units, units.fold, reasons)
    paper = np.tile(L.PAPER_THETA, (u, 1))
    zeros = np.zeros((u, N_PARAMS))
    valid = units.valid
    n_valid = valid.sum(axis=(1, 2))
    n_off = valid.any(axis=1).sum(axis=1) if opts.fit_offsets else np.zeros(u, dtype=int)
    notes = list(info.notes) if info is not None else []

    # Pass A: every parameter the channels can inform is free.
    inv_sigma = np.full((u, S.N_CHANNELS), 1.0 / _SIGMA_INIT_DEG)
    out_a = _run(units, free0, paper, inv_sigma, zeros, zeros, starts_u, opts)
    if not opts.estimate_sigma:
        resid, _, _ = _residuals(units, out_a["theta"], opts)
        out_a = _run(units, free0, paper, 1.0 / _sigma(resid), zeros, zeros,
                     _warm(out_a["theta"], starts_u), opts)
        out_a["sigma"] = _sigma(_residuals(units, out_a["theta"], opts)[0])
    sigma = out_a["sigma"]
    std_a = _covariance(out_a, free0, n_valid, n_off)
    reasons_a = reasons.copy()
    ident_a = judge_identified(units, out_a["theta"], std_a, free0, reasons_a)

    # Pass B (and C): what this unit's data do not identify is held at the prior in the
    # solve itself, so the file's values are the ones that produced its residuals.
    out, free, std, reasons = out_a, free0, std_a, reasons_a
    prior_theta = paper
    ident = ident_a
    for _ in range(2):
        if np.array_equal(ident, free):
            break
        free = free & ident
        out = _run(units, free, prior_theta, 1.0 / sigma, zeros, zeros,
                   _warm(np.where(free, out["theta"], prior_theta), starts_u), opts)
        std = _covariance(out, free, n_valid, n_off)
        reasons = reasons.copy()  # a parameter once held stays held, with its reason
        ident = judge_identified(units, out["theta"], std, free, reasons)
    # A free parameter that still fails the check keeps its fitted value (it produced
    # the residuals), flagged not identified, without an interval.

    # Holding at the prior must not contradict the data: where the held fit is
    # rejected against the all-free fit (likelihood ratio, p < 0.001), the all-free
    # fit is reported, its unidentified values flagged (they are one-sided bounds).
    held_rejected = np.zeros(u, dtype=bool)
    q = (free0 & ~free).sum(axis=1)
    if q.any():
        from ._quantiles import chi2_ppf

        la = _robust_loss(_residuals(units, out_a["theta"], opts)[0], sigma, opts)
        lb = _robust_loss(_residuals(units, out["theta"], opts)[0], sigma, opts)
        s2 = np.maximum(out_a["psi2"] / np.maximum(n_valid - free0.sum(1) - n_off, 1)
                        / np.maximum(out_a["dpsi_mean"], 1e-3) ** 2, 1e-12)
        stat = 2.0 * (lb - la) / s2
        held_rejected = (q > 0) & (stat > chi2_ppf(0.999, np.maximum(q, 1)))
        if held_rejected.any():
            # Refit those units with every parameter free that the data bear on at all
            # (finite curvature in pass A); a direction with no curvature (no trial
            # anywhere it acts) stays at the prior rather than at an arbitrary value.
            m = held_rejected
            flat = ~np.isfinite(std_a) | (std_a > 10.0 * UNIDENTIFIED_STD)
            free_fb = free0 & ~flat
            idx = np.nonzero(m)[0]
            sub = _subset_units(units, idx)
            out_fb = _run(sub, free_fb[idx], prior_theta[idx], 1.0 / sigma[idx], zeros[idx],
                          zeros[idx], _warm(np.where(free_fb, out_a["theta"], prior_theta)[idx],
                                            starts_u[idx]), opts)
            std_fb = _covariance(out_fb, free_fb[idx], n_valid[idx], n_off[idx])
            reasons_fb = reasons_a[idx].copy()
            ident_fb = judge_identified(sub, out_fb["theta"], std_fb, free_fb[idx], reasons_fb)
            for key in out:
                arr = np.array(out[key], copy=True)
                arr[idx] = out_fb[key]
                out[key] = arr
            free = free.copy()
            free[idx] = free_fb[idx]
            std = std.copy()
            std[idx] = std_fb
            ident = ident.copy()
            ident[idx] = ident_fb
            reasons = reasons.copy()
            reasons[idx] = reasons_fb
            for j, i in enumerate(idx):
                for k in np.nonzero(free_fb[i] & ~ident_fb[j])[0]:
                    reasons[i, k] += ("; holding it at the paper's value is rejected by the "
                                      "data (likelihood ratio, p < 0.001), so the fitted value "
                                      "is written")

    group_of = dict(zip(units.ids, units.group))
    mu_p, isd_p = zeros, zeros
    if pooling == "partial":
        mu, tau, unresolved = _group_prior(out["theta"], std, ident, units.group)
        has_mu = np.isfinite(mu)
        isd = np.where(np.isfinite(tau) & has_mu & free, 1.0 / np.maximum(tau, 1e-9), 0.0)
        # held parameters take the group's value where the group has one
        prior_theta = np.where(~free & has_mu & ~held_rejected[:, None], mu, prior_theta)
        warm = _warm(np.where(free, out["theta"], prior_theta), starts_u)
        mu_p, isd_p = np.where(has_mu, mu, 0.0), isd
        out = _run(units, free, prior_theta, 1.0 / sigma, mu_p, isd_p, warm, opts)
        std = _covariance(out, free, n_valid, n_off)
        for i, k in zip(*np.nonzero(~free & has_mu & ~held_rejected[:, None])):
            reasons[i, k] += "; held at its group's median"
        notes.append("partial pooling: each subject is shrunk toward its group's median "
                     "(prior width tau per parameter from the between-subject spread)")
        if unresolved:
            by_group = {}
            for g, j in unresolved:
                by_group.setdefault(g, []).append(PARAM_LABELS[j])
            names = "; ".join(f"{g} {', '.join(ks)}" for g, ks in by_group.items())
            notes.append("partial pooling: not shrunk, because the between-subject spread is "
                         "not resolved above the subjects' own standard errors (it would pull "
                         f"each subject more than halfway to the group's median): {names}")

    # A held value is an assumption; this unit's data still say where in its spread it
    # lies (the loss is flat on one side of a breakpoint with few trials, not everywhere).
    held_post = np.zeros((u, N_PARAMS), dtype=bool)  # held at a posterior mean
    pop_sd = np.full((u, N_PARAMS), np.nan)  # held values' spread from the population model
    # So too where holding at the paper's values was rejected: the parameters that stayed
    # held there (no curvature at the all-free optimum) are no better known at the paper's
    # value than anywhere else, and the population model is what says where they lie.
    held_now = free0 & ~free
    if held_now.any():
        from ._population import held_population
        from ._profile import held_posterior

        th0 = np.array(out["theta"], dtype=float)
        hsd, _ = held_spread(th0, std, ident, free, prior_theta)
        inv_fit = 1.0 / np.asarray(out.get("sigma", sigma), dtype=float)
        # the free units' likelihoods too, for the population model below (the identifying
        # ones are selected by their values, so a Gaussian at each estimate would bias its
        # centre; a free one that the check declined still bounds its value)
        probe = free & held_now.any(axis=0)[None, :] & np.isfinite(std) & (std > 0)
        pm, grids = held_posterior(_run, units, _subset_units, th0, free, held_now,
                                   prior_theta, hsd, inv_fit, mu_p, isd_p, out, n_valid,
                                   n_off, opts, probe=probe, probe_sd=std,
                                   min_side=MIN_TRIALS_SIDE)

        def population(pm, grids):
            # ... and where every unit of the fit together says where the population lies,
            # the held value is its mean under that (hierarchical) model instead
            pop_mean, pop_sd_all, pop_summary = held_population(
                grids, th0, std, ident, free, HUMAN_RANGE, TAU_FLOOR, MIN_POOL_SUBJECTS)
            pop = np.isfinite(pop_mean) & held_now
            pop &= ~_order_broken(np.where(pop, pop_mean,
                                           np.where(np.isfinite(pm), pm, prior_theta)),
                                  free, th0)[:, None]
            return np.where(pop, pop_mean, pm), pop, pop_sd_all, pop_summary

        pm_unit = pm  # each unit's own posterior means, before the population model
        pm, pop, pop_sd_all, pop_summary = population(pm, grids)
        # Each held value's likelihood was read with the unit's other held values at the
        # prior. Where two of one chain moved (b1 and b2 held together, the paper's 15 and
        # 30 for a subject whose ramp lies at 9-21 deg), each is read once more with its
        # partner at its new value.
        moved = np.isfinite(pm) & held_now
        pair = np.zeros(u, dtype=bool)
        for chain in L.CHAINS:
            pair |= moved[:, list(chain)].sum(axis=1) >= 2
        if pair.any():
            again = held_now & pair[:, None]
            pm2, grids2 = held_posterior(_run, units, _subset_units, th0, free, again,
                                         prior_theta, hsd, inv_fit, mu_p, isd_p, out, n_valid,
                                         n_off, opts, others=np.where(moved, pm, prior_theta),
                                         min_side=MIN_TRIALS_SIDE)
            grids = {key: v for key, v in grids.items() if not again[key]}
            grids.update(grids2)
            pm, pop, pop_sd_all, pop_summary = population(np.where(again, pm2, pm_unit), grids)
        pop_sd = np.where(pop, pop_sd_all, np.nan)
        for k, (c, c_sd, t, n_f, n_h) in pop_summary.items():
            if pop[:, k].any():
                notes.append(f"held {PARAM_LABELS[k]}: population model from {n_f} unit(s) that "
                             f"fit it and {n_h} that hold it: centre {c:.3g} +- {c_sd:.2g}, "
                             f"between-unit SD {t:.2g}")
        moved = np.isfinite(pm) & held_now
        if moved.any():
            prior_theta = np.where(moved, pm, prior_theta)
            out = _run(units, free, prior_theta, 1.0 / sigma, mu_p, isd_p,
                       _warm(np.where(free, out["theta"], prior_theta), starts_u), opts)
            std = _covariance(out, free, n_valid, n_off)
            held_post = moved
            for i, k in zip(*np.nonzero(moved)):
                if pop[i, k]:
                    reasons[i, k] += (f"; held at {pm[i, k]:.3g}, its mean given this unit's "
                                      "data and where the other units of this fit put it "
                                      f"(population +-{pop_sd[i, k]:.2g})")
                else:
                    reasons[i, k] += (f"; held at {pm[i, k]:.3g}, its mean given this unit's "
                                      f"data and a prior of +-{hsd[i, k]:.2g} around the held "
                                      "value, inside the breakpoint order and the human range")

    # Identification was judged before the solves of partial pooling and of the held
    # values' posterior means, which move the free values: judge it again where they are
    # now, so that a value pooled past the last trial (b3 at 60.7 deg, no trial beyond
    # 58.9) is not written as identified, and one without curvature there has no interval.
    if pooling == "partial" or held_post.any():
        reasons = reasons.copy()
        ident = ident & judge_identified(units, out["theta"], std, free, reasons)

    # Intervals. When a profile fit finds a lower loss than the estimate (the solve ended
    # in a local optimum), that unit is refitted from there and everything below is
    # computed again, once, so the estimate written is the best optimum found.
    ident_in, reasons_in, std_in = ident, reasons, std
    refitted = np.zeros(u, dtype=bool)
    profile = prev_shown = None
    for attempt in (0, 1):
        ident, reasons = ident_in.copy(), reasons_in.copy()
        std = std_in
        if refitted.any():  # what the new optimum's data constrain
            r2 = reasons_in.copy()
            j2 = judge_identified(units, out["theta"], std, free, r2)
            ident[refitted] = ident_in[refitted] & j2[refitted]
            reasons[refitted] = r2[refitted]
        theta = np.array(out["theta"], dtype=float)
        failed = ~np.isfinite(theta).all(axis=1) | ~np.isfinite(out["loss"]) | (
            np.asarray(out["gap"]) > FAILED_GAP)
        # Channel noise known only from this unit's residuals: the sandwich says how much
        # wider a parameter's interval must be than the pooled scale makes it.
        from ._profile import sandwich_ratio

        fit_sigma = np.asarray(out.get("sigma", sigma), dtype=float)
        inflate, var_dof = sandwich_ratio(units, np.asarray(out["theta"], float), free,
                                          1.0 / fit_sigma, np.asarray(out["prior_info"], float),
                                          opts, opts.fit_offsets)
        inflate = np.where(np.isfinite(inflate), np.maximum(inflate, 1.0), 1.0)
        # ... and those noise sigmas, MADs of this unit's residuals, are estimates: where few
        # residuals inform a parameter, its interval takes the t quantile of their degrees of
        # freedom.
        crit = _critical_value(var_dof)
        # What the held values leave uncertain goes into the free parameters' intervals.
        std_gn = std
        std_data = std * np.sqrt(inflate)
        std = std_data
        held_sd, held_source = held_spread(theta, std, ident, free, prior_theta, pop_sd)
        held_parts = _held_variance(out, free, n_valid, n_off, held_sd)
        held_var = held_parts.sum(axis=2)
        std = np.sqrt(std ** 2 + held_var)
        # Identified means constrained by the data: not when the interval is mostly what the
        # held values leave open (more than HELD_DOMINATES x the data's own variance).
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
        shown = ident & free & ~failed[:, None]
        std = np.where(shown & np.isfinite(std), std, np.nan)
        L.clip_weights(theta)
        lo, hi = _intervals(theta, std, crit)
        lo = np.where(np.isfinite(std), lo, np.nan)
        hi = np.where(np.isfinite(std), hi, np.nan)
        prev_profile, profile = profile, None
        if intervals == "profile":
            from ._profile import profile_intervals

            # again (after a refit), only the units whose profile inputs changed: the
            # refitted ones and those whose shown parameters changed (the others' rows
            # would come out the same: every refit row is solved on its own)
            redo = np.ones(u, dtype=bool) if prev_profile is None else (
                refitted | (shown != prev_shown).any(axis=1))
            idx = np.nonzero(redo)[0]
            sub = units if redo.all() else _subset_units(units, idx)
            o_sub = out if redo.all() else {k: np.asarray(out[k])[idx]
                                            for k in ("loss", "psi2", "dpsi_mean")}
            part = profile_intervals(_run, sub, _subset_units,
                                     np.asarray(out["theta"], float)[idx], std_gn[idx],
                                     free[idx], shown[idx], prior_theta[idx],
                                     (1.0 / fit_sigma)[idx], mu_p[idx], isd_p[idx], o_sub,
                                     n_valid[idx], n_off[idx], opts, crit[idx])
            profile = part if redo.all() else prev_profile.with_rows(idx, part)
            prev_shown = shown
            pm = np.isfinite(profile.lo) & np.isfinite(profile.hi)
            z2 = Z95 ** 2 * held_var
            lo = np.where(pm, theta - np.sqrt(inflate * (theta - profile.lo) ** 2 + z2), lo)
            hi = np.where(pm, theta + np.sqrt(inflate * (profile.hi - theta) ** 2 + z2), hi)
            L.clip_interval(lo, hi)
        if attempt or profile is None:
            break
        better = _refit_better(units, out, profile, free, prior_theta, fit_sigma, mu_p, isd_p,
                               failed, opts)
        if better is None:
            break
        refitted |= better
        std_in = _covariance(out, free, n_valid, n_off)
        notes.append(f"{int(better.sum())} unit(s) refitted from a lower optimum that their "
                     "profile likelihood found (the first solve had ended in a local optimum)")
    out_of_range = free & ((theta < HUMAN_RANGE[:, 0]) | (theta > HUMAN_RANGE[:, 1]))

    resid, _, offsets = _residuals(units, theta, opts)
    with np.errstate(all="ignore"):
        rms = np.sqrt(np.nanmean(resid ** 2, axis=(1, 2)))
    result = FitResult(
        level=by, pooling=pooling, ids=list(units.ids), theta=theta, std=std, ci_low=lo,
        ci_high=hi, identified=ident & free & ~failed[:, None],  # a failed fit identifies nothing
        prior=prior_theta, sigma_deg=sigma,
        n_trials=np.asarray(units.n_trials), converged=np.asarray(out["converged"], bool),
        rms_deg=rms, offsets_deg=offsets, info=info, units=units, group_of=group_of, options=opts,
        fold_torso=units.fold,
        endpoints=table, recordings=recordings, notes=notes)
    result.free = free
    result.profile = profile
    result.refitted = refitted
    result.std_data = np.where(shown, std_data, np.nan)
    result.sandwich_ratio = inflate
    result.interval_dof = np.where(shown, var_dof, np.nan)
    result.held_sd, result.held_source = held_sd, held_source
    result.held_posterior = held_post  # held values moved to their posterior mean
    result.reasons = reasons
    result.failed = failed
    result.out_of_range = out_of_range
    result.held_rejected = held_rejected
    if goodness:
        from ._goodness import goodness_of_fit

        result.goodness = goodness_of_fit(result)
    if bootstrap:
        _bootstrap(result, int(bootstrap), seed, free, out)
    return result


BETTER_TOL = 1e-3
"""A profile fit whose loss is lower than the estimate's by more than this (whitened loss
units; a likelihood-ratio change of about 0.002) means the solve ended in a local optimum."""


def _refit_better(units, out, profile, free, prior_theta, fit_sigma, mu, isd, failed, opts):
    """Refit the units whose profile found a lower loss, from that point (exact model, the
    fit's noise weights); where the refit ends lower than the estimate, its rows replace
    the estimate's in ``out`` (in place). Returns the (U,) mask of replaced units, or None."""
    from ._profile import CHUNK_ROWS, profile_opts

    idx = np.nonzero((profile.better < -BETTER_TOL) & ~failed)[0]
    if len(idx) == 0:
        return None
    start = np.where(free[idx], profile.better_theta[idx], prior_theta[idx])
    o = _run(_subset_units(units, idx), free[idx], prior_theta[idx], 1.0 / fit_sigma[idx],
             mu[idx], isd[idx], start[:, None, :], profile_opts(opts), chunk_units=CHUNK_ROWS)
    gain = np.asarray(out["loss"], dtype=float)[idx] - np.asarray(o["loss"], dtype=float)
    ok = np.isfinite(gain) & (gain > BETTER_TOL) & np.isfinite(o["theta"]).all(axis=1)
    if not ok.any():
        return None
    take = idx[ok]
    for key in out:
        if key in o and key != "sigma":
            arr = np.array(out[key], copy=True)
            arr[take] = np.asarray(o[key])[ok]
            out[key] = arr
    mask = np.zeros(len(units.ids), dtype=bool)
    mask[take] = True
    return mask


def _order_broken(theta, free, fitted):
    """(U,) units whose breakpoints (``theta`` where held, ``fitted`` where free) are out of
    order in either chain (yaw b1 < b2 < b3 < b4, pitch c1 < c2)."""
    th = np.where(free, fitted, theta)
    bad = np.zeros(th.shape[0], dtype=bool)
    for chain in L.CHAINS:
        bad |= (np.diff(th[:, list(chain)], axis=1) < 0.999 * S._MIN_GAP).any(axis=1)
    return bad


def _subset_units(units: UnitData, idx) -> UnitData:
    """The units ``idx`` of ``units`` (same padding)."""
    pick = lambda lst: [lst[i] for i in idx]  # noqa: E731
    return dataclasses.replace(units, ids=pick(units.ids), yaw=units.yaw[idx],
                               pitch=units.pitch[idx], importance=units.importance[idx],
                               obs=units.obs[idx], n_trials=np.asarray(units.n_trials)[idx],
                               group=pick(units.group), subjects=pick(units.subjects))


def _warm(theta, starts_u):
    """Starts with the previous solution first (same shape: the compile is reused)."""
    warm = np.array(starts_u, dtype=float, copy=True)
    warm[:, 0, :] = theta
    return warm


HELD_DOMINATES = 3.0
"""A free parameter is not identified when the variance the held parameters add to it
exceeds this multiple of the variance its own data leave (its interval is then more
than twice as wide as the data alone would make it)."""

MIN_POOL_SUBJECTS = 5
"""Partial pooling needs this many subjects identifying a parameter in a group: a
between-subject spread from 2-4 subjects is too uncertain to shrink anyone by (measured:
with cohorts of 8 subjects in 3 groups and 3 deg noise, shrinking toward 2-3 subjects
dropped alpha's interval coverage to 0.60; benchmarks/bench_coverage.py)."""


def _between_spread(x, se, k):
    """Median, between-unit variance ``tau^2`` and median squared standard error of the
    estimates ``x`` (their ``se``) of parameter ``k``: the spread (1.4826 MAD; the SD under
    10 units) minus what their own standard errors explain, floored at :data:`TAU_FLOOR`."""
    med = float(np.median(x))
    spread = 1.4826 * float(np.median(np.abs(x - med)))
    if len(x) < 10:
        spread = float(np.std(x, ddof=1))
    se2 = float(np.median(se ** 2))
    return med, max(spread ** 2 - se2, TAU_FLOOR[k] ** 2), se2


def _group_prior(theta, std, ident, groups):
    """Per-unit prior mean and width from the identified estimates of its group, and the
    (group, parameter) pairs left unpooled because their spread is not resolved.

    ``tau^2`` = the group's spread minus the subjects' own squared standard errors
    (method of moments, floored), plus the uncertainty of the group median itself
    ``(tau^2 + se^2) / n``, so a subject is not shrunk toward a centre known less well
    than assumed. A parameter whose ``tau^2`` is below the subjects' median squared
    standard error is not pooled in that group (:data:`MIN_POOL_SUBJECTS` explains why):
    there the spread is the small difference of two similar numbers, each subject would
    be pulled more than halfway to the median, and the median itself comes from the
    subjects that identify the parameter, which identification selects by their values
    (measured: 40 trials, 3 deg noise, groups of 8: c1 covered 0.87, alpha 0.89, b1 and
    b3 0.91 when shrunk so; 0.92-0.96, alpha 0.91, with this rule;
    benchmarks/bench_coverage.py)."""
    u = theta.shape[0]
    unresolved = []
    mu = np.full((u, N_PARAMS), np.nan)
    tau = np.full((u, N_PARAMS), np.nan)
    groups = np.asarray(groups, dtype=object)
    for g in pd.unique(groups):
        m = groups == g
        for j in range(N_PARAMS):
            sel = m & ident[:, j]
            n = int(sel.sum())
            if n < MIN_POOL_SUBJECTS:
                continue
            med, t2, se2 = _between_spread(theta[sel, j], std[sel, j], j)
            if t2 < se2:  # the spread is not resolved above the subjects' own errors
                unresolved.append((g, j))
                continue
            t2 = t2 + (t2 + se2) * (np.pi / 2) / n  # var of the median, ~pi/2 x the mean's
            mu[m, j] = med
            tau[m, j] = np.sqrt(t2)
    return mu, tau, unresolved


def _bootstrap(result: FitResult, n_boot: int, seed: int, free, out):
    """Parametric bootstrap: refit ``n_boot`` simulated copies of every unit at once."""
    units = result.units
    opts = result.options
    rng = np.random.default_rng(seed)
    _, pred, offsets = _residuals(units, result.theta, opts)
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
    fb = np.tile(free, (n_boot, 1))
    prior = np.tile(result.prior, (n_boot, 1))
    zeros = np.zeros_like(prior)
    warm = _warm(np.tile(result.theta, (n_boot, 1)),
                 np.broadcast_to(S.DEFAULT_STARTS, (u * n_boot,) + S.DEFAULT_STARTS.shape))
    bo = _run(big, fb, prior, np.tile(1.0 / result.sigma_deg, (n_boot, 1)), zeros, zeros,
              warm, opts)
    est = bo["theta"].reshape(n_boot, u, N_PARAMS)
    L.clip_weights(est)
    shown = np.isfinite(result.std)
    result.std = np.where(shown, est.std(axis=0, ddof=1), np.nan)
    result.ci_low = np.where(shown, np.percentile(est, 2.5, axis=0), np.nan)
    result.ci_high = np.where(shown, np.percentile(est, 97.5, axis=0), np.nan)
    result.bootstrap = n_boot
