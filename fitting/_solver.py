"""The share-ratio solver: batched, annealed, robust Levenberg-Marquardt in JAX.

One *unit* is what gets one parameter set: a subject, a group, or the pooled
cohort. Units are padded to a common trial count with zero weights, so every
unit of a fit (and every start of every unit) goes through ONE compiled
``vmap`` of the whole pipeline (grid, annealed stages, noise re-estimation,
covariance); nothing loops over subjects in Python except over fixed-size
chunks of units (``_batch_solver.units_per_call``), which reuse one compile.

One program for every solve of a study: the stages of a solve (the annealing
temperatures, the polish, the exact polish) are one Levenberg-Marquardt body traced
once and run over a run-time *schedule* (:func:`schedule`: per stage its temperature,
model, step cap, gap tolerance and whether the noise is re-estimated after it), and
the switches are ``lax.cond`` on unbatched flags (real branches under ``vmap``). Only
:class:`Program` (:func:`program`: loss, offsets, linear solver, the loop bound, the
ranking's and the reported fit's model) is static, so a fit and its profile refits
(:func:`gazeshare.fitting._profile.profile_opts`: one temperature, no noise
re-estimation, no smooth polish, one start) share one compile when their shapes agree
(the start axis is padded to the fit's count, :func:`start_count`).

Every solve (:func:`_stage`) is :func:`optimistix.least_squares` with
:class:`gazeshare.fitting._optx_lm.ShareLM`, an ``optimistix.AbstractLeastSquaresSolver``
built like ``optimistix.LevenbergMarquardt`` from a descent and a search, on an 8 x 8
Gauss-Newton model from one forward-mode Jacobian per step: Marquardt-scaled damping floored at the mean curvature on the 8 x 8 normal
equations (lineax Cholesky) with a step cap (the descent), Nielsen's damping
update on the gain ratio (the search), and the statistical stopping rule below as
its termination, so a warm-started stage that is already converged costs one
Jacobian. optimistix owns the loop, ``max_steps``, ``throw=False`` and the
(implicit) adjoint. There is one solver: the hand-written loop it replaced ran
the same arithmetic (``benchmarks/_old_lm.py`` keeps it for
``bench_fitting.py``'s side-by-side figures only).

Parameter vector (natural, degrees and weights), in this order::

    b1 b2 b3 b4  c1 c2  alpha beta

Unconstrained coordinates ``raw`` keep the breakpoints ordered and the
weights bounded: ``b1 = 0.5 + 10 softplus(r1)``, ``b(k+1) = b(k) + 1 +
10 softplus(r(k+1))`` (the same for c1, c2), ``alpha = -0.05 + 1.1 sigmoid(r7)``,
``beta`` likewise (the eye-range model: ``-0.5 + 2 sigmoid(r)``,
:data:`._layout.EYE_RANGE_WEIGHT`); weights are clipped to [0, 1] when reported. The
factor 10 makes one raw unit about 10 deg, so the undamped Levenberg-Marquardt step sees
breakpoints and weight logits on comparable scales. (``gazeshare.model.share_to_raw`` is the runtime's
parametrisation; ours differs because the paper's alpha = beta = 1 sits on the
boundary, where a fit needs free increments rather than softmax shares.)

Residuals per trial and channel are ``(model - measured) / sigma_channel``
(``sigma`` estimated robustly per unit and channel), passed through
``sqrt(2 rho)`` of a Huber or Cauchy loss, and multiplied by a 0/1 weight: a
missing sample (NaN), an unmeasured channel and a padding row all have weight
0, and their measured value is replaced by 0 *after* the weight is fixed, so
they contribute exactly nothing. The model is
:func:`gazeshare.model.smooth_share_angles` at a temperature that is annealed
toward the exact piecewise model (``temperatures_deg``), one warm-started
Levenberg-Marquardt solve per temperature. Initialisation is a grid: the
robust loss of every start (:data:`DEFAULT_STARTS`, 4 hand-picked points plus
a fixed stratified random design over the human range) is evaluated at the
hottest temperature, all starts at once, and the best one is annealed
(``exact_grid``, the default: the loss is ranked on the exact piecewise
model, :func:`predict_exact`, several times cheaper than the smooth one).

Noise weights (``estimate_sigma``): after every temperature stage the noise
sigma of each channel is re-estimated (1.4826 x MAD of its residuals; exact
medians by bisection, :func:`_masked_median`) and
the next stage is whitened by it; a final ``polish_steps`` solve uses the
final sigmas. Convergence is judged statistically, not by the step size:
a unit is ``converged`` when the Gauss-Newton step still on offer would lower
the whitened loss by less than :data:`GAP_TOL` (the estimate is within about
0.1 standard error of the optimum). Stages are capped at ``max_steps``: near
the kinks of the piecewise model Levenberg-Marquardt creeps, and under
``vmap`` every unit waits for the slowest.

Channel offsets (``fit_offsets``): a tracker's zero is rarely the subject's
rest pose, so each channel of a unit may carry a constant offset. It is
profiled out (variable projection): the residuals of a channel are centred
on their mean over the unit's valid samples before whitening, which is the
exact least-squares optimum of the offset for any parameters; the Jacobian
of the projected residuals gives the right covariance of the shares.

Partial pooling adds prior residuals ``(theta - mu) / tau`` per parameter
(natural units), so a unit with little data is pulled toward ``mu``.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from gazeshare.model import CHANNELS  # noqa: F401  (re-exported: gazeshare.fitting.CHANNELS)
from gazeshare.model import N_CHANNELS, ShareParams, exact_split, stack_channels

from . import _layout as L
from ._layout import CHAINS, N_PARAMS, PAPER_THETA  # noqa: F401  (CHAINS, PAPER_THETA: re-exported)

_B_MIN = 0.5
_MIN_GAP = 1.0
_BP_SCALE = 10.0
# Weights are fitted on (-0.05, 1.05) (the eye-range model: (-0.5, 1.5)) and clipped to
# [0, 1] when reported: the paper's alpha = beta = 1 is then an interior point with a
# finite raw value and an honest standard error, instead of a logit drifting to infinity.
_W = L.WEIGHTS
_SIGMA_FLOOR_DEG = 0.05
GAP_TOL = 0.01
_MAX_STEP = 3.0

# Starting points (natural units) spread over the plausible human range:
# the paper, narrow and wide eye ranges, early and late torso recruitment,
# eye- and head-dominant weights.
_HAND_STARTS = np.array([
    [15.0, 30.0, 50.0, 130.0, 10.0, 20.0, 0.95, 0.95],
    [8.0, 20.0, 40.0, 100.0, 6.0, 14.0, 0.8, 0.8],
    [22.0, 42.0, 70.0, 150.0, 15.0, 28.0, 0.9, 0.7],
    [12.0, 35.0, 55.0, 120.0, 8.0, 25.0, 0.6, 0.98],
])


def start_grid(n: int = 16, seed: int = 20240607) -> np.ndarray:
    """(n, 8) starting points: the hand-picked ones, then a fixed random design.

    Ranges (degrees): b1 3-25, gaps b2-b1 4-25, b3-b2 4-40, b4-b3 30-110,
    c1 3-18, c2-c1 3-18; alpha 0.4-1, beta 0.4-1.
    """
    rng = np.random.default_rng(seed)
    m = max(n - len(_HAND_STARTS), 0)
    lo = np.array([3.0, 4.0, 4.0, 30.0, 3.0, 3.0, 0.4, 0.4])
    hi = np.array([25.0, 25.0, 40.0, 110.0, 18.0, 18.0, 1.0, 1.0])
    # Stratified (Latin hypercube) so every range is covered evenly.
    u = (np.argsort(rng.random((m, 8)), axis=0) + rng.random((m, 8))) / max(m, 1)
    g = lo + u * (hi - lo)
    pts = np.column_stack([g[:, 0], g[:, 0] + g[:, 1], g[:, 0] + g[:, 1] + g[:, 2],
                           g[:, 0] + g[:, 1] + g[:, 2] + g[:, 3], g[:, 4], g[:, 4] + g[:, 5],
                           g[:, 6], g[:, 7]])
    pts[:, 3] = np.minimum(pts[:, 3], 175.0)
    return np.concatenate([_HAND_STARTS, pts])[:n]


DEFAULT_STARTS = start_grid(16)


class SolveData(NamedTuple):
    """What a solve reads of each unit: arrays with a leading unit axis U (one unit's
    slice inside the vmapped solve). Masked samples carry weight 0 and measured value 0."""

    yaw: object  # (U, N) target yaw, deg
    pitch: object  # (U, N) target pitch, deg
    importance: object  # (U, N) importance scale of alpha
    obs: object  # (U, N, C) measured channels (CHANNELS), 0 where masked
    weight: object  # (U, N, C) 1 where measured, 0 where masked or padding
    inv_sigma: object  # (U, C) 1 / noise sigma per channel
    prior_mean: object  # (U, P) partial pooling's prior mean (natural units)
    prior_isd: object  # (U, P) 1 / its width (0: no prior)
    fold: object  # (U,) 1 where the torso is folded into the head, else 0
    starts: object  # (U, N, 3) the start (eye-in-head yaw, pitch, head-on-torso yaw), deg


def _register_serialization():
    """Let ``jax.export`` serialise :class:`SolveData` (the solver cache, ``_compile``)."""
    from jax import export

    register = getattr(export, "register_namedtuple_serialization", None)
    if register is not None:  # older JAX: the cache falls back to tracing
        register(SolveData, serialized_name="gazeshare.fitting.SolveData")


_register_serialization()


@dataclass(frozen=True)
class SolverOptions:
    """Static settings of the share solver (hashable: one compile per distinct value)."""

    temperatures_deg: tuple = (0.5, 0.05)
    max_steps: int = 12
    rtol: float = 1e-4
    atol: float = 1e-4
    loss: str = "huber"
    loss_scale: float = 2.5
    fit_offsets: bool = True
    estimate_sigma: bool = True
    polish_steps: int = 8
    linear_solver: str = "normal_cholesky"
    exact_grid: bool = True
    exact_polish: bool = True
    stage_gap_tol: float = 0.5 * GAP_TOL

    def __post_init__(self):
        if self.linear_solver not in ("normal_cholesky", "qr"):
            raise ValueError("linear_solver must be 'normal_cholesky' or 'qr', got "
                             f"{self.linear_solver!r}")
        if self.loss not in ("huber", "cauchy", "linear"):
            raise ValueError(f"loss must be 'huber', 'cauchy' or 'linear', got {self.loss!r}")
        if not self.temperatures_deg:
            raise ValueError("temperatures_deg must name at least one temperature")


# ---------------------------------------------------------------------------
# Parametrisation.

def _softplus_inv(y):
    y = np.maximum(np.asarray(y, dtype=float), 1e-9)
    return y + np.log(-np.expm1(-y))


def _span(xp, shape, lo, free, fixed, idx, j, limit):
    """Where breakpoint ``idx[j]`` of a chain may lie above ``lo``: its upper end is the
    axis ``limit`` for the last of the chain and ``_MIN_GAP`` per breakpoint under each
    held one above it (``free`` false; none when ``free`` is None). Returns
    ``(bounded, width)``: whether it has an upper end, and the span up to it (1 where none)."""
    n = len(idx)
    hi = xp.full(shape, float(limit) if j == n - 1 else xp.inf)
    if free is not None:
        for m in range(j + 1, n):
            km = idx[m]
            hi = xp.minimum(hi, xp.where(free[..., km], xp.inf,
                                         fixed[..., km] - (m - j) * _MIN_GAP))
    bounded = xp.isfinite(hi)
    width = xp.where(bounded, xp.maximum(xp.where(bounded, hi, 0.0) - lo, 1e-3), 1.0)
    return bounded, width


def _chain_values(xp, raw, free, fixed, idx, sigmoid, softplus, limit):
    """Ordered breakpoints ``idx`` (a chain, lowest first) from raw coordinates.

    A held breakpoint (``free`` false) is exactly its ``fixed`` value. A free one
    starts ``_MIN_GAP`` above the one below it (``_B_MIN`` for the first); with a
    held breakpoint above it, it lies between, as ``lo + (hi - lo) sigmoid(r)``
    (``hi`` leaves ``_MIN_GAP`` per breakpoint in between), so moving a free
    breakpoint never moves a held one; with none, ``lo + 10 softplus(r)``, except
    the last of the chain (b4, c2), which stays below the axis ``limit`` (180 or 90
    deg) as ``lo + (limit - lo) sigmoid(r)``.
    """
    vals = []
    prev = None
    n = len(idx)
    for j, k in enumerate(idx):
        lo = _B_MIN if prev is None else prev + _MIN_GAP
        top = j == n - 1
        if free is None:
            v = (lo + xp.maximum(limit - lo, 1e-3) * sigmoid(raw[..., k]) if top
                 else lo + _BP_SCALE * softplus(raw[..., k]))
        else:
            bounded, width = _span(xp, raw.shape[:-1], lo, free, fixed, idx, j, limit)
            v_b = lo + width * sigmoid(raw[..., k])
            v_u = lo + _BP_SCALE * softplus(raw[..., k])
            v = xp.where(free[..., k], xp.where(bounded, v_b, v_u), fixed[..., k])
        vals.append(v)
        prev = v
    return vals


def theta_from_raw(raw, free=None, fixed=None):
    """Natural parameters (..., 8) from unconstrained ones (JAX).

    ``free`` (..., 8) bool and ``fixed`` (..., 8) natural values: a held parameter
    is exactly its fixed value whatever ``raw`` says, and the free breakpoints stay
    ordered around the held ones (see :func:`_chain_values`). Without ``free``
    every parameter is free.
    """
    sig, sp = jax.nn.sigmoid, jax.nn.softplus
    vals = [None] * N_PARAMS
    for domain, idx in L.CHAIN_DOMAINS:
        for k, v in zip(idx, _chain_values(jnp, raw, free, fixed, idx, sig, sp, domain.limit)):
            vals[k] = v
    w_lo, w_hi = L.weight_range(raw.shape[-1])
    w = w_lo + (w_hi - w_lo) * jax.nn.sigmoid(raw[..., _W])
    if free is not None:
        w = jnp.where(free[..., _W], w, fixed[..., _W])
    _put_weights(vals, w)
    theta = jnp.stack(vals, axis=-1)
    if raw.shape[-1] == N_PARAMS:
        return theta
    lo, hi = L.BOUNDED_RANGE[:, 0], L.BOUNDED_RANGE[:, 1]
    b = lo + (hi - lo) * jax.nn.sigmoid(raw[..., N_PARAMS:])
    if free is not None:
        b = jnp.where(free[..., N_PARAMS:], b, fixed[..., N_PARAMS:])
    return jnp.concatenate([theta, b], axis=-1)


def _put_weights(vals, w):
    """Write the weights ``w`` (..., weights) into the per-parameter list ``vals``."""
    for j, k in enumerate(np.flatnonzero(L.IS_WEIGHT)):
        vals[k] = w[..., j]


def _logit(u):
    u = np.clip(u, 1e-6, 1.0 - 1e-6)
    return np.log(u) - np.log1p(-u)


def _domain_chain(xp, t, free, fixed, idx, limit):
    """The breakpoints ``idx`` of ``t`` (a chain, lowest first) nudged into the solver's
    domain (see :func:`_chain_values`): per breakpoint ``(value, lo, width, bounded)``,
    ``lo`` its lower end, ``width`` the span up to its upper end where it has one
    (``bounded``). Held values (``free`` false) are kept. ``xp``: numpy or jax.numpy."""
    out, prev = [], None
    for j, k in enumerate(idx):
        lo = xp.full(t.shape[:-1], _B_MIN) if prev is None else prev + _MIN_GAP
        bounded, width = _span(xp, t.shape[:-1], lo, free, fixed, idx, j, limit)
        v = xp.maximum(t[..., k], lo + 1e-3)
        v = xp.where(bounded, xp.minimum(v, lo + width * (1 - 1e-6)), v)
        if free is not None:
            v = xp.where(free[..., k], v, t[..., k])
        out.append((v, lo, width, bounded))
        prev = v
    return out


def feasible(theta, free, fixed):
    """``theta`` (8,) moved into the solver's domain (JAX): held values exact, weights
    within their bounds, breakpoints ordered with their minimum gaps."""
    t = jnp.where(free, theta, fixed)
    vals = [None] * N_PARAMS
    for domain, idx in L.CHAIN_DOMAINS:
        for k, (v, *_) in zip(idx, _domain_chain(jnp, t, free, fixed, idx, domain.limit)):
            vals[k] = v
    w_lo, w_hi = L.weight_range(t.shape[-1])
    _put_weights(vals, jnp.clip(t[..., _W], w_lo + 1e-4, w_hi - 1e-4))
    out = jnp.stack(vals, axis=-1)
    if t.shape[-1] == N_PARAMS:
        return out
    return jnp.concatenate([out, _clip_bounded(jnp, t[..., N_PARAMS:])], axis=-1)


def _clip_bounded(xp, b):
    """The eye-range model's own parameters just inside their fitted ranges."""
    lo, hi = L.BOUNDED_RANGE[:, 0], L.BOUNDED_RANGE[:, 1]
    eps = 1e-4 * (hi - lo)
    return xp.clip(b, lo + eps, hi - eps)


