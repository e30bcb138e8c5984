"""The transition model (paper sec. 3.3, fig. 7) in JAX: jit-, vmap- and grad-friendly.

Same formulas as the numpy twin (``_transition_np.py`` holds the core, written against an
array namespace); here it runs on ``jax.numpy``. With ``temperature_deg == 0`` (default) the
share split is the exact piecewise model and the eye clip is exact (differentiable almost
everywhere, finite gradients everywhere), equal to the numpy twin to rounding. With
``temperature_deg > 0`` the split is :func:`gazeshare.model.smooth_share_angles` at that
temperature and the eye clip at E_max is a C1 hinge of that width: smooth in every
parameter, for fitting.
"""

from __future__ import annotations

import jax.numpy as jnp

from . import _pytree  # noqa: F401  (registers the parameter dataclasses as pytrees)
from ._smooth import _scale
from ._transition_np import (
    SegmentState,
    TransitionSegment,
    Trajectory,
    attention_delay,
    build_segment,
    channel_state,
    channels_from_pose,
    exact_split,
    rest_state,
    segment_state as _segment_state,
    select,
    split_params,
    velocity_state,
    _transition_params,
)

__all__ = [
    "SegmentState",
    "Trajectory",
    "TransitionSegment",
    "attention_delay_s",
    "retarget",
    "segment_state",
    "segment_trajectory",
    "transition_segment",
    "transition_trajectories",
]


def _is_exact(temperature_deg) -> bool:
    # Static choice of the split: a Python/NumPy zero selects the exact model; anything
    # else (including a traced value) the smooth one.
    try:
        return float(temperature_deg) == 0.0
    except Exception:  # a tracer
        return False


def _split(share, importance, temperature_deg):
    if share.model != "paper":
        from ._eye_range import exact_ops
        from ._smooth import smooth_ops
        from ._transition_np import pose_split

        ops = exact_ops(jnp) if _is_exact(temperature_deg) else smooth_ops(temperature_deg)
        return pose_split(ops, share, _scale(importance))
    if _is_exact(temperature_deg):
        scale = _scale(importance)

        def split(yaw, pitch, *start):
            return exact_split(jnp, yaw, pitch, share, scale)

    else:
        from ._smooth import smooth_share_angles

        def split(yaw, pitch, *start):
            return tuple(
                smooth_share_angles(
                    yaw, pitch, share, importance=importance, temperature_deg=temperature_deg
                )
            )

    return split


def transition_segment(
    target_yaw_deg,
    target_pitch_deg,
    params=None,
    *,
    start=None,
    start_velocity=None,
    onset_s=0.0,
    importance=1.0,
    temperature_deg=0.0,
) -> TransitionSegment:
    """Plan a gaze shift toward (yaw, pitch) deg from ``start`` (default: rest) at ``onset_s``.

    ``params``: Params, (ShareParams, TransitionParams), or None (paper + literature).
    ``start`` / ``start_velocity``: ShareAngles/Trajectory-likes (deg, deg/s), default zero;
    a joint with a start velocity replans at ``onset_s``, one at rest starts after its
    latency. The target is in the frame where ``start.root_yaw_deg`` is measured; its share
    split is taken relative to the current root.
    """
    share, tp = split_params(params)
    pose, _, zero = rest_state(jnp, start)
    vel = velocity_state(jnp, start_velocity)
    p0, v0, a0 = channels_from_pose(jnp, pose, vel, zero)
    soft = 0.0 if _is_exact(temperature_deg) else temperature_deg
    return build_segment(
        jnp, onset_s, p0, v0, a0, pose[:2], jnp.asarray(target_yaw_deg, dtype=float),
        jnp.asarray(target_pitch_deg, dtype=float), share, tp,
        _split(share, importance, temperature_deg), soft,
    )


def segment_state(segment: TransitionSegment, times_s) -> SegmentState:
    """Pose, velocity (deg/s), acceleration (deg/s^2) of a segment at ``times_s``."""
    return _segment_state(jnp, segment, jnp.asarray(times_s, dtype=float))


def segment_trajectory(segment: TransitionSegment, times_s) -> Trajectory:
    """Pose of a segment at ``times_s`` (broadcast against the segment's batch shape)."""
    return segment_state(segment, times_s).pose


def retarget(
    segment: TransitionSegment,
    t_s,
    target_yaw_deg,
    target_pitch_deg,
    params=None,
    *,
    importance=1.0,
    temperature_deg=0.0,
    where=None,
) -> TransitionSegment:
    """A new segment toward a new target continuing from ``segment``'s state at ``t_s``.

    Same semantics as :func:`gazeshare.model.retarget_np`: angle, velocity and acceleration
    continuous at ``t_s``; ``where`` retargets only the rows where it is true.
    """
    share, tp = split_params(params)
    t = jnp.asarray(t_s, dtype=float)
    p0, v0, a0, eye0 = channel_state(jnp, segment, t)
    new = build_segment(
        jnp, t, p0, v0, a0, eye0,
        jnp.asarray(target_yaw_deg, dtype=float), jnp.asarray(target_pitch_deg, dtype=float),
        share, tp, _split(share, importance, temperature_deg), segment.eye_softness_deg,
        previous=segment,
    )
    if where is None:
        return new
    return select(jnp, where, new, segment)


def transition_trajectories(
    times_s,
    target_yaw_deg,
    target_pitch_deg,
    params=None,
    *,
    start=None,
    onset_s=0.0,
    importance=1.0,
    temperature_deg=0.0,
) -> Trajectory:
    """Eye/head/torso/root yaw and pitch (deg) at ``times_s`` of a gaze shift (fig. 7).

    ``times_s`` (seconds, any shape) broadcasts against the target's shape; targets are
    relative to the rest pose at the start (the root at ``start.root_yaw_deg``). ``onset_s``
    is the eye onset: the caller adds T_0 (:func:`attention_delay_s`). Differentiable in
    every parameter, the target, the start and ``onset_s``; jit/vmap-friendly.
    """
    seg = transition_segment(
        target_yaw_deg, target_pitch_deg, params, start=start, onset_s=onset_s,
        importance=importance, temperature_deg=temperature_deg,
    )
    return segment_trajectory(seg, times_s)


def attention_delay_s(transition_params=None, *, cue="none", dbfs=None):
    """T_0 after a cue, seconds; JAX twin of :func:`gazeshare.model.attention_delay_s_np`."""
    tp = _transition_params(transition_params)
    return attention_delay(jnp, tp, cue, None if dbfs is None else jnp.asarray(dbfs))
