"""The eye-range share model: eq. 3-8 with the start position, a head gain and the eye's
motor range (docs/share-model.md), written once for numpy (exact) and JAX (smooth).

Real gaze shifts differ from eq. 3-8 in three ways the literature names:

- Stahl 1999 (Exp Brain Res 126:41-54): the head barely moves within an eye-only range;
  beyond it the head's amplitude grows with the gaze amplitude at a slope below 1, so
  the eye keeps part of every large shift. The eye-only range shrinks when the eye
  starts deviated toward the target.
- Freedman & Sparks 1997 (J Neurophysiol 77:2328-2348): the initial eye position
  changes the head's contribution.
- Guitton & Volle 1987 (J Neurophysiol 58:427-459): the eye's motor range limits the
  eye's part of large shifts; the head takes the rest.

The model predicts each joint's *change* over a shift of amplitude ``A`` (yaw, within
b4 after the root turn) and ``P`` (pitch) from the start: the eye-in-head position
``e0`` (yaw), ``p0`` (pitch) and the head-on-torso position ``h0`` (yaw) at onset.
With ``u = e0 sign(A)``, ``v = h0 sign(A)``, ``w = p0 sign(P)`` (positive: already
deviated toward the target)::

    D_E = alpha (1 - g ramp(|A|; b1 - s_e u, b2 - s_e u))
    D_H = beta (1 - D_E - 0.5 ramp(|A|; b3 - s_h v, b4 - s_h v))
    eye = D_E A - over,  head = D_H A + over,  torso = A - eye - head
    over = max(e0 + D_E A - E_m, 0) - max(-E_m - e0 - D_E A, 0)

and vertically ``D_E = alpha (1 - g ramp(|P|; c1 - s_e w, c2 - s_e w))``,
``D_H = beta (1 - D_E)``. The root turn beyond b4 is the paper's. At ``s_e = s_h = 0``,
``g = 1`` and ``E_m = 180`` every term is eq. 3-8's, bit for bit for any eye end
position within +-180 deg (the cap's two hinges are exactly 0 there).

The exact and the smooth model are one function over a set of primitives (``abs``,
``hinge`` = max(x, 0), ``ramp``, ``sign``): numpy's exact ones, or the smooth JAX ones of
:mod:`._smooth` at a temperature.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np


class Ops(NamedTuple):
    """The non-smooth primitives of the model, in one array namespace."""

    xp: object
    abs: object
    hinge: object  # max(x, 0)
    ramp: object  # clip((x - lo) / (hi - lo), 0, 1)
    sign: object


def exact_ops(xp=np) -> Ops:
    """The exact primitives in ``xp`` (numpy or jax.numpy)."""
    return Ops(xp, xp.abs, lambda x: xp.maximum(x, 0.0),
               lambda x, lo, hi: xp.clip((x - lo) / (hi - lo), 0.0, 1.0), xp.sign)


def eye_range_split(ops: Ops, yaw, pitch, eye0_yaw, eye0_pitch, head0_yaw, share,
                    scale) -> tuple:
    """The seven ShareAngles values (eye, head, torso yaw and pitch, root yaw) of the
    eye-range model, for amplitudes ``yaw``/``pitch`` and starts (degrees, broadcast).

    ``share`` is a :class:`gazeshare.model.ShareParams`; ``scale`` the importance
    multiplier of alpha. Torso is the remainder, so the sum is the amplitude on each axis.
    """
    xp = ops.xp
    b1, b2, b3, b4 = (xp.asarray(b) for b in share.yaw_breakpoints_deg)
    c1, c2 = (xp.asarray(c) for c in share.pitch_breakpoints_deg)
    alpha = xp.asarray(share.alpha) * scale
    beta = xp.asarray(share.beta)
    s_e, s_h = xp.asarray(share.eye_start_gain), xp.asarray(share.head_start_gain)
    gain, e_max = xp.asarray(share.head_gain), xp.asarray(share.eye_range_deg)
    root = ops.sign(yaw) * ops.hinge(ops.abs(yaw) - b4)
    rest = yaw - root
    ax, ay = ops.abs(rest), ops.abs(pitch)
    u = s_e * (eye0_yaw * ops.sign(rest))
    v = s_h * (head0_yaw * ops.sign(rest))
    w = s_e * (eye0_pitch * ops.sign(pitch))
    eye_r = alpha * (1.0 - gain * ops.ramp(ax, b1 - u, b2 - u))
    head_r = beta * (1.0 - eye_r - 0.5 * ops.ramp(ax, b3 - v, b4 - v))
    eye_x = eye_r * rest
    end = eye0_yaw + eye_x
    # what the eye cannot take beyond its motor range goes to the head (Guitton & Volle)
    over = ops.hinge(end - e_max) - ops.hinge(-e_max - end)
    eye_x = eye_x - over
    head_x = head_r * rest + over
    eye_ry = alpha * (1.0 - gain * ops.ramp(ay, c1 - w, c2 - w))
    eye_y = eye_ry * pitch
    head_y = beta * (1.0 - eye_ry) * pitch
    return (eye_x, eye_y, head_x, head_y, rest - eye_x - head_x, pitch - eye_y - head_y, root)