def raw_from_theta(theta, free=None, fixed=None):
    """Inverse of :func:`theta_from_raw` (numpy); values are nudged into the domain first.

    Held parameters get raw 0 (their value comes from ``fixed``).
    """
    t = np.array(theta, dtype=float, copy=True)
    if free is not None:
        free = np.broadcast_to(np.asarray(free, dtype=bool), t.shape)
        fixed = np.broadcast_to(np.asarray(fixed, dtype=float), t.shape)
        t = np.where(free, t, fixed)
    raw = np.zeros_like(t)
    for domain, idx in L.CHAIN_DOMAINS:
        for k, (v, lo, width, bounded) in zip(idx, _domain_chain(np, t, free, fixed, idx,
                                                                 domain.limit)):
            r = np.where(bounded, _logit((v - lo) / width),
                         _softplus_inv((v - lo) / _BP_SCALE))
            raw[..., k] = r if free is None else np.where(free[..., k], r, 0.0)
    w_lo, w_hi = L.weight_range(t.shape[-1])
    w = (np.clip(t[..., _W], w_lo + 1e-4, w_hi - 1e-4) - w_lo) / (w_hi - w_lo)
    raw[..., _W] = np.log(w) - np.log1p(-w)
    if free is not None:
        raw[..., _W] = np.where(free[..., _W], raw[..., _W], 0.0)
    if t.shape[-1] > N_PARAMS:
        lo, hi = L.BOUNDED_RANGE[:, 0], L.BOUNDED_RANGE[:, 1]
        u = (_clip_bounded(np, t[..., N_PARAMS:]) - lo) / (hi - lo)
        b = np.log(u) - np.log1p(-u)
        raw[..., N_PARAMS:] = b if free is None else np.where(free[..., N_PARAMS:], b, 0.0)
    return raw


