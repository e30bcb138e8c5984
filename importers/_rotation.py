"""Rotation helpers, numpy only, vectorised over a leading sample axis.

Matrices act on column vectors (``v_parent = R @ v_child``). Angles in radians
here (private); the readers convert to degrees at their public edge.
"""

from __future__ import annotations

import numpy as np

_AXIS = {"X": 0, "Y": 1, "Z": 2}


def axis_rotation(axis: str, angle_rad) -> np.ndarray:
    """Rotation matrices about one principal axis, shape ``angle.shape + (3, 3)``."""
    a = np.asarray(angle_rad, dtype=float)
    c, s = np.cos(a), np.sin(a)
    out = np.zeros(a.shape + (3, 3))
    i = _AXIS[axis]
    j, k = (i + 1) % 3, (i + 2) % 3
    out[..., i, i] = 1.0
    out[..., j, j] = c
    out[..., k, k] = c
    out[..., j, k] = -s
    out[..., k, j] = s
    return out


def euler_intrinsic(order: str, angles_rad) -> np.ndarray:
    """Intrinsic Euler angles in ``order`` (e.g. ``"ZXY"``): ``R = R_Z(a0) R_X(a1) R_Y(a2)``.

    This is the BVH convention: the channels' order is the order of the factors.
    ``angles_rad`` has shape ``(..., len(order))``.
    """
    angles = np.asarray(angles_rad, dtype=float)
    out = None
    for n, axis in enumerate(order):
        r = axis_rotation(axis, angles[..., n])
        out = r if out is None else out @ r
    return out


def quaternion_matrix(w, x, y, z) -> np.ndarray:
    """Rotation matrices of (not necessarily normalised) quaternions ``w + xi + yj + zk``."""
    w, x, y, z = (np.asarray(v, dtype=float) for v in (w, x, y, z))
    n = np.sqrt(w * w + x * x + y * y + z * z)
    with np.errstate(invalid="ignore", divide="ignore"):
        w, x, y, z = w / n, x / n, y / n, z / n
    out = np.empty(w.shape + (3, 3))
    out[..., 0, 0] = 1 - 2 * (y * y + z * z)
    out[..., 0, 1] = 2 * (x * y - z * w)
    out[..., 0, 2] = 2 * (x * z + y * w)
    out[..., 1, 0] = 2 * (x * y + z * w)
    out[..., 1, 1] = 1 - 2 * (x * x + z * z)
    out[..., 1, 2] = 2 * (y * z - x * w)
    out[..., 2, 0] = 2 * (x * z - y * w)
    out[..., 2, 1] = 2 * (y * z + x * w)
    out[..., 2, 2] = 1 - 2 * (x * x + y * y)
    return out


def rotvec_matrix(rotvec) -> np.ndarray:
    """Rodrigues rotation vectors (radians, shape ``(..., 3)``) to matrices."""
    v = np.asarray(rotvec, dtype=float)
    theta = np.linalg.norm(v, axis=-1)
    with np.errstate(invalid="ignore", divide="ignore"):
        k = np.where(theta[..., None] > 1e-12, v / theta[..., None], 0.0)
    kx, ky, kz = k[..., 0], k[..., 1], k[..., 2]
    zero = np.zeros_like(kx)
    kmat = np.stack(
        [
            np.stack([zero, -kz, ky], -1),
            np.stack([kz, zero, -kx], -1),
            np.stack([-ky, kx, zero], -1),
        ],
        -2,
    )
    s = np.sin(theta)[..., None, None]
    c = np.cos(theta)[..., None, None]
    eye = np.broadcast_to(np.eye(3), kmat.shape)
    return eye + s * kmat + (1 - c) * (kmat @ kmat)


def direction_yaw_pitch_deg(forward, left, up):
    """Yaw (positive left) and pitch (positive up) in degrees of a direction vector.

    The direction is given by its components along the frame's forward, left and up
    axes: yaw = atan2(left, forward), pitch = atan2(up, horizontal length) (Fick order,
    yaw first, as docs/conventions.md has it for eye, head and torso alike).
    """
    forward, left, up = (np.asarray(v, dtype=float) for v in (forward, left, up))
    yaw = np.degrees(np.arctan2(left, forward))
    pitch = np.degrees(np.arctan2(up, np.hypot(forward, left)))
    return yaw, pitch


def wrap_deg(angle_deg):
    """Wrap degrees to [-180, 180)."""
    return (np.asarray(angle_deg, dtype=float) + 180.0) % 360.0 - 180.0


def unwrap_deg(angle_deg):
    """Unwrap a degree series (0..360 wraps removed), NaN-tolerant."""
    a = np.asarray(angle_deg, dtype=float).copy()
    ok = np.isfinite(a)
    if ok.sum() > 1:
        a[ok] = np.degrees(np.unwrap(np.radians(a[ok])))
    return a
