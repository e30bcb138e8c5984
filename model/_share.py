"""Exact share ratios as printed in the paper (eq. 1-8), numpy only.

Horizontal (yaw), with breakpoints b1 < b2 < b3 < b4 (paper: 15, 30, 50, 130):

- ``D_E = alpha`` below b1, ``alpha (b2 - |A|) / (b2 - b1)`` on b1..b2, 0 beyond (eq. 3)
- ``D_H = beta (1 - D_E)`` below b3, ``beta (1 - 0.5 (|A| - b3) / (b4 - b3))`` on b3..b4 (eq. 4)
- ``D_B = 1 - D_E - D_H`` (eq. 5)

Because ``D_E = 0`` beyond b2 < b3, eq. 4 is the single expression
``D_H = beta (1 - D_E - 0.5 ramp(|A|; b3, b4))`` with ``ramp`` the clipped linear
ramp from 0 at b3 to 1 at b4; the smooth model uses the same form.

Vertical (pitch), breakpoints c1 < c2 (paper: 10, 20): ``D_E`` as eq. 6,
``D_H = beta (1 - D_E)``, ``D_B = 1 - D_E - D_H`` (eq. 7-8; zero when beta = 1).

Root turn beyond b4 (sec. 3.1, observation 4): the paper says the character
repositions so that the target becomes easier to see. Our rule: the root
(whole body, feet) turns toward the target by exactly ``|A| - b4`` (left for
positive yaw, right for negative), so the remainder ``sign(A) b4`` is shared
by eye, head and torso as at b4. The split is therefore continuous in A
everywhere, and ``eye + head + torso + root = A`` on each axis. Pitch has no
root component. Inputs are not wrapped: callers pass yaw relative to the
current root, normally within [-180, 180].

Importance (sec. 3.2) scales alpha: low 1.0, medium 0.75, high 0.5.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from ._params import IMPORTANCE_SCALE, Params, ShareParams


class ShareAngles(NamedTuple):
    """Per-joint angles of a settled attention shift, degrees (docs/conventions.md)."""

    eye_yaw_deg: object
    eye_pitch_deg: object
    head_yaw_deg: object
    head_pitch_deg: object
    torso_yaw_deg: object
    torso_pitch_deg: object
    root_yaw_deg: object


class ShareRatios(NamedTuple):
    """The ratios D of eq. 2 (root excluded; they apply to the remainder within b4)."""

    eye_yaw: object
    head_yaw: object
    torso_yaw: object
    eye_pitch: object
    head_pitch: object
    torso_pitch: object


def importance_scale(importance) -> object:
    """Alpha multiplier for an importance name (or names, or numbers)."""
    if isinstance(importance, str):
        try:
            return IMPORTANCE_SCALE[importance]
        except KeyError:
            raise ValueError(
                f"importance must be one of {sorted(IMPORTANCE_SCALE)}, got {importance!r}"
            ) from None
    arr = np.asarray(importance)
    if arr.dtype.kind == "O" and arr.size and all(isinstance(x, str) for x in arr.flat):
        arr = arr.astype(str)  # names in an object array (a pandas string column's values)
    if arr.dtype.kind in "US":
        out = np.empty(arr.shape, dtype=float)
        for name, scale in IMPORTANCE_SCALE.items():
            out[arr == name] = scale
        bad = ~np.isin(arr, list(IMPORTANCE_SCALE))
        if bad.any():
            raise ValueError(
                f"importance must be one of {sorted(IMPORTANCE_SCALE)}, got {arr[bad].flat[0]!r}"
            )
        return out
    return arr.astype(float)


def _share_params(params) -> ShareParams:
    if params is None:
        return ShareParams()
    if isinstance(params, Params):
        return params.share
    if isinstance(params, ShareParams):
        return params
    raise TypeError(f"params must be Params, ShareParams or None, got {type(params).__name__}")


def _ramp(xp, x, lo, hi):
    return xp.clip((x - lo) / (hi - lo), 0.0, 1.0)


def _ratios(xp, ax, ay, share: ShareParams, scale, ramp=None) -> ShareRatios:
    """Eq. 3-8 in namespace ``xp`` for ``ax = min(|yaw|, b4)`` and ``ay = |pitch|``.

    ``ramp(x, lo, hi)`` is the clipped linear ramp (default); the smooth model passes its own.
    """
    if ramp is None:
        def ramp(x, lo, hi):
            return _ramp(xp, x, lo, hi)
    b1, b2, b3, b4 = (xp.asarray(b) for b in share.yaw_breakpoints_deg)
    c1, c2 = (xp.asarray(c) for c in share.pitch_breakpoints_deg)
    alpha = xp.asarray(share.alpha) * scale
    beta = xp.asarray(share.beta)
    eye_x = alpha * (1.0 - ramp(ax, b1, b2))
    head_x = beta * (1.0 - eye_x - 0.5 * ramp(ax, b3, b4))
    eye_y = alpha * (1.0 - ramp(ay, c1, c2))
    head_y = beta * (1.0 - eye_y)
    return ShareRatios(eye_x, head_x, 1.0 - eye_x - head_x, eye_y, head_y, 1.0 - eye_y - head_y)


def split_from_ratios(d: ShareRatios, rest, pitch, root) -> tuple:
    """The seven ShareAngles values from ratios ``d``, the yaw ``rest`` within b4, the pitch
    and the root turn (the exact and the smooth model share this step).

    Torso as the remainder keeps eye + head + torso + root == A to rounding.
    """
    eye_x = d.eye_yaw * rest
    head_x = d.head_yaw * rest
    eye_y = d.eye_pitch * pitch
    head_y = d.head_pitch * pitch
    return (eye_x, eye_y, head_x, head_y, rest - eye_x - head_x, pitch - eye_y - head_y, root)


def exact_split(xp, yaw_deg, pitch_deg, share: ShareParams, scale) -> tuple:
    """The exact share model in array namespace ``xp`` (numpy or jax.numpy): the seven
    ShareAngles values as a tuple (not broadcast against each other).

    :func:`share_angles` and the transition model's goals (numpy and JAX) both use it.
    """
    yaw = xp.asarray(yaw_deg)
    pitch = xp.asarray(pitch_deg)
    abs_yaw = xp.abs(yaw)
    b4 = xp.asarray(share.yaw_breakpoints_deg[3])
    root = xp.sign(yaw) * xp.maximum(abs_yaw - b4, 0.0)
    d = _ratios(xp, xp.minimum(abs_yaw, b4), xp.abs(pitch), share, scale)
    return split_from_ratios(d, yaw - root, pitch, root)


def _float_share(params) -> ShareParams:
    """The share parameters with every value a float array (the public numpy entry points)."""
    p = _share_params(params)
    f = lambda x: np.asarray(x, dtype=float)  # noqa: E731
    return ShareParams(
        yaw_breakpoints_deg=tuple(f(b) for b in p.yaw_breakpoints_deg),
        pitch_breakpoints_deg=tuple(f(c) for c in p.pitch_breakpoints_deg),
        alpha=f(p.alpha), beta=f(p.beta), model=p.model,
        eye_start_gain=f(p.eye_start_gain), head_gain=f(p.head_gain),
        eye_range_deg=f(p.eye_range_deg), head_start_gain=f(p.head_start_gain),
    )


def model_split(xp, ops, yaw, pitch, share: ShareParams, scale, starts=(0.0, 0.0, 0.0)):
    """The split of ``share.model``: eq. 3-8 (``paper``: the start plays no part) or the
    eye-range model (:mod:`._eye_range`) with ``starts`` = (eye-in-head yaw, eye-in-head
    pitch, head-on-torso yaw) at the shift's onset, degrees. ``ops`` the eye-range model's
    primitives (exact or smooth); the paper's exact model is :func:`exact_split`."""
    if share.model == "paper":
        return None
    from ._eye_range import eye_range_split

    e0x, e0y, h0x = (xp.asarray(s) for s in starts)
    return eye_range_split(ops, xp.asarray(yaw), xp.asarray(pitch), e0x, e0y, h0x, share,
                           scale)


