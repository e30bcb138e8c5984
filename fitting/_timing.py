"""Timing calibration: transition parameters from recorded time series.

Per unit (subject, group or pooled, the same units as the share fit) and with
the unit's fitted shares held fixed (the share model the data chose for it:
:func:`_unit_shares`), each trial from its recorded start pose, the differentiable
transition model (:func:`gazeshare.model.transition_trajectories`, smooth at
``temperature_deg``, annealed to 0.01 deg: nearly the exact model) is fitted to every
measured sample of a subset of trials (``max_trials`` per unit, spread over the
amplitudes) by a robust (Huber), masked
least-squares fit, vmapped over the units in calls of 8 (cached programs, as the share
solver's: :func:`_run`), by the share fit's Levenberg-Marquardt
(:class:`._optx_lm.ShareLM`: its damping, step cap and statistical stopping rule), one
solve per temperature. Each trial's onset moves that trial's samples only, so each step's
Jacobian takes one tangent per timing field and one for every onset together
(:func:`._optx_lm.separable_info`).

- Baseline: each trial's channels are referenced to their median before the
  target onset (``time_s < 0``), which removes tracker offsets and drift; the model's
  change from the trial's start is fitted to them.
- A head-in-world table (no torso column) is timed as one joint (:func:`_head_in_world`).
- Onsets: the eye onset of each trial is a nuisance parameter. It is first
  detected (the first of two consecutive samples where the eye has moved
  ``onset_threshold_deg`` from its baseline), refined at the default timing
  by a grid search over +-``onset_search_s`` of that trial's model residual
  (all shifts of all trials of a call's units in one vectorised pass, with a
  parabolic refinement), and then fitted jointly with the timing parameters
  in one Levenberg-Marquardt (fitting them alternately stalls in the valley
  where a later onset trades against a shorter head latency). ``t0_s`` is
  the 10%-trimmed mean of the trial onsets, with its winsorised standard
  error. Without eye columns the head is used, and the head latency cannot
  be told from T_0 (it stays at its default and is marked not identified).
- Fitted fields: :data:`TIMING_FIELDS` (positive through ``softplus``).
  Torso fields need torso columns and trials beyond b3; ``eye_max_deg`` needs
  eye columns and shifts larger than it.
- Uncertainty: clustered by trial, the samples of one trial being far from independent
  (a drift, a lag or a wrong duration shows in hundreds of them at once): the
  delete-one-trial jackknife, with each trial's onset profiled out, plus the variance the
  share parameters' own uncertainty passes on to the timing (:func:`_timing_std`).
"""

from __future__ import annotations

import dataclasses
import warnings
import functools
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
import pandas as pd

from gazeshare.model import (CHANNELS, N_CHANNELS, ShareAngles, TransitionParams, channel_index,
                             stack_channels)

from . import _layout as L
from . import _solver as S
from ._layout import INDEX, Z95
from ._starts import START_COLUMNS
from ._uncertainty import critical_value
from ._batch_solver import unit_bucket, units_per_call
from ._units import bucket as _bucket
from ._validate import _verdict

TIMING_FIELDS = ("eye_peak_velocity_deg_s", "eye_max_deg", "head_latency_s",
                 "head_duration_base_s", "head_duration_per_deg_s", "torso_latency_s",
                 "torso_duration_base_s", "torso_duration_per_deg_s", "eye_velocity_scale_deg",
                 "root_latency_s", "root_duration_base_s", "root_duration_per_deg_s")
_SCALES = np.array([100.0, 10.0, 0.05, 0.1, 0.002, 0.05, 0.1, 0.002, 5.0, 0.05, 0.1, 0.005])
_IDENT_REL_STD = 0.5  # std above half the value: not identified
N_TIMING = len(TIMING_FIELDS)
_ONSET_SCALE_S = 0.02


@dataclass(frozen=True)
class TimingOptions:
    # down to 0.01 deg: at 0.1 the smooth model rounds the root's and the torso's small
    # amplitudes, and their fitted timing moved by more than its standard errors
    temperatures_deg: tuple = (0.5, 0.1, 0.01)
    max_steps: int = 30
    max_trials: int = 24
    onset_threshold_deg: float = 3.0
    onset_search_s: float = 0.12
    onset_grid: int = 25
    rounds: int = 2
    loss_scale: float = 2.5
    fold_torso: bool = False


class TimingData(NamedTuple):
    """One unit's arrays for the solver (:func:`_run` stacks the units on a first axis)."""

    times: object  # (M, T) s from the target onset
    yaw: object  # (M,) the shift's amplitude (deg)
    pitch: object  # (M,)
    imp: object  # (M,) importance scale
    onset: object  # (M,) the eye onset (s)
    start: object  # (M, 3) eye-in-head yaw, pitch, head-on-torso yaw at onset (deg); None:
    # the table records no start, every trial starts from rest
    obs: object  # (M, T, 7) each channel's change from its pre-onset median
    w: object  # (M, T, 7) 1 where measured
    inv_sigma: object  # (7,) each channel's residual weight
    theta: object  # (P,) the unit's share parameters; P names the model
    free: object  # (F + M,) the fitted timing fields and trial onsets


