"""The exact piecewise share model on per-unit parameter rows (numpy), shared by the share
fit and the goodness-of-fit check (its own module so that neither imports the other)."""

from __future__ import annotations

import numpy as np

from gazeshare.model import share_angles, stack_channels

from ._layout import share_params


def exact_channels(theta, yaw, pitch, importance, fold=False):
    """The exact piecewise model (numpy, :func:`gazeshare.model.share_angles`) for
    per-unit parameters ``theta`` (U, P) at targets (U, N): channels (U, N, 7)."""
    th = np.asarray(theta, dtype=float)[:, None, :]
    a = share_angles(yaw, pitch, share_params(th), importance=np.asarray(importance, dtype=float))
    return stack_channels(np, a, float(bool(fold)))