def share_params_from_theta(theta) -> ShareParams:
    """:class:`gazeshare.model.ShareParams` of natural ``theta`` (..., P), by the layout."""
    return L.share_params(theta)


# ---------------------------------------------------------------------------
# Model and residuals.

def predict(theta, yaw_deg, pitch_deg, importance, temperature_deg, fold_torso=0.0,
            starts=None):
    """Model channels (..., 7) in :data:`CHANNELS` order for natural ``theta`` (P,): the
    smooth model at ``temperature_deg``; ``P`` names the model (:func:`._layout.model_of`).

    ``fold_torso`` (0 or 1, traced: no recompile) adds the torso to the head, for
    tables without torso columns whose head is head-in-pelvis. ``starts`` (..., 3): the
    eye-range model's start (eye-in-head yaw, pitch, head-on-torso yaw; default rest).
    """
    from gazeshare.model import smooth_share_angles

    e0x, e0y, h0x = _start_parts(starts)
    a = smooth_share_angles(yaw_deg, pitch_deg, share_params_from_theta(theta),
                            importance=importance, temperature_deg=temperature_deg,
                            eye_start_yaw_deg=e0x, eye_start_pitch_deg=e0y,
                            head_start_yaw_deg=h0x)
    return stack_channels(jnp, a, fold_torso)


