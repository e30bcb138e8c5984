"""The exact piecewise share model on per-unit parameter rows (numpy), shared by the share
fit and the goodness-of-fit check (its own module so that neither imports the other)."""

from __future__ import annotations

import numpy as np

from ._layout import share_params


def exact_channels(theta, yaw, pitch, importance, fold=False):
    """The exact piecewise model (numpy, :func:`gazeshare.model.share_angles`) for
    per-unit parameters ``theta`` (U, 8) at targets (U, N): channels (U, N, 7)."""
    from gazeshare.model import share_angles

    th = np.asarray(theta, dtype=float)[:, None, :]
    sp = share_params(th)
    a = share_angles(yaw, pitch, sp, importance=np.asarray(importance, dtype=float))
    head_x, head_y = a.head_yaw_deg, a.head_pitch_deg
    if fold:
        head_x, head_y = head_x + a.torso_yaw_deg, head_y + a.torso_pitch_deg
    return np.stack([a.eye_yaw_deg, head_x, a.torso_yaw_deg, a.eye_pitch_deg, head_y,
                     a.torso_pitch_deg, a.root_yaw_deg], axis=-1)
