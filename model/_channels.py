"""The measured channels of an attention shift, named once, in one order.

Every table, array and pose in gazeshare that holds the seven angles of a settled
shift holds them in :data:`CHANNELS` order, the order of
:class:`gazeshare.model.ShareAngles`: eye, head, torso (yaw, pitch each), then the
root yaw. The measurement tables name their columns so (docs/conventions.md), the
synthetic noise draws them so, the runtime's pose and the calibration's arrays are
laid out so. Code that needs a subset asks by name (:func:`channel_index`,
:data:`YAW_CHANNELS`, :data:`PITCH_CHANNELS`), never by position.
"""

from __future__ import annotations

from ._share import ShareAngles

CHANNELS = ShareAngles._fields
"""``eye_yaw_deg, eye_pitch_deg, head_yaw_deg, head_pitch_deg, torso_yaw_deg,
torso_pitch_deg, root_yaw_deg``."""
N_CHANNELS = len(CHANNELS)
JOINTS = ("eye", "head", "torso", "root")
YAW_CHANNELS = tuple(c for c in CHANNELS if c.endswith("_yaw_deg"))
"""The yaw channels (eye, head, torso, root)."""
PITCH_CHANNELS = tuple(c for c in CHANNELS if c.endswith("_pitch_deg"))
"""The pitch channels (eye, head, torso)."""
MAX_ANGLE_DEG = 1e5
"""Largest angle a recording or table may hold (some 280 turns: the whole body may turn many
times in a session); beyond it a value is an overflow, a corrupt field, or its scale or unit
is wrong."""


def channel_index(*names) -> list:
    """Positions of the channels ``names`` in :data:`CHANNELS` (a list, for indexing)."""
    return [CHANNELS.index(n) for n in names]


def joint_of(channel: str) -> str:
    """``"eye"``, ``"head"``, ``"torso"`` or ``"root"``."""
    return channel.split("_", 1)[0]


def stack_channels(xp, angles, fold_torso=0.0):
    """The seven angles ``angles`` (a :class:`ShareAngles` or a tuple in
    :data:`CHANNELS` order, arrays that broadcast) as one array ``(..., 7)`` in namespace
    ``xp`` (numpy or jax.numpy).

    ``fold_torso`` (0 or 1; a traced value under JAX) adds the torso to the head: the
    head of a table without torso columns is measured against the pelvis, so it is head
    plus torso of the model."""
    eye_x, eye_y, head_x, head_y, torso_x, torso_y, root = angles
    head_x = head_x + fold_torso * torso_x
    head_y = head_y + fold_torso * torso_y
    parts = xp.broadcast_arrays(eye_x, eye_y, head_x, head_y, torso_x, torso_y, root)
    return xp.stack(parts, axis=-1)