def _start_parts(starts):
    if starts is None:
        return 0.0, 0.0, 0.0
    return starts[..., 0], starts[..., 1], starts[..., 2]


def predict_exact(theta, yaw_deg, pitch_deg, importance, fold_torso=0.0, starts=None):
    """The exact piecewise model (eq. 3-8, :func:`gazeshare.model.exact_split` on
    jax.numpy, or the eye-range model's exact split for a twelve-parameter ``theta``),
    channels (..., 7) like :func:`predict`: its temperature-0 limit, several times
    cheaper, used to rank the grid of starts and for the reported fit."""
    share = share_params_from_theta(theta)
    if share.model == "paper":
        split = exact_split(jnp, yaw_deg, pitch_deg, share, importance)
    else:
        from gazeshare.model import eye_range_exact_ops, model_split

        split = model_split(jnp, eye_range_exact_ops(jnp), yaw_deg, pitch_deg, share,
                            importance, _start_parts(starts))
    return stack_channels(jnp, split, fold_torso)


def _robust(r, loss, k):
    """``sign(r) sqrt(2 rho(r))`` of the loss, in units where the noise sigma is 1."""
    if loss == "linear":
        return r
    a = jnp.abs(r)
    if loss == "huber":
        big = a > k
        safe = jnp.where(big, a, k)
        return jnp.where(big, jnp.sign(r) * jnp.sqrt(2.0 * k * safe - k * k), r)
    u = (r / k) ** 2
    small = u < 1e-8
    us = jnp.where(small, 1.0, u)
    return r * jnp.where(small, 1.0 - 0.25 * u, jnp.sqrt(jnp.log1p(us) / us))


def _psi(r, loss, k):
    """Influence function psi = rho' and its derivative psi' (whitened units)."""
    if loss == "linear":
        return r, jnp.ones_like(r)
    if loss == "huber":
        return jnp.clip(r, -k, k), (jnp.abs(r) <= k).astype(r.dtype)
    u = (r / k) ** 2
    return r / (1.0 + u), (1.0 - u) / (1.0 + u) ** 2


