"""Smooth share model in JAX: differentiable in the angles, breakpoints, alpha and beta.

The exact model (``_share.py``) is built from three non-smooth pieces: ``|A|``,
the clipped linear ramp between two breakpoints, and the root turn
``sign(A) max(|A| - b4, 0)``. With a temperature ``T`` (degrees) we replace

- ``|x|``            by ``sqrt(x^2 + T^2) - T``                (error <= T),
- ``max(x, 0)``      by ``T softplus(x / T)``                  (error <= T ln 2),
- ``clip((x-lo)/(hi-lo), 0, 1)`` by the difference of two such softplus
  hinges divided by ``hi - lo``                              (error <= T ln 2 / (hi - lo)),
- ``sign(x)``        by ``tanh(x / T)`` (only multiplies a hinge that is ~0 near 0).

Everything else is the same algebra as the exact model, and the torso is the
remainder, so ``eye + head + torso + root == A`` holds exactly at any ``T``.
All pieces are smooth with bounded derivatives, so gradients are finite
everywhere, at 0 deg and exactly on the breakpoints included, and the model
converges to the exact one uniformly as ``T -> 0`` with an error of order
``T`` (see :func:`smooth_error_bound_deg`).

Breakpoints are kept ordered by construction in :class:`ShareRaw`: the yaw
breakpoints are ``180 cumsum(softmax([u1..u4, 0]))[:4]``, pitch
``90 cumsum(softmax([v1, v2, 0]))[:2]``, alpha and beta are sigmoids.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import jax
import jax.numpy as jnp

from . import _pytree  # noqa: F401  (registers the dataclasses as pytrees)
from ._params import ShareParams
from ._eye_range import Ops
from ._share import (ShareAngles, ShareRatios, _ratios, importance_scale, model_split,
                     split_from_ratios)
from ._share import _share_params as _share

YAW_RANGE_DEG = 180.0
PITCH_RANGE_DEG = 90.0
_EPS = 1e-6


def _scale(importance):
    """Alpha multiplier: a name (``"low"``...) or a number/array (traceable)."""
    return importance_scale(importance) if isinstance(importance, str) else jnp.asarray(importance)


def _hinge(x, t):
    """Smooth max(x, 0)."""
    return t * jax.nn.softplus(x / t)


def _ramp(x, lo, hi, t):
    """Smooth clip((x - lo) / (hi - lo), 0, 1)."""
    return (_hinge(x - lo, t) - _hinge(x - hi, t)) / (hi - lo)


def _abs(x, t):
    return jnp.sqrt(x * x + t * t) - t


def _root(yaw, b4, t):
    return jnp.tanh(yaw / t) * _hinge(_abs(yaw, t) - b4, t)


def _smooth_parts(yaw, pitch, p: ShareParams, importance, t):
    """Smooth ratios, the yaw remainder within b4 and the root turn (eq. 3-8 in ``_share``)."""
    root = _root(yaw, jnp.asarray(p.yaw_breakpoints_deg[3]), t)
    rest = yaw - root

    def ramp(x, lo, hi):
        return _ramp(x, lo, hi, t)

    d = _ratios(jnp, _abs(rest, t), _abs(pitch, t), p, _scale(importance), ramp)
    return d, rest, root


def smooth_share_ratios(
    yaw_deg, pitch_deg, params=None, *, importance=1.0, temperature_deg=0.5
) -> ShareRatios:
    """Smooth ratios D (eq. 3-8) of the part of the attention direction within b4."""
    t = jnp.asarray(temperature_deg)
    yaw = jnp.asarray(yaw_deg)
    pitch = jnp.asarray(pitch_deg)
    return _smooth_parts(yaw, pitch, _share(params), importance, t)[0]


def smooth_ops(temperature_deg) -> Ops:
    """The smooth primitives at temperature ``temperature_deg`` (the eye-range model's)."""
    t = jnp.asarray(temperature_deg)
    return Ops(jnp, lambda x: _abs(x, t), lambda x: _hinge(x, t),
               lambda x, lo, hi: _ramp(x, lo, hi, t), lambda x: jnp.tanh(x / t))


def smooth_share_angles(
    yaw_deg, pitch_deg, params=None, *, importance=1.0, temperature_deg=0.5,
    eye_start_yaw_deg=0.0, eye_start_pitch_deg=0.0, head_start_yaw_deg=0.0,
) -> ShareAngles:
    """Smooth twin of :func:`gazeshare.model.share_angles` (JAX arrays, degrees).

    ``importance`` is a name (``"low"``...) or an alpha multiplier (array ok);
    ``temperature_deg`` sets the smoothing width; the exact model is its limit. The start
    enters the eye-range model only, as in the exact model.
    """
    t = jnp.asarray(temperature_deg)
    yaw, pitch = jnp.broadcast_arrays(jnp.asarray(yaw_deg), jnp.asarray(pitch_deg))
    share = _share(params)
    if share.model == "paper":
        d, rest, root = _smooth_parts(yaw, pitch, share, importance, t)
        out = split_from_ratios(d, rest, pitch, root)
    else:
        out = model_split(jnp, smooth_ops(t), yaw, pitch, share, _scale(importance),
                          (eye_start_yaw_deg, eye_start_pitch_deg, head_start_yaw_deg))
    shape = jnp.broadcast_shapes(*(jnp.shape(a) for a in out))
    return ShareAngles(*(jnp.broadcast_to(a, shape) for a in out))


def smooth_error_bound_deg(params=None, temperature_deg=0.5, *, importance=1.0) -> float:
    """Upper bound on |smooth - exact| for any component and any |yaw| <= 180, |pitch| <= 90.

    From the per-piece errors in the module docstring: the remainder within b4
    moves by at most ``e = T (1 + ln 2)``, the ramp inputs by ``e + T``, each
    ramp by ``(e + T + T ln 2) / width``; multiply ratio errors by the largest
    remainder (b4, or 90 for pitch) and add ratio * remainder error.
    """
    p = _share(params)
    t = float(temperature_deg)
    b1, b2, b3, b4 = (float(b) for b in p.yaw_breakpoints_deg)
    c1, c2 = (float(c) for c in p.pitch_breakpoints_deg)
    a = float(p.alpha) * float(_scale(importance))
    b = float(p.beta)
    ln2 = math.log(2.0)
    e_rest = t * (1.0 + ln2)
    e_in = e_rest + t
    de_x = a * (e_in + t * ln2) / (b2 - b1)
    dh_x = b * (de_x + 0.5 * (e_in + t * ln2) / (b4 - b3))
    yaw_err = max(de_x, dh_x, de_x + dh_x) * b4 + 2.0 * e_rest
    de_y = a * (t + t * ln2) / (c2 - c1)
    pitch_err = 2.0 * de_y * PITCH_RANGE_DEG
    return max(yaw_err + e_rest, pitch_err)


class ShareRaw(NamedTuple):
    """Unconstrained coordinates of :class:`ShareParams` (arrays, batched on leading axes)."""

    yaw_logits: jax.Array  # (..., 4): increments relative to the last gap up to 180 deg
    pitch_logits: jax.Array  # (..., 2): increments relative to the last gap up to 90 deg
    alpha_logit: jax.Array
    beta_logit: jax.Array


def _ordered(logits, total):
    full = jnp.concatenate([logits, jnp.zeros(logits.shape[:-1] + (1,), logits.dtype)], axis=-1)
    return total * jnp.cumsum(jax.nn.softmax(full, axis=-1), axis=-1)[..., :-1]


def _logits(points, total):
    gaps = jnp.diff(points, axis=-1, prepend=jnp.zeros(points.shape[:-1] + (1,), points.dtype))
    last = total - points[..., -1:]
    return jnp.log(jnp.maximum(gaps, _EPS)) - jnp.log(jnp.maximum(last, _EPS))


def share_from_raw(raw: ShareRaw) -> ShareParams:
    """Map unconstrained coordinates to ordered breakpoints in (0, 180) / (0, 90) and weights in (0, 1)."""
    yaw = _ordered(jnp.asarray(raw.yaw_logits), YAW_RANGE_DEG)
    pitch = _ordered(jnp.asarray(raw.pitch_logits), PITCH_RANGE_DEG)
    return ShareParams(
        yaw_breakpoints_deg=tuple(yaw[..., i] for i in range(4)),
        pitch_breakpoints_deg=tuple(pitch[..., i] for i in range(2)),
        alpha=jax.nn.sigmoid(jnp.asarray(raw.alpha_logit)),
        beta=jax.nn.sigmoid(jnp.asarray(raw.beta_logit)),
    )


def share_to_raw(share=None) -> ShareRaw:
    """Inverse of :func:`share_from_raw`; weights are clamped into [1e-6, 1 - 1e-6] first."""
    p = _share(share)
    yaw = jnp.stack([jnp.asarray(b, dtype=float) for b in p.yaw_breakpoints_deg], axis=-1)
    pitch = jnp.stack([jnp.asarray(c, dtype=float) for c in p.pitch_breakpoints_deg], axis=-1)
    alpha = jnp.clip(jnp.asarray(p.alpha, dtype=float), _EPS, 1.0 - _EPS)
    beta = jnp.clip(jnp.asarray(p.beta, dtype=float), _EPS, 1.0 - _EPS)
    return ShareRaw(
        _logits(yaw, YAW_RANGE_DEG),
        _logits(pitch, PITCH_RANGE_DEG),
        jnp.log(alpha) - jnp.log1p(-alpha),
        jnp.log(beta) - jnp.log1p(-beta),
    )
