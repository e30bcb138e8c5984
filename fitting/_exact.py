"""The exact piecewise share model on per-unit parameter rows (numpy), shared by the share
fit and the goodness-of-fit check (its own module so that neither imports the other)."""

from __future__ import annotations

import numpy as np

from gazeshare.model import share_angles, stack_channels

from ._layout import share_params


def exact_channels(theta, yaw, pitch, importance, fold=False, starts=None):
    """The exact piecewise model (numpy, :func:`gazeshare.model.share_angles`) for
    per-unit parameters ``theta`` (U, P) at targets (U, N): channels (U, N, 7). ``P``
    names the model (eq. 3-8 or the eye-range model, whose ``starts`` (U, N, 3) are the
    eye-in-head yaw, pitch and head-on-torso yaw at onset; default rest)."""
    th = np.asarray(theta, dtype=float)[:, None, :]
    st = np.zeros(np.shape(yaw) + (3,)) if starts is None else np.asarray(starts, dtype=float)
    a = share_angles(yaw, pitch, share_params(th), importance=np.asarray(importance, dtype=float),
                     eye_start_yaw_deg=st[..., 0], eye_start_pitch_deg=st[..., 1],
                     head_start_yaw_deg=st[..., 2])
    return stack_channels(np, a, float(bool(fold)))