@dataclass
class TimingResult:
    """Fitted transition parameters per unit (``values`` (U, N_TIMING) in
    :data:`TIMING_FIELDS`)."""

    ids: list
    values: np.ndarray
    std: np.ndarray
    ci_low: np.ndarray
    ci_high: np.ndarray
    identified: np.ndarray
    t0_s: np.ndarray
    t0_std: np.ndarray
    onset_s: np.ndarray  # (U, max_trials) fitted eye onset of each used trial
    rms_deg: np.ndarray
    n_trials: np.ndarray
    converged: np.ndarray
    example: dict  # unit -> dict(times, measured (T, 7), model (T, 7), target) for the report
    reasons: np.ndarray | None = None  # (U, N_TIMING) why a field is not identified, or ""
    goodness: list | None = None  # per unit: {"verdict", "reason", "channels": {...}}
    basis: list | None = None  # per unit: what the fit held (:func:`_basis`)

    def transition_params(self, unit) -> TransitionParams:
        i = self.ids.index(unit)
        base = TransitionParams()
        vals = {f: float(v) for f, v, ok in zip(TIMING_FIELDS, self.values[i],
                                                self.identified[i]) if ok}
        if self._t0_identified(i):
            vals["t0_s"] = float(self.t0_s[i])
        return dataclasses.replace(base, **vals)

    def _t0_identified(self, i) -> bool:
        # An onset estimate outside the model's own T_0 range (e.g. negative: the eye moved
        # before the segmented onset) is not a T_0 at all: keep the prior, flag it.
        base = TransitionParams()
        t0 = float(self.t0_s[i])
        return (bool(np.isfinite(t0) and np.isfinite(self.t0_std[i]))
                and float(base.t0_min_s) <= t0 <= float(base.t0_max_s))

    def uncertainty(self, unit) -> dict:
        i = self.ids.index(unit)
        out = {}
        for k, f in enumerate(TIMING_FIELDS):
            ok = bool(self.identified[i, k])
            out[f"transition.{f}"] = {
                "std": float(self.std[i, k]) if ok else float("nan"),
                "ci95_low": float(self.ci_low[i, k]) if ok else float("nan"),
                "ci95_high": float(self.ci_high[i, k]) if ok else float("nan"),
                "identified": ok}
        ok = self._t0_identified(i)
        t0 = float(self.t0_s[i])
        out["transition.t0_s"] = {
            "std": float(self.t0_std[i]) if ok else float("nan"),
            "ci95_low": max(t0 - Z95 * float(self.t0_std[i]), 0.0) if ok else float("nan"),
            "ci95_high": t0 + Z95 * float(self.t0_std[i]) if ok else float("nan"),
            "identified": ok}
        return out

    def reason(self, i, k) -> str:
        """Why timing field ``k`` of unit ``i`` is not identified ("" when it is)."""
        if self.identified[i, k]:
            return ""
        return str(self.reasons[i, k]) if self.reasons is not None else ""

    def verdict(self, i) -> dict:
        """The timing fit's goodness of fit for unit ``i`` (see :func:`_goodness`)."""
        if self.goodness is None or i >= len(self.goodness):
            return {"verdict": "", "reason": ""}
        return self.goodness[i]

    def validation_rows(self, unit, group) -> list:
        """One row per timing field and ``t0_s``, compared with the literature defaults of
        :class:`TransitionParams` (the paper gives no timing numbers)."""
        i = self.ids.index(unit)
        base = TransitionParams()
        model_fit = self.verdict(i)["verdict"]
        rows = []
        for k, f in enumerate(TIMING_FIELDS):
            ok = bool(self.identified[i, k])
            lo, hi = float(self.ci_low[i, k]), float(self.ci_high[i, k])
            ref = float(getattr(base, f))
            rows.append(_row(unit, group, f, ref, float(self.values[i, k]), lo, hi,
                             float(self.std[i, k]), ok, int(self.n_trials[i]), model_fit,
                             self.reason(i, k)))
        unc = self.uncertainty(unit)["transition.t0_s"]
        ok = unc["identified"]
        rows.append(_row(unit, group, "t0_s", float(base.t0_s),
                         float(self.t0_s[i]) if ok else float(base.t0_s), unc["ci95_low"],
                         unc["ci95_high"], unc["std"], ok, int(self.n_trials[i]), model_fit,
                         "" if ok else "no onset estimate within the model's T_0 range"))
        return rows


LITERATURE_DEFAULT = "literature default"
"""What a timing row's reference value is (the paper gives no timing numbers)."""


def _row(unit, group, name, ref, value, lo, hi, std, ok, n, model_fit, note):
    return {"unit": unit, "group": group, "parameter": name, "reference": ref,
            "reference_source": LITERATURE_DEFAULT, "fitted": value, "ci95_low": lo,
            "ci95_high": hi, "std": std, "identified": ok,
            "verdict": _verdict(ok, ref, lo, hi), "n_trials": n, "model_fit": model_fit,
            "note": note}


_ROOT_MARGIN_DEG = 5.0
_MIN_BEYOND = 3
"""A root (torso, eye-range) timing field is fitted when at least this many of the trials
used go beyond its breakpoint by the margin: the joint moves only there."""


