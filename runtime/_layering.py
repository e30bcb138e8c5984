"""From the seven attention angles to joint rotations layered over a base animation.

Distribution (docs/runtime.md): the root yaw turns the whole body (``Hips``); the torso
(torso-on-pelvis) is split over ``Spine`` (40%) and ``Chest`` (60%); the head (head-on-torso)
over ``Neck`` (40%) and ``Head`` (60%); the eye angle goes to ``LeftEye`` and ``RightEye``
alike, or each eye its own angles (vergence, saccades) when they are given. Each joint gets the offset rotation ``Ry(yaw) @ Rx(-pitch)`` in its parent's frame
(the character frame: +x left, +y up, +z forward; yaw left +, pitch up +), which is
post-multiplied onto the base animation's local rotation of that joint, as the paper
overwrites existing motion. Over a rest pose the offsets are the rotations.

Unity (VMC) uses a left-handed frame with +x to the right: a vector ``(x, y, z)`` here is
``(-x, y, z)`` there and a quaternion ``(w, x, y, z)`` here is ``(w, x, -y, -z)`` there.
"""

from __future__ import annotations

import numpy as np

JOINT_SPLIT = (
    # joint, source angle pair (index into the pose vector), share of it
    ("Spine", 4, 0.4),
    ("Chest", 4, 0.6),
    ("Neck", 2, 0.4),
    ("Head", 2, 0.6),
    ("LeftEye", 0, 1.0),
    ("RightEye", 0, 1.0),
)
"""(joint, index of the yaw angle in the pose vector (pitch is the next), share)."""

LAYERED_JOINTS = ("Hips",) + tuple(j for j, _, _ in JOINT_SPLIT)


_LEFT_EYE = LAYERED_JOINTS.index("LeftEye")


def joint_yaw_pitch_deg(pose, eyes=None) -> np.ndarray:
    """Per-joint (yaw, pitch) offsets, degrees, shape ``pose.shape[:-1] + (7, 2)`` in the order
    of :data:`LAYERED_JOINTS` (``Hips`` gets the root yaw and no pitch). ``eyes`` (``(...,
    4)``: left yaw, left pitch, right yaw, right pitch) gives each eye its own angles."""
    pose = np.asarray(pose, dtype=float)
    out = np.zeros(pose.shape[:-1] + (len(LAYERED_JOINTS), 2))
    out[..., 0, 0] = pose[..., 6]
    for i, (_, src, share) in enumerate(JOINT_SPLIT, start=1):
        out[..., i, 0] = share * pose[..., src]
        out[..., i, 1] = share * pose[..., src + 1]
    if eyes is not None:
        eyes = np.asarray(eyes, dtype=float)
        out[..., _LEFT_EYE, :] = eyes[..., 0:2]
        out[..., _LEFT_EYE + 1, :] = eyes[..., 2:4]
    return out


def quat_from_yaw_pitch(yaw_deg, pitch_deg) -> np.ndarray:
    """Quaternion ``(w, x, y, z)`` of ``Ry(yaw) @ Rx(-pitch)`` in the character frame."""
    h = np.radians(np.asarray(yaw_deg, dtype=float)) * 0.5
    p = -np.radians(np.asarray(pitch_deg, dtype=float)) * 0.5
    cy, sy, cp, sp = np.cos(h), np.sin(h), np.cos(p), np.sin(p)
    # (cy, 0, sy, 0) * (cp, sp, 0, 0)
    return np.stack([cy * cp, cy * sp, sy * cp, -sy * sp], axis=-1)


def quat_to_unity(q) -> np.ndarray:
    """A rotation quaternion ``(w, x, y, z)`` of the character frame as Unity's ``(x, y, z, w)``."""
    q = np.asarray(q, dtype=float)
    return np.stack([q[..., 1], -q[..., 2], -q[..., 3], q[..., 0]], axis=-1)


def vec_to_unity(v) -> np.ndarray:
    v = np.asarray(v, dtype=float)
    return np.stack([-v[..., 0], v[..., 1], v[..., 2]], axis=-1)


def quat_multiply(a, b) -> np.ndarray:
    """Hamilton product of ``(w, x, y, z)`` quaternions (apply ``b`` first, then ``a``)."""
    aw, ax, ay, az = np.moveaxis(np.asarray(a, dtype=float), -1, 0)
    bw, bx, by, bz = np.moveaxis(np.asarray(b, dtype=float), -1, 0)
    return np.stack([
        aw * bw - ax * bx - ay * by - az * bz,
        aw * bx + ax * bw + ay * bz - az * by,
        aw * by - ax * bz + ay * bw + az * bx,
        aw * bz + ax * by - ay * bx + az * bw,
    ], axis=-1)


def layer_on_base(base_quat, pose, eyes=None) -> np.ndarray:
    """Base local rotations ``(..., 7, 4)`` (``w, x, y, z``, joints of :data:`LAYERED_JOINTS`)
    with the attention offsets of ``pose`` (and the per-eye ``eyes``) post-multiplied:
    ``base @ offset``."""
    yp = joint_yaw_pitch_deg(pose, eyes)
    return quat_multiply(base_quat, quat_from_yaw_pitch(yp[..., 0], yp[..., 1]))