def _model(theta, data, temperature, exact):
    """Model channels (N, 7): the exact piecewise model when ``exact``, else the smooth one
    at ``temperature``. ``exact`` a Python bool (one model traced) or a traced bool (both
    traced, one run: a ``lax.cond``, a real branch under ``vmap`` while it is unbatched)."""
    yaw, pitch, imp, fold = data.yaw, data.pitch, data.importance, data.fold
    starts = None if theta.shape[-1] == N_PARAMS else data.starts
    if isinstance(exact, (bool, np.bool_)):
        return (predict_exact(theta, yaw, pitch, imp, fold, starts) if exact
                else predict(theta, yaw, pitch, imp, temperature, fold, starts))
    return jax.lax.cond(exact, lambda: predict_exact(theta, yaw, pitch, imp, fold, starts),
                        lambda: predict(theta, yaw, pitch, imp, temperature, fold, starts))


def _whitened(theta, data, temperature, opts: SolverOptions, exact=False):
    """Whitened, offset-projected residuals (N, 7) before the robust loss (0 where masked)."""
    w = data.weight
    pred = _model(theta, data, temperature, exact)
    d = (pred - data.obs) * w
    if opts.fit_offsets:
        count = jnp.maximum(jnp.sum(w, axis=0), 1.0)
        d = (d - jnp.sum(d, axis=0) / count) * w
    return d * data.inv_sigma


def _unit_residuals(theta, data, temperature, opts: SolverOptions, exact=False):
    r = _whitened(theta, data, temperature, opts, exact)
    r = _robust(r, opts.loss, opts.loss_scale) * data.weight
    return jnp.concatenate([r.reshape(-1), (theta - data.prior_mean) * data.prior_isd])


def _raw_residuals(y, args, opts):
    """Residuals of raw ``y``; ``args = (data, temperature, free, fixed, exact)``."""
    data, temperature, free, fixed, exact = args
    return _unit_residuals(theta_from_raw(y, free, fixed), data, temperature, opts, exact)


def _step_solver(name):
    """lineax solver of the damped 8 x 8 normal equations of a step."""
    import lineax as lx

    return {"normal_cholesky": lx.Cholesky, "qr": lx.QR}[name]()


def _stage(raw0, data, temperature, free, fixed, opts, max_steps, tol=None, exact=False,
           cap=None):
    """One Levenberg-Marquardt solve at a fixed temperature: :class:`._optx_lm.ShareLM`
    run by :func:`optimistix.least_squares`.

    Marquardt-scaled damping on the 8 x 8 normal equations, a step cap, and the
    statistical stopping rule: a unit stops when the Gauss-Newton step still on
    offer is worth less than ``tol`` (default ``GAP_TOL / 2``, whitened units), or
    after ``max_steps`` trial steps (static: the loop's bound), or after ``cap`` (a
    traced count, at most ``max_steps``) if given. A warm start that already
    satisfies this costs one Jacobian and no step. ``exact``: the exact piecewise
    model instead of the smooth one (a bool, or a traced bool). Returns
    ``(raw, steps, ok)``.
    """
    from . import _optx_lm  # imports optimistix: only when the solver is traced

    tol = 0.5 * GAP_TOL if tol is None else tol
    fn = functools.partial(_raw_residuals, opts=opts)
    y0 = jnp.where(free, raw0, 0.0)
    y, steps, ok = _optx_lm.solve(fn, y0, (data, temperature, free, fixed, exact), free, tol,
                                  max_steps, max_step=_MAX_STEP,
                                  linear_solver=_step_solver(opts.linear_solver), cap=cap)
    return jnp.where(free, y, 0.0), steps, ok


def _newton_gap(g, h, free):
    """0.5 g' H^-1 g: the loss decrease the Gauss-Newton step still offers."""
    from ._optx_lm import newton_gap

    return newton_gap(g, h, free)


def _loss(raw, data, temperature, opts, exact=False, free=None, fixed=None):
    r = _unit_residuals(theta_from_raw(raw, free, fixed), data, temperature, opts, exact)
    return 0.5 * jnp.sum(r * r)