def _amplitude_spread(amp, m, root_from_deg):
    """Indices of at most ``m`` trials spread over the amplitudes ``amp``, with every trial
    beyond ``root_from_deg`` (where the root turns) kept first, up to a quarter of ``m``
    (at least :data:`_MIN_BEYOND`): spread evenly, the few shifts beyond b4 were mostly
    left out, and the root's timing could never be fitted."""
    order = np.argsort(amp, kind="stable")
    beyond = order[amp[order] > root_from_deg]
    k = min(beyond.size, max(_MIN_BEYOND, m // 4), m)
    keep = beyond[np.unique(np.linspace(0, beyond.size - 1, k).round().astype(int))] \
        if k else beyond[:0]
    rest = np.setdiff1d(order, keep, assume_unique=True)
    rest = rest[np.argsort(amp[rest], kind="stable")]
    n = min(m - keep.size, rest.size)
    spread = rest[np.unique(np.linspace(0, rest.size - 1, n).round().astype(int))] \
        if n > 0 else rest[:0]
    out = np.concatenate([spread, keep])
    return out[np.argsort(amp[out], kind="stable")]


_GOF_RATIO = 2.0
_GOF_FLOOR_DEG = 0.5


def _goodness(resid, times, onset, w_obs):
    """Per unit: does the transition model describe the movement? Each channel's robust
    residual scale while the joints move (from the eye onset to 0.3 s before the trial's
    end) against the same channel's scale while they are still (before the onset, and the
    last 0.3 s), which is the tracker's own noise. *inadequate*: a channel's moving scale
    is above twice its still scale and above 0.5 deg (a lag or a wrong duration shows
    there, not in the settled pose)."""
    names = tuple(c.removesuffix("_deg") for c in CHANNELS)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # padded trial slots: no sample
        end = np.nanmax(np.where(w_obs.any(-1), times, np.nan), axis=-1, keepdims=True)
    moving = (times >= onset[..., None]) & (times < end - 0.3)
    still = (times < np.minimum(onset[..., None], 0.0)) | (times >= end - 0.3)
    out = []
    for i in range(resid.shape[0]):
        channels, worst = {}, None
        for c, name in enumerate(names):
            r = resid[i, ..., c]
            mv = r[moving[i] & w_obs[i, ..., c]]
            st = r[still[i] & w_obs[i, ..., c]]
            mv, st = mv[np.isfinite(mv)], st[np.isfinite(st)]
            if mv.size < 10 or st.size < 10:
                continue
            s_mv = 1.4826 * float(np.median(np.abs(mv - np.median(mv))))
            s_st = 1.4826 * float(np.median(np.abs(st - np.median(st))))
            ratio = s_mv / max(s_st, 1e-6)
            channels[name] = {"moving_deg": round(s_mv, 4), "still_deg": round(s_st, 4)}
            if s_mv > _GOF_FLOOR_DEG and ratio > _GOF_RATIO and (
                    worst is None or ratio > worst[1]):
                worst = (name, ratio, s_mv, s_st)
        if not channels:
            out.append({"verdict": "not checked", "reason": "too few samples", "channels": {}})
        elif worst is None:
            out.append({"verdict": "adequate", "reason": "", "channels": channels})
        else:
            name, ratio, s_mv, s_st = worst
            out.append({"verdict": "inadequate", "channels": channels,
                        "reason": f"{name.replace('_', ' ')}: {s_mv:.2f} deg left while moving "
                                  f"against {s_st:.2f} deg still ({ratio:.1f}x)"})
    return out


def _values_from_raw(raw):
    import jax

    return jax.numpy.asarray(_SCALES) * jax.nn.softplus(raw[..., :N_TIMING])


def _raw_from_values(values):
    v = np.maximum(np.asarray(values, dtype=float) / _SCALES, 1e-6)
    return v + np.log(-np.expm1(-v))


def _timing_residuals(raw, data: TimingData, temperature, opts: TimingOptions):
    import jax.numpy as jnp

    from gazeshare.model import Params, transition_trajectories

    vals = _values_from_raw(raw)
    base = TransitionParams()
    vals = jnp.where(data.free[:N_TIMING], vals,
                     jnp.asarray([getattr(base, f) for f in TIMING_FIELDS]))
    shift = _ONSET_SCALE_S * raw[N_TIMING:] * data.free[N_TIMING:]
    tp = dataclasses.replace(base, **{f: vals[k] for k, f in enumerate(TIMING_FIELDS)})
    params = Params(share=S.share_params_from_theta(data.theta), transition=tp)
    # Each trial starts from its recorded pose: the eye-range split takes it as input, and
    # the eye's clip at its range is on the eye's position, not its change. The target
    # is the start's gaze plus the shift; the model's change from the start is compared
    # with the measured change.
    pose, yaw, pitch = None, data.yaw[:, None], data.pitch[:, None]
    if data.start is not None:
        e0, p0, h0 = (data.start[:, k, None] for k in range(3))
        zero = jnp.zeros_like(e0)
        pose = ShareAngles(e0, p0, h0, zero, zero, zero, zero)
        yaw, pitch = e0 + h0 + yaw, p0 + pitch
    traj = transition_trajectories(data.times, yaw, pitch, params, start=pose,
                                   onset_s=(data.onset + shift)[:, None],
                                   importance=data.imp[:, None], temperature_deg=temperature)
    if pose is not None:
        traj = ShareAngles(*(a - b for a, b in zip(traj, pose)))
    pred = stack_channels(jnp, traj, 1.0 if opts.fold_torso else 0.0)
    r = (pred - data.obs) * data.inv_sigma
    return (S._robust(r, "huber", opts.loss_scale) * data.w).reshape(-1)


def _solve_timing_unit(raw0, data, opts: TimingOptions):
    import jax
    import jax.numpy as jnp

    from . import _optx_lm

    free = data.free
    fn = functools.partial(_timing_residuals_args, opts=opts)
    info = _optx_lm.separable_info(N_TIMING)  # one tangent for every trial's onset

    def body(carry, t):  # one traced solver for every temperature (one compile)
        raw, steps, ok = carry
        y, n, done = _optx_lm.solve(fn, raw, (data, t), free, 0.5 * S.GAP_TOL, opts.max_steps,
                                    info=info)
        return (jnp.where(free, y, raw0), steps + n, ok & done), None

    (raw, steps, ok), _ = jax.lax.scan(body, (raw0, jnp.asarray(0), jnp.asarray(True)),
                                       jnp.asarray(opts.temperatures_deg))
    info_b, score_b, cross = _trial_pieces(fn, raw, data, opts.temperatures_deg[-1])
    return dict(raw=raw, values=_values_from_raw(raw),
                shift=_ONSET_SCALE_S * raw[N_TIMING:] * free[N_TIMING:], steps=steps,
                converged=ok,
                trial_info=info_b, trial_score=score_b, share_cross=cross)


def _trial_pieces(fn, raw, data, temperature):
    """At the optimum, in natural units, with each trial's onset profiled out: each
    trial's information ``(M, F, F)`` and score ``(M, F)`` on the timing fields, and the
    information between the timing fields and the share parameters ``(F, P)`` the fit
    holds (:func:`_timing_std` makes the variance of them)."""
    import jax
    import jax.numpy as jnp

    from . import _optx_lm

    free, theta = data.free, data.theta
    n_p = theta.shape[0]

    def resid(z, args):  # z: timing raw, share theta (natural units), onsets raw
        d = data._replace(theta=z[N_TIMING:N_TIMING + n_p])
        return fn(jnp.concatenate([z[:N_TIMING], z[N_TIMING + n_p:]]), (d, temperature)), None

    z = jnp.concatenate([raw[:N_TIMING], theta, raw[N_TIMING:]])
    zfree = jnp.concatenate([free[:N_TIMING], jnp.ones(n_p, bool), free[N_TIMING:]])
    info, score = _optx_lm.separable_blocks(resid, z, None, zfree, N_TIMING + n_p)
    # chain rule to natural units: d value / d raw = scale * sigmoid(raw)
    dv = jnp.concatenate([jnp.asarray(_SCALES) * jax.nn.sigmoid(raw[:N_TIMING]),
                          jnp.ones(n_p)])
    info = info / jnp.outer(dv, dv)
    score = score / dv
    t = slice(0, N_TIMING)
    return info[:, t, t], score[:, t], jnp.sum(info[:, t, N_TIMING:], axis=0)


def _timing_residuals_args(raw, args, opts):
    data, t = args
    return _timing_residuals(raw, data, t, opts)


def _solve_batch(raw0, data, *, opts: TimingOptions):
    """Every unit's solve (:func:`_solve_timing_unit`), vmapped; the program
    :func:`_run` compiles and caches."""
    import jax

    return jax.vmap(lambda r, d: _solve_timing_unit(r, TimingData(*d), opts))(raw0, data)


def _refine_batch(raw, data, *, opts: TimingOptions):
    """Every trial's onset refined by a grid search over +-``onset_search_s`` of its
    residual at ``raw``, with a parabola through the best three points."""
    import jax
    import jax.numpy as jnp

    grid = jnp.linspace(-opts.onset_search_s, opts.onset_search_s, opts.onset_grid)

    def one(raw, data):
        data = TimingData(*data)

        def sse(g):
            r = _timing_residuals(raw, data._replace(onset=data.onset + g),
                                  opts.temperatures_deg[-1], opts)
            return jnp.sum(r.reshape(data.times.shape + (-1,)) ** 2, axis=(1, 2))

        e = jax.vmap(sse)(grid)  # (G, M)
        k = jnp.clip(jnp.argmin(e, axis=0), 1, opts.onset_grid - 2)
        m = jnp.arange(e.shape[1])
        e0, e1, e2 = e[k - 1, m], e[k, m], e[k + 1, m]
        den = e0 - 2 * e1 + e2
        frac = jnp.where(den > 0, 0.5 * (e0 - e2) / jnp.where(den > 0, den, 1.0), 0.0)
        step = grid[1] - grid[0]
        return data.onset + grid[k] + jnp.clip(frac, -1.0, 1.0) * step

    return jax.vmap(one)(raw, data)


def _pred_batch(raw, data, *, opts: TimingOptions):
    """Every unit's model prediction (T, 7) of each trial at ``raw``."""
    import jax

    def one(raw, data):
        data = TimingData(*data)
        r = _timing_residuals(raw, data, opts.temperatures_deg[-1],
                              dataclasses.replace(opts, loss_scale=1e9))
        # residual / inv_sigma * w + obs = pred (where w = 1)
        return r.reshape(data.obs.shape) / data.inv_sigma + data.obs

    return jax.vmap(one)(raw, data)


@functools.lru_cache(maxsize=None)
def _jitted(fn):
    import jax

    return jax.jit(fn, static_argnames=("opts",))


def _run(fn, raw, data: TimingData, opts: TimingOptions):
    """``fn(raw, data, opts=opts)`` over every unit, as the share fit runs its solves
    (:func:`._compile.call_all`): the units in calls of :func:`units_per_call` (the
    program cached on disk, the calls on a thread per core), a smaller set padded to the
    share fit's unit shape with copies of its last unit that fit nothing (``free``
    False). Returns numpy outputs for the real units."""
    from . import _compile

    u = raw.shape[0]
    shape = min(unit_bucket(u), units_per_call())
    n_calls = -(-u // shape)
    pad = np.concatenate([np.arange(u), np.full(n_calls * shape - u, u - 1)])
    held = np.arange(pad.size) >= u
    raw = np.asarray(raw)[pad]
    data = TimingData(*(None if a is None else np.asarray(a)[pad] for a in data))
    data = data._replace(free=data.free & ~held[:, None])  # the padding fits nothing
    calls = [tuple(_compile.host_arrays([raw[k:k + shape]])) + (tuple(
        None if a is None else _compile.host_arrays([a[k:k + shape]])[0] for a in data),)
        for k in range(0, pad.size, shape)]
    outs = _compile.call_all(f"timing{fn.__name__}", _jitted(fn), calls,
                             static={"opts": opts})
    if isinstance(outs[0], dict):
        return {k: np.concatenate([o[k] for o in outs])[:u] for k in outs[0]}
    return np.concatenate(outs)[:u]


def _onsets(times, eye, head, valid_eye, threshold):
    """(M,) eye onset per trial (NaN when not found); eye/head (M, T, 2) baseline-free."""
    src = np.where(valid_eye[:, None, None], eye, head)
    disp = np.sqrt(np.nansum(src ** 2, axis=-1))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # a trial with no sample at its end
        final = np.nanmedian(np.where(times >= np.nanmax(times, axis=1, keepdims=True) - 0.3,
                                      disp, np.nan), axis=1)
    thr = np.maximum(threshold, 0.2 * np.nan_to_num(final))[:, None]
    above = (disp > thr) & (times >= 0)
    both = above[:, :-1] & above[:, 1:]
    first = np.argmax(both, axis=1)
    found = both.any(axis=1)
    return np.where(found, times[np.arange(len(times)), first], np.nan)


def fit_timing(share_result, recordings: pd.DataFrame | None = None, *,
               options: TimingOptions | None = None, selection=None) -> TimingResult:
    """Fit transition timing per unit of ``share_result`` from its recordings.

    ``recordings``: a checked recording table (default: the one the share fit
    extracted its endpoints from). ``selection``: the share model chosen per unit
    (:attr:`Calibration.selection`); a unit whose chosen model is the eye-range one has
    its timing fitted against that model's split (the values its parameter file holds),
    every other unit against its paper-model fit. Either way each trial starts from its
    recorded start pose (rest where the table records none). Returns a
    :class:`TimingResult`; a :class:`gazeshare.fitting.Calibration` carries it beside the
    share fit (``Calibration(share_result, timing=result)``) to have it written and
    reported.
    """
    from gazeshare.errors import InputError

    rec = share_result.recordings if recordings is None else recordings
    if rec is None or "time_s" not in rec.columns:
        raise InputError("timing calibration needs recordings (a table with time_s), "
                         "not an endpoint table")
    opts = options or TimingOptions()
    opts = dataclasses.replace(opts, fold_torso=bool(share_result.fold_torso))
    tr = _trial_arrays(rec, share_result.level, opts)
    ids = list(share_result.ids)
    models = [("eye_range" if selection and selection[i] is not None
               and selection[i].selected == "eye_range" else "paper") for i in range(len(ids))]
    theta, share_std = _unit_shares(share_result, selection, models, tr["start"] is not None)
    sel = _select_trials(ids, tr, opts.max_trials, theta)
    if not (sel >= 0).any():
        info = getattr(share_result, "info", None)
        where = f"{info.source}: " if info is not None and info.source else ""
        raise InputError(f"{where}timing calibration: no trial has a detectable movement "
                         "onset (the eye and head do not move after the target's onset)")
    # a head-in-world table without a root turn: the head and the torso as one joint
    one_joint = opts.fold_torso and not np.isfinite(
        tr["obs"][..., CHANNELS.index("root_yaw_deg")]).any()
    if one_joint:
        theta, share_std = _head_in_world(theta, share_std)
    result = _fit_units(ids, tr, sel, theta, share_std, opts)
    head = ("the head" if not opts.fold_torso else "the head in the world: head and torso "
            "timed as one joint" if one_joint else "the head in the world")
    starts = "recorded" if tr["start"] is not None else "rest"
    return dataclasses.replace(result, basis=[  # what the fit held, for the provenance
        {"share_model": m, "starts": starts, "head_fields": head} for m in models])


def _unit_shares(share_result, selection, models, starts: bool) -> tuple:
    """``(theta (U, P), std (U, P))``: the share parameters the timing fit holds per unit
    and their standard errors (NaN where not fitted): the eye-range fit's, as its
    parameter file holds them, where the data chose that model (``models``); the
    paper-model fit's otherwise.

    A paper-model unit is timed as the eye-range model at its paper point (eq. 3-8 of
    each shift's amplitude, added to the start, as the share fit reads it) where the
    table records ``starts`` (the paper's split of the target's direction from rest would
    put a shift from an eccentric start somewhere else), and where other units chose the
    eye-range model (one solve program for all; from rest the two are the same split)."""
    from ._eye_range_fit import reported

    if not starts and "eye_range" not in models:
        return np.asarray(share_result.theta, float), np.asarray(share_result.std, float)
    theta = np.concatenate([np.asarray(share_result.theta, float),
                            np.tile(L.EYE_RANGE_PAPER_POINT[L.N_PARAMS:], (len(models), 1))], 1)
    std = np.concatenate([np.asarray(share_result.std, float),
                          np.full((len(models), theta.shape[1] - L.N_PARAMS), np.nan)], 1)
    for i, m in enumerate(models):
        if m == "eye_range":
            fit = selection[i].eye_range
            theta[i] = reported(fit.theta)
            std[i] = np.where(fit.free, np.asarray(fit.std, float), np.nan)
    return theta, std


def _fit_units(ids, tr, sel, theta, share_std, opts) -> TimingResult:
    """The timing fit of the units ``ids`` of one share model (``theta`` (U, P)), from
    their trials ``sel`` (U, m) of ``tr`` (:func:`_trial_arrays`)."""
    has = sel >= 0
    s = np.where(has, sel, 0)
    times, obs = tr["times"][s], tr["obs"][s]
    w_obs = np.isfinite(obs) & np.isfinite(times)[..., None] & has[..., None, None]
    u = len(ids)
    free, eye_any, reasons = _free_timing(w_obs, np.abs(tr["yaw"][s]) * has, theta, has)
    data = TimingData(times=np.nan_to_num(times, nan=0.0), yaw=tr["yaw"][s],
                      pitch=tr["pitch"][s], imp=tr["imp"][s],
                      onset=np.nan_to_num(tr["onset"][s]),
                      start=None if tr["start"] is None else tr["start"][s],
                      obs=np.where(w_obs, obs, 0.0), w=w_obs.astype(float),
                      inv_sigma=np.ones((u, N_CHANNELS)), theta=theta, free=free)
    base_vals = np.array([getattr(TransitionParams(), f) for f in TIMING_FIELDS])
    raw0 = np.concatenate([np.tile(_raw_from_values(base_vals), (u, 1)),
                           np.zeros((u, sel.shape[1]))], 1)
    out, pred, resid, data = _solve_rounds(raw0, data, w_obs, opts)
    std_v, dof = _timing_std(out, free, share_std)
    values = out["values"]
    ident = free[:, :N_TIMING] & np.isfinite(std_v) & (std_v <= _IDENT_REL_STD * np.abs(values))
    for i, k in zip(*np.nonzero(free[:, :N_TIMING] & ~ident)):
        reasons[i, k] = _not_pinned(std_v[i, k], values[i, k])
    values = np.where(ident, values, base_vals)
    std_v = np.where(ident, std_v, np.nan)
    crit = critical_value(dof)
    lo = np.maximum(values - crit * std_v, 0.0)
    hi = values + crit * std_v
    onsets = np.where(has, data.onset + out["shift"], np.nan)
    t0, t0_std = _t0(data.onset + out["shift"], has, eye_any)
    with np.errstate(all="ignore"):
        rms = np.sqrt(np.nanmean(np.where(w_obs, resid, np.nan) ** 2, axis=(1, 2, 3)))
    return TimingResult(ids=list(ids), values=values, std=std_v, ci_low=lo, ci_high=hi,
                        identified=ident, t0_s=t0, t0_std=t0_std, onset_s=onsets, rms_deg=rms,
                        n_trials=has.sum(axis=1),
                        converged=np.asarray(out["converged"], bool),
                        example=_examples(ids, pred, data, has, w_obs), reasons=reasons,
                        goodness=_goodness(resid, data.times, onsets, w_obs))


_BEYOND_ANY_SHIFT_DEG = 1000.0


def _head_in_world(theta, share_std):
    """The shares a head-in-world table is timed with: the head takes all the eye leaves
    (beta 1, b3 and b4 beyond any shift), so the head in the world moves as one joint.

    Such a table measures the head and the torso together: their sum is the share fit's
    head, but not how it divides between them (b3 and beta are not identified), and a
    torso timed apart from the head would move the head's and the eye's timing with the
    held values. So the head's timing fields are those of the head in the world, and the
    torso's are not fitted (no torso column). Without a root turn only: b4 stays where
    a root column measures it."""
    theta, std = np.array(theta, float), np.array(share_std, float)
    b3, b4, beta = INDEX["b3_deg"], INDEX["b4_deg"], INDEX["beta"]
    theta[:, b3], theta[:, b4], theta[:, beta] = (_BEYOND_ANY_SHIFT_DEG,
                                                  _BEYOND_ANY_SHIFT_DEG + 1.0, 1.0)
    std[:, [b3, b4, beta]] = np.nan
    return theta, std


def _not_pinned(std, value) -> str:
    if np.isposinf(std):
        return "the data do not pin it: one trial alone informs it"
    if not np.isfinite(std):
        return "the data do not pin it: the trials used do not move it at the optimum"
    return (f"the data do not pin it: standard error {std:.3g} is above half the fitted "
            f"{value:.3g}")


def _trial_arrays(rec, by, opts) -> dict:
    """Every trial of the recordings as padded arrays: ``times`` (M, T), ``obs`` (M, T, C)
    referenced to each channel's median before the target onset, the trial's ``unit``,
    target ``yaw``, ``pitch``, ``imp`` (importance scale), ``start`` (M, 3) and detected
    eye ``onset``."""
    rec = rec.sort_values(["subject", "trial", "time_s"], kind="stable")
    unit_col = (np.full(len(rec), "pooled", dtype=object) if by == "pooled"
                else rec[by].astype(str).to_numpy())
    trials = rec.groupby(["subject", "trial"], sort=False).ngroup().to_numpy()
    n_tr = trials.max() + 1
    counts = np.bincount(trials, minlength=n_tr)
    t_pad = _bucket(int(counts.max()))
    first_row = np.r_[0, np.cumsum(counts)[:-1]]
    pos = np.arange(len(rec)) - first_row[trials]
    times = np.full((n_tr, t_pad), np.nan)
    obs = np.full((n_tr, t_pad, N_CHANNELS), np.nan)
    times[trials, pos] = rec["time_s"].to_numpy()
    obs[trials, pos] = rec[list(CHANNELS)].to_numpy(dtype=float)
    meta = rec.iloc[first_row]
    # Baseline: median before onset, per trial and channel.
    pre = np.where((times < 0)[..., None], obs, np.nan)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # trials with no pre-onset sample
        base = np.nanmedian(pre, axis=1)
    n_pre = np.isfinite(pre).sum(axis=1)
    base = np.where(n_pre >= 2, base, 0.0)
    obs = obs - base[:, None, :]
    eye = channel_index("eye_yaw_deg", "eye_pitch_deg")
    head = channel_index("head_yaw_deg", "head_pitch_deg")
    valid_eye = np.isfinite(obs[..., eye]).any(axis=(1, 2))
    onset = _onsets(np.nan_to_num(times, nan=-1.0), obs[..., eye], obs[..., head],
                    valid_eye, opts.onset_threshold_deg)
    # the start pose at onset where the table records it (the importer's columns, repeated
    # on each sample), rest where it does not (a missing value: the start is not known)
    start = None
    if any(c in meta for c in START_COLUMNS):
        start = np.nan_to_num(np.stack([meta[c].to_numpy(dtype=float) if c in meta
                                        else np.zeros(n_tr) for c in START_COLUMNS], axis=-1))
    return dict(times=times, obs=obs, unit=unit_col[first_row], onset=onset, start=start,
                yaw=meta["target_yaw_deg"].to_numpy(dtype=float),
                pitch=meta["target_pitch_deg"].to_numpy(dtype=float),
                imp=(meta["importance_scale"].to_numpy(dtype=float)
                     if "importance_scale" in meta else np.ones(n_tr)))


def _select_trials(ids, tr, m, theta):
    """(U, m) the trials fitted per unit (-1: none), spread over the amplitudes, the
    shifts beyond b4 kept first (:func:`_amplitude_spread`)."""
    sel = np.full((len(ids), m), -1)
    b4 = INDEX["b4_deg"]
    for i, unit in enumerate(ids):
        idx = np.flatnonzero((tr["unit"] == unit) & np.isfinite(tr["onset"]))
        if idx.size:
            take = _amplitude_spread(np.abs(tr["yaw"][idx]), m,
                                     float(theta[i, b4]) + _ROOT_MARGIN_DEG)
            sel[i, :take.size] = idx[take]
    return sel


def _timing_rules(w_obs, theta):
    """The rules of which timing fields the trials inform, one per group of fields:
    ``(fields, measured (U,), limit (U,) or None, what the limit is, what is missing)``:
    the fields are fitted where their channels are measured and, with a limit,
    :data:`_MIN_BEYOND` trials shift beyond it. Also ``eye_any`` (U,)."""
    eye_any = w_obs[..., channel_index("eye_yaw_deg", "eye_pitch_deg")].any(axis=(1, 2, 3))
    torso_any = w_obs[..., channel_index("torso_yaw_deg", "torso_pitch_deg")].any(axis=(1, 2, 3))
    root_any = w_obs[..., CHANNELS.index("root_yaw_deg")].any(axis=(1, 2))
    b3, b4 = INDEX["b3_deg"], INDEX["b4_deg"]
    eye_limit = np.full(len(theta), TransitionParams().eye_max_deg + 10)
    return eye_any, (
        ((0, 2, 8), eye_any, None, "", "no eye columns"),
        ((1,), eye_any, eye_limit, "the eye's range + 10 deg", "no eye columns"),
        ((5, 6, 7), torso_any, theta[:, b3] + 10, "b3 + 10 deg", "no torso columns"),
        ((9, 10, 11), root_any, theta[:, b4] + _ROOT_MARGIN_DEG,
         f"b4 + {_ROOT_MARGIN_DEG:g} deg", "no root_yaw column"),
    )


def _free_timing(w_obs, big, theta, has):
    """Which timing fields (and trial onsets) the trials inform, by :func:`_timing_rules`:
    ``free`` (U, fields + trials), ``eye_any`` (U,) and ``reasons`` (U, N_TIMING), why each
    field is held at its literature default ("" where it is fitted)."""
    eye_any, rules = _timing_rules(w_obs, theta)
    free = np.ones((len(theta), N_TIMING + has.shape[1]), dtype=bool)
    reasons = np.full((len(theta), N_TIMING), "", dtype=object)
    n_used = has.sum(axis=1)
    for fields, measured, limit, what, absent in rules:
        fields = list(fields)
        beyond = None if limit is None else (big > limit[:, None]).sum(1)
        fitted = measured if limit is None else measured & (beyond >= _MIN_BEYOND)
        free[:, fields] = fitted[:, None]
        for i in np.flatnonzero(~fitted):
            reasons[i, fields] = absent if not measured[i] else (
                f"{int(beyond[i])} of the {int(n_used[i])} trials used go beyond {what} "
                f"({float(limit[i]):.0f} deg); {_MIN_BEYOND} are needed")
    free[:, N_TIMING:] = has
    return free, eye_any, reasons


def _solve_rounds(raw0, data: TimingData, w_obs, opts):
    """Onsets from the grid at the default timing, then everything jointly, whitened by
    the residual sigma after the first round. Returns ``(out, pred, resid, data)``
    (``pred``: the model at ``out``, every channel and sample slot; ``data`` with the
    refined onsets and the last round's weights)."""
    data = data._replace(onset=_run(_refine_batch, raw0, data, opts))
    out = pred = resid = None
    for _ in range(max(opts.rounds, 1)):
        out = _run(_solve_batch, raw0, data, opts)
        pred = _timing_pred(out, data, opts)
        resid = np.where(w_obs, pred - data.obs, np.nan)
        with np.errstate(all="ignore"), warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)  # a channel with no sample
            mad = 1.4826 * np.nanmedian(np.abs(resid), axis=(1, 2))
        sig = np.where(np.isfinite(mad), np.maximum(mad, 0.05), 1.0)
        data = data._replace(inv_sigma=1.0 / sig)
        raw0 = out["raw"]
    return out, pred, resid, data


def _timing_std(out, free, share_std):
    """Standard errors (U, N_TIMING) of the timing fields and their degrees of freedom:
    the trials' jackknife, plus what the share parameters' own uncertainty moves them by.

    The samples of one trial are not independent (a tracker's drift, a lag, a wrong
    duration show in hundreds of samples at once), but the trials are: the variance is
    clustered by trial, as the delete-one-trial jackknife (its one-step form, from each
    trial's information and score with its onset profiled out; conservative with few
    trials). A field that one trial alone informs has no jackknife (infinite). Its
    degrees of freedom are the trials' effective number for that field: a root's timing
    rests on the few shifts beyond b4, not on every trial. The fit holds the share
    parameters at their estimates; their variance (``share_std``, (U, P), NaN where not
    fitted; their correlations are not carried) reaches the timing through the fields'
    sensitivity to them, ``-I^-1 I_ts``, and is added (Welch-Satterthwaite for the sum's
    degrees of freedom)."""
    u = len(free)
    std = np.full((u, N_TIMING), np.nan)
    dof = np.full((u, N_TIMING), np.inf)
    for i in range(u):
        f = np.flatnonzero(free[i, :N_TIMING])
        trials = np.flatnonzero(free[i, N_TIMING:])
        if not f.size:
            continue
        if trials.size < 2:  # one trial: nothing to cluster over
            std[i, f] = np.inf
            continue
        info_m = out["trial_info"][i][trials][:, f][:, :, f]
        score_m = out["trial_score"][i][trials][:, f]
        info = info_m.sum(axis=0)
        seen = np.diag(info) > 0  # a field with no information has no standard error
        jack = np.diag(_jackknife(info, info_m, score_m))
        sens = -np.linalg.pinv(info) @ out["share_cross"][i][f]
        share = sens ** 2 @ np.nan_to_num(np.asarray(share_std[i], float) ** 2)
        var = jack + share
        with np.errstate(invalid="ignore", divide="ignore"):
            dof_f = var ** 2 / (jack ** 2 / _trial_dof(info, info_m))
        std[i, f] = np.where(seen & (var > 0), np.sqrt(np.where(var > 0, var, 1.0)), np.nan)
        dof[i, f] = np.where(np.isfinite(dof_f), dof_f, np.inf)
    return std, dof


def _trial_dof(info, info_m):
    """Per field, the effective number of trials behind its jackknife, less one: with
    ``a_m`` trial ``m``'s expected share of the field's variance, ``(I^-1 I_m I^-1)_ff``,
    ``(sum a)^2 / sum a^2 - 1`` (all trials alike: n - 1)."""
    inv = np.linalg.pinv(info)
    a = np.einsum("pq,mqr,rp->mp", inv, info_m, inv)
    with np.errstate(invalid="ignore", divide="ignore"):
        n_eff = a.sum(0) ** 2 / (a ** 2).sum(0)
    return np.maximum(np.nan_to_num(n_eff, nan=1.0) - 1.0, 1.0)


def _jackknife(info, info_m, score_m):
    """The one-step delete-one-cluster jackknife ``(n-1)/n sum_m D_m D_m'`` with
    ``D_m = (I - I_m)^-1 s_m``; infinite in the fields a cluster alone informs."""
    n = len(info_m)
    cov = np.zeros_like(info)
    alone = np.zeros(len(info), bool)
    for im, sm in zip(info_m, score_m):
        rest = info - im
        alone |= np.diag(rest) <= 1e-9 * np.diag(info)
        d = np.linalg.pinv(rest) @ sm
        cov += np.outer(d, d)
    cov *= (n - 1) / n
    cov[alone, :] = cov[:, alone] = np.inf
    return cov


def _t0(onsets, has, eye_any):
    """Per unit, T_0 (the 10%-trimmed mean of its trial onsets) and its standard error;
    from head onsets only, T_0 = head onset - default head latency (no error)."""
    u = len(has)
    t0 = np.full(u, np.nan)
    t0_std = np.full(u, np.nan)
    for i in range(u):
        o = onsets[i, has[i]]
        if o.size >= 3 and eye_any[i]:
            t0[i], t0_std[i] = _trimmed_mean(o)
        elif o.size >= 3:  # head onset only: T_0 = head onset - default head latency
            t0[i] = _trimmed_mean(o)[0] - TransitionParams().head_latency_s
    return t0, t0_std


def _examples(ids, pred, data: TimingData, has, w_obs):
    """An example trial per unit for the report (largest yaw): times, measured, model."""
    example = {}
    for i, unit in enumerate(ids):
        if has[i].any():
            j = int(np.argmax(np.where(has[i], np.abs(data.yaw[i]), -1)))
            keep = w_obs[i, j].any(axis=-1)
            example[unit] = dict(times=data.times[i, j][keep],
                                 measured=np.where(w_obs[i, j], data.obs[i, j], np.nan)[keep],
                                 model=pred[i, j][keep], target=(float(data.yaw[i, j]),
                                                                 float(data.pitch[i, j])))
    return example


def _trimmed_mean(x, cut=0.1):
    """10%-trimmed mean and its standard error (winsorised variance)."""
    x = np.sort(np.asarray(x, dtype=float))
    k = int(np.floor(cut * x.size))
    core = x[k:x.size - k]
    w = np.clip(x, core[0], core[-1])
    se = np.std(w, ddof=1) / ((1 - 2 * cut) * np.sqrt(x.size))
    return float(core.mean()), float(se)


def _timing_pred(out, data: TimingData, opts):
    """The model (U, M, T, 7) at ``out``: every sample slot, unweighted."""
    return _run(_pred_batch, out["raw"],
                data._replace(w=np.ones_like(data.w), inv_sigma=np.ones_like(data.inv_sigma)),
                opts)