def share_ratios(yaw_deg, pitch_deg, params=None, *, importance="low") -> ShareRatios:
    """Ratios D of eq. 3-8 for the part of the attention direction within b4."""
    p = _float_share(params)
    ax = np.minimum(np.abs(np.asarray(yaw_deg, dtype=float)), p.yaw_breakpoints_deg[3])
    ay = np.abs(np.asarray(pitch_deg, dtype=float))
    return _ratios(np, ax, ay, p, importance_scale(importance))


def root_yaw_deg(yaw_deg, params=None) -> np.ndarray:
    """Root (whole-body) turn of the rule above: ``sign(A) max(|A| - b4, 0)``."""
    b4 = np.asarray(_share_params(params).yaw_breakpoints_deg[3], dtype=float)
    yaw = np.asarray(yaw_deg, dtype=float)
    return np.sign(yaw) * np.maximum(np.abs(yaw) - b4, 0.0)


def share_angles(yaw_deg, pitch_deg, params=None, *, importance="low", eye_start_yaw_deg=0.0,
                 eye_start_pitch_deg=0.0, head_start_yaw_deg=0.0) -> ShareAngles:
    """Split an attention direction (degrees, yaw left +, pitch up +) over eye, head, torso, root.

    ``params`` is a :class:`Params`, a :class:`ShareParams` or ``None`` (the paper's values).
    ``importance`` is ``"low"``, ``"medium"``, ``"high"`` or an alpha multiplier; arrays broadcast.
    The start (eye-in-head yaw and pitch, head-on-torso yaw at the shift's onset, degrees)
    enters the eye-range model (``params.share.model == "eye_range"``); the returned angles
    are then each joint's change over the shift. The paper's model has no start input.

    >>> a = share_angles(40.0, 15.0)
    >>> float(a.eye_yaw_deg), float(a.head_yaw_deg), float(a.torso_yaw_deg)
    (0.0, 40.0, 0.0)
    >>> float(a.eye_pitch_deg), float(a.head_pitch_deg)
    (7.5, 7.5)
    >>> float(share_angles(150.0, 0.0).root_yaw_deg)
    20.0
    """
    yaw, pitch = np.broadcast_arrays(
        np.asarray(yaw_deg, dtype=float), np.asarray(pitch_deg, dtype=float)
    )
    share = _float_share(params)
    scale = importance_scale(importance)
    if share.model == "paper":
        out = exact_split(np, yaw, pitch, share, scale)
    else:
        from ._eye_range import exact_ops

        starts = tuple(np.asarray(s, dtype=float) for s in (
            eye_start_yaw_deg, eye_start_pitch_deg, head_start_yaw_deg))
        out = model_split(np, exact_ops(np), yaw, pitch, share, scale, starts)
    shape = np.broadcast_shapes(*(np.shape(a) for a in out))
    return ShareAngles(*(np.broadcast_to(a, shape) for a in out))