def _masked_median(x, ok, iters=24):
    """Median over axis 0 of the entries where ``ok`` (NaN where none), without a sort.

    Bisection on the count below a threshold finds both middle order statistics
    (ranks ``(n-1)//2`` and ``n//2``), then snaps to the largest entry below the
    bracket, so the result is the exact median of the valid entries (XLA's CPU
    sort is several times slower for these short columns).
    """
    n = jnp.sum(ok, axis=0)
    k = jnp.stack([jnp.maximum((n - 1) // 2, 0), n // 2])
    big = jnp.finfo(x.dtype).max
    lo = jnp.broadcast_to(jnp.min(jnp.where(ok, x, big), axis=0), k.shape)
    hi = jnp.broadcast_to(jnp.max(jnp.where(ok, x, -big), axis=0), k.shape)

    def body(_, c):
        lo, hi = c
        mid = 0.5 * (lo + hi)
        up = jnp.sum(ok[None] & (x[None] <= mid[:, None, :]), axis=1) >= k + 1
        return jnp.where(up, lo, mid), jnp.where(up, mid, hi)

    lo, hi = jax.lax.fori_loop(0, iters, body, (lo, hi))
    v = jnp.max(jnp.where(ok[None] & (x[None] <= hi[:, None, :]), x[None], -big), axis=1)
    return jnp.where(n > 0, 0.5 * (v[0] + v[1]), jnp.nan)


def _channel_sigma(theta, data, temperature, old_inv_sigma, exact=False):
    """Robust noise sigma per channel (1.4826 MAD of the offset-free residuals)."""
    pred = _model(theta, data, temperature, exact)
    ok = data.weight > 0
    d = pred - data.obs
    d = d - _masked_median(d, ok)
    mad = 1.4826 * _masked_median(jnp.abs(d), ok)
    enough = jnp.sum(ok, axis=0) >= 10
    sigma = jnp.where(enough & jnp.isfinite(mad), jnp.maximum(mad, _SIGMA_FLOOR_DEG),
                      1.0 / old_inv_sigma)
    return 1.0 / sigma


def _with_inv_sigma(data: SolveData, inv_sigma) -> SolveData:
    return data._replace(inv_sigma=inv_sigma)


MIN_STAGES = 4
"""Stages in a solve's schedule, at least (inactive ones pad it): the fit's default (two
temperatures, the polish, the exact polish) and a profile refit's (one temperature, the
exact polish) then have one shape, so they run one compiled program."""


@dataclass(frozen=True)
class Program:
    """The static part of :class:`SolverOptions`: what the compiled solver is built from.

    The rest (temperatures, noise re-estimation, polish steps, exact polish, stage
    tolerance) is the run-time :func:`schedule`, so a fit and its profile refits, whose
    options differ there, run one program."""

    max_steps: int  # the loop bound of every stage (each has its own run-time cap)
    loss: str
    loss_scale: float
    fit_offsets: bool
    linear_solver: str
    exact_grid: bool
    exact_final: bool  # the reported fit (residuals, Jacobian, gap) on the exact model


def _stages(opts: SolverOptions):
    """The solves of a fit, in order: (temperature, exact, step cap, gap tol, sigma after)."""
    temps = [float(t) for t in opts.temperatures_deg]
    out = [(t, False, opts.max_steps, opts.stage_gap_tol, opts.estimate_sigma) for t in temps]
    if opts.estimate_sigma and opts.polish_steps:
        # one more solve at the final temperature with the final noise weights
        out.append((temps[-1], False, opts.polish_steps, 0.5 * GAP_TOL, False))
    if opts.exact_polish:
        # the reported estimate is the optimum of the exact piecewise model (eq. 3-8 as
        # printed): a last Gauss-Newton polish on it from the coolest smooth optimum (the
        # smooth |A| sits about T below |A|, which biases every breakpoint by -T)
        out.append((temps[-1], True, max(opts.polish_steps, 12), 0.5 * GAP_TOL, False))
    return out


def program(opts: SolverOptions) -> Program:
    """The static settings of the compiled solver for ``opts``."""
    bound = max([opts.max_steps] + [s[2] for s in _stages(opts)])
    return Program(max_steps=int(bound), loss=opts.loss, loss_scale=float(opts.loss_scale),
                   fit_offsets=bool(opts.fit_offsets), linear_solver=opts.linear_solver,
                   exact_grid=bool(opts.exact_grid), exact_final=bool(opts.exact_polish))


def schedule(opts: SolverOptions, grid: bool = True) -> dict:
    """The run-time settings of a solve (numpy arrays, each with a leading axis of 1, so
    the unit-axis sharding of :mod:`._compile` never splits them).

    ``temp``, ``exact``, ``cap``, ``tol``, ``sigma``, ``active`` (1, S): per stage its
    temperature, model, step cap, gap tolerance, whether the noise sigmas are
    re-estimated after it, and whether it runs (S: :func:`stage_count`);
    ``grid`` (1,): rank the starts (else the first is annealed: one start);
    ``grid_temp``, ``final_temp`` (1,): the temperature of the ranking and of the
    reported fit; ``summary`` (1,): the reported fit's Jacobians, covariance terms and
    convergence gap are computed (else only its loss: :func:`warm_schedule`)."""
    return _schedule(_stages(opts), opts, grid=grid, summary=True)


def warm_schedule(opts: SolverOptions, steps: int) -> dict:
    """The run-time settings of a warm refit for a fit with ``opts`` (the profile's and the
    cross-validation's refits): from one start, at most ``steps`` Levenberg-Marquardt steps
    on the exact model at the given noise weights, the stopping rule of the exact polish,
    and only the result's loss. The same program as the fit's solves runs it; its
    ``solver_ok`` says the stopping rule fired within the steps, and ``converged``,
    ``gap`` and the Jacobian terms are zero."""
    stage = (float(opts.temperatures_deg[-1]), True, int(steps), 0.5 * GAP_TOL, False)
    return _schedule([stage], opts, grid=False, summary=False)


def stage_count(opts: SolverOptions) -> int:
    """Stages in the schedule of a fit with ``opts``: its own (:func:`_stages`), at least
    :data:`MIN_STAGES`; its profile's refits and warm refits pad theirs to the same."""
    return max(MIN_STAGES, len(opts.temperatures_deg) + 2)


def _schedule(stages, opts: SolverOptions, *, grid: bool, summary: bool) -> dict:
    n = stage_count(opts)
    pad = [(float(opts.temperatures_deg[-1]), False, 0, 0.5 * GAP_TOL, False)] * (n - len(stages))
    rows = list(stages) + pad
    col = lambda j, dt: np.array([[r[j] for r in rows]], dtype=dt)  # noqa: E731
    return dict(temp=col(0, np.float64), exact=col(1, bool), cap=col(2, np.int32),
                tol=col(3, np.float64), sigma=col(4, bool),
                active=np.array([[True] * len(stages) + [False] * (n - len(stages))]),
                grid=np.array([bool(grid)]),
                grid_temp=np.array([float(opts.temperatures_deg[0])]),
                final_temp=np.array([float(opts.temperatures_deg[-1])]),
                summary=np.array([bool(summary)]))


def start_count(k: int) -> int:
    """The padded length of a start axis of ``k`` starts: a multiple of the default grid's
    (16), so a one-start solve has the fit's shape."""
    n = len(DEFAULT_STARTS)
    return -(-max(int(k), 1) // n) * n


def _solve_unit(starts_raw, data, free, fixed, sched, opts: Program):
    # Grid initialisation: the robust loss of every start at the hottest
    # temperature (forward passes only); the best start is annealed.
    starts_raw = jnp.where(free, starts_raw, 0.0)
    index = jax.dtypes.canonicalize_dtype(np.int64)

    def rank():
        losses = jax.vmap(lambda r: _loss(r, data, sched["grid_temp"], opts, opts.exact_grid,
                                          free, fixed))(starts_raw)
        return jnp.argmin(jnp.where(jnp.isfinite(losses), losses, jnp.inf)).astype(index)

    best = jax.lax.cond(sched["grid"], rank, lambda: jnp.zeros((), index))

    # The stages (annealing temperatures, polish, exact polish) are one Levenberg-Marquardt
    # body traced once, run over the schedule: every switch is an unbatched lax.cond.
    def body(carry, st):
        def run(c):
            raw, inv_sigma, steps, _ = c
            d = _with_inv_sigma(data, inv_sigma)
            # the annealing stages' tolerance is stage_gap_tol: looser values (e.g. 0.5,
            # ~1 standard error) stop them earlier but leave more units unconverged
            raw, n, good = _stage(raw, d, st["temp"], free, fixed, opts, opts.max_steps,
                                  st["tol"], exact=st["exact"], cap=st["cap"])
            # the next stage weighs channels by their noise
            inv_sigma = jax.lax.cond(
                st["sigma"], lambda: _channel_sigma(theta_from_raw(raw, free, fixed), d,
                                                    st["temp"], inv_sigma),
                lambda: inv_sigma)
            return raw, inv_sigma, steps + n, good

        return jax.lax.cond(st["active"], run, lambda c: c, carry), None

    stages = {k: sched[k] for k in ("temp", "exact", "cap", "tol", "sigma", "active")}
    init = (starts_raw[best], data.inv_sigma, jnp.asarray(0), jnp.asarray(True))
    (raw, inv_sigma, steps, ok), _ = jax.lax.scan(body, init, stages)
    data = _with_inv_sigma(data, inv_sigma)
    theta = theta_from_raw(raw, free, fixed)
    t_final = sched["final_temp"]
    # a warm refit (warm_schedule) needs only its loss: the Jacobians are skipped by an
    # unbatched branch, so the refits run this program at the cost of their steps
    out = jax.lax.cond(sched["summary"],
                       lambda: _summary(theta, data, free, fixed, t_final, opts),
                       lambda: _loss_only(theta, data, t_final, opts))
    # moved: a step was accepted (a warm refit that moved nothing stops: its next pass would
    # start from the same point and reject the same steps)
    return dict(out, raw=raw, theta=theta, steps=steps, solver_ok=ok, start=best,
                moved=jnp.any(raw != starts_raw[best]), sigma=1.0 / inv_sigma)


def _loss_only(theta, data, t_final, opts: Program) -> dict:
    """The outputs of :func:`_summary` with only the losses computed (the rest zero)."""
    res = _unit_residuals(theta, data, t_final, opts, opts.exact_final)
    zero = {k: jnp.zeros(shape, theta.dtype) for k, shape in _float_out(theta.shape[-1])
            if k not in _STAGE_OUT}
    return dict(zero, rss=jnp.sum(res ** 2), loss=0.5 * jnp.sum(res ** 2),
                converged=jnp.asarray(False))


_STAGE_OUT = ("raw", "theta", "sigma")
"""The float outputs of a solve that its stages give (the rest are :func:`_summary`'s)."""


def _summary(theta, data, free, fixed, t_final, opts: Program) -> dict:
    """The reported fit at ``theta``: the Jacobian terms of the covariance, the losses
    and the convergence gap, on the exact model when ``opts.exact_final``."""
    exact = opts.exact_final
    res = _unit_residuals(theta, data, t_final, opts, exact)
    jac = jax.jacfwd(lambda th: _unit_residuals(th, data, t_final, opts, exact))(theta)
    n_data = data.yaw.shape[0] * N_CHANNELS
    rss_data = jnp.sum(res[:n_data] ** 2)
    # Huber's M-estimator covariance (Huber 1981, sec. 7.6) needs the Jacobian of the
    # whitened residuals before the loss, sum psi^2 and the mean psi' over valid samples.
    wmask = data.weight.reshape(-1)
    jac_w = jax.jacfwd(lambda th: _whitened(th, data, t_final, opts, exact).reshape(-1))(theta)
    jac_w = jac_w * wmask[:, None]
    r_w = _whitened(theta, data, t_final, opts, exact).reshape(-1)
    psi, dpsi = _psi(r_w, opts.loss, opts.loss_scale)
    psi2 = jnp.sum((psi * wmask) ** 2)
    dpsi_mean = jnp.sum(dpsi * wmask) / jnp.maximum(jnp.sum(wmask), 1.0)
    prior_isd = data.prior_isd
    # Converged: the Gauss-Newton step still on offer would lower the loss by less
    # than GAP_TOL (whitened units): the estimate is within ~0.1 standard error of
    # the optimum, whatever the solver's own step-size criterion said.
    jf = jac * free
    g, h = jf.T @ res, jf.T @ jf
    gap_pred = _newton_gap(g, h, free)
    # The quadratic prediction overstates the gain wherever the step would carry a
    # breakpoint across trials (on the exact piecewise model the Jacobian changes there)
    # or a parameter across a bound, so the gap is the decrease the Gauss-Newton step (or
    # half of it) actually realises, capped at the prediction: a unit is not called
    # unconverged for a gain it cannot have.
    a = h + jnp.diag(jnp.where(free, 1e-9 * (1.0 + jnp.diag(h)), 1.0))
    step = -jnp.where(free, jnp.linalg.solve(a, g), 0.0)
    loss0 = 0.5 * jnp.sum(res ** 2)

    def _loss_at(th):
        r = _unit_residuals(th, data, t_final, opts, exact)
        return 0.5 * jnp.sum(r ** 2)

    # The step is taken inside the domain: a parameter on a bound (alpha at its upper
    # end, c2 one minimum gap above c1) cannot cross it, and the gain it would bring
    # there is not one the unit can have either.
    realised = loss0 - jnp.minimum(_loss_at(feasible(theta + step, free, fixed)),
                                   _loss_at(feasible(theta + 0.5 * step, free, fixed)))
    realised = jnp.where(jnp.isfinite(realised), jnp.maximum(realised, 0.0), gap_pred)
    gap = jnp.minimum(gap_pred, realised)
    return dict(jtj=jac.T @ jac, jtj_data=jac_w.T @ jac_w, prior_info=prior_isd ** 2,
                psi2=psi2, dpsi_mean=dpsi_mean, rss_data=rss_data, rss=jnp.sum(res ** 2),
                loss=loss0, converged=gap < GAP_TOL, gap=gap)


def _float_out(p: int) -> tuple:
    """The float outputs of a unit's solve with ``p`` parameters, and their shapes."""
    return (("raw", (p,)), ("theta", (p,)), ("jtj", (p, p)), ("jtj_data", (p, p)),
            ("prior_info", (p,)), ("psi2", ()), ("dpsi_mean", ()), ("rss_data", ()),
            ("rss", ()), ("loss", ()), ("gap", ()), ("sigma", (N_CHANNELS,)))


_INT_OUT = (("steps", False), ("start", False), ("converged", True), ("solver_ok", True),
            ("moved", True))
"""The outputs of a unit's solve, as :func:`solve_scheduled` packs them: floats in one
(U, F) array, counts and flags in one (U, I) int32 array (two transfers to the host per
call instead of sixteen: with a profile's many small calls the per-array cost of
``jax.device_get`` was most of half a second)."""


def _solve_all(starts_raw, data, free, fixed, sched, opts: Program):
    fn = lambda s, d, f, rf: _solve_unit(s, d, f, rf, sched, opts)  # noqa: E731
    return jax.vmap(fn)(starts_raw, data, free, fixed)


@functools.partial(jax.jit, static_argnames=("opts",))
def solve_scheduled(starts_raw, data, free, fixed, sched, opts: Program):
    """Fit every unit in one compiled call: :func:`solve_units` with the run-time
    ``sched`` (:func:`schedule`) and the static ``opts`` (:func:`program`); the outputs
    packed as ``{"f": (U, F), "i": (U, I)}`` (:func:`unpack` reads them)."""
    out = _solve_all(starts_raw, data, free, fixed, {k: v[0] for k, v in sched.items()}, opts)
    u = starts_raw.shape[0]
    f = jnp.concatenate([out[k].reshape(u, -1) for k, _ in _float_out(starts_raw.shape[-1])],
                        axis=1)
    i = jnp.stack([out[k].astype(jnp.int32) for k, _ in _INT_OUT], axis=1)
    return {"f": f, "i": i}


def unpack(packed, n_params: int = N_PARAMS) -> dict:
    """The dict of :func:`solve_units` (numpy) from :func:`solve_scheduled`'s packed outputs
    (numpy arrays, as fetched to the host) of ``n_params`` parameters: the same values,
    exactly."""
    f, i = np.asarray(packed["f"]), np.asarray(packed["i"])
    u, out, at = f.shape[0], {}, 0
    for k, shape in _float_out(n_params):
        n = int(np.prod(shape, dtype=int))
        out[k] = f[:, at:at + n].reshape((u,) + shape)
        at += n
    index = jax.dtypes.canonicalize_dtype(np.int64)
    for j, (k, flag) in enumerate(_INT_OUT):
        out[k] = i[:, j].astype(bool if flag else index)
    return out


def solve_units(starts_raw, data, free, fixed, opts: SolverOptions):
    """Fit every unit in one compiled call.

    ``starts_raw`` (U, K, 8) starts of every unit; ``data`` a :class:`SolveData`;
    ``free`` (U, 8)
    bool; ``fixed`` (U, 8) natural values of the parameters that are held (they stay
    exactly there: see :func:`theta_from_raw`).
    Returns a dict of arrays with the leading axis U. Options that differ only in
    their schedule (temperatures, noise re-estimation, polish) share one compile.
    """
    k = np.shape(starts_raw)[1]
    return _solve_units(starts_raw, data, free, fixed, schedule(opts, grid=k > 1),
                        opts=program(opts))


@functools.partial(jax.jit, static_argnames=("opts",))
def _solve_units(starts_raw, data, free, fixed, sched, opts: Program):
    return _solve_all(starts_raw, data, free, fixed, {k: v[0] for k, v in sched.items()}, opts)


@jax.jit
def predict_units(theta, yaw, pitch, importance, temperature_deg, fold_torso=0.0):
    """Model channels (U, N, 7) for per-unit natural parameters ``theta`` (U, 8)."""
    return jax.vmap(lambda th, y, p, i: predict(th, y, p, i, temperature_deg, fold_torso))(
        theta, yaw, pitch, importance)
