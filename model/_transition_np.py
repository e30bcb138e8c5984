"""The transition model (paper sec. 3.3, fig. 7): exact numpy twin and the shared core.

The model, in one paragraph (details and sources in ``docs/transition.md``). A gaze shift
toward the attention direction A (yaw, pitch; relative to the current root) is planned as
minimum-jerk (quintic) segments on seven channels: the *gaze* (yaw, pitch), the head
(yaw, pitch), the torso (yaw, pitch) and the root (yaw). Each channel goes from its current
state (angle, velocity, acceleration) to its goal in a closed-form quintic, so that a new
target arriving mid-movement continues from the current state without jumps (C2 on every
channel that is not clipped). The goals are the share model's split (eq. 1-8, with the root
turn beyond b4), the gaze goal is A itself. The eye is not a channel of its own:

    E(t) = clip(G(t) - H(t) - B(t) - R(t), -L, L),   L = max(E_max, |E_goal|, |E_start|)

This yields the four steps of fig. 7: (1) the gaze starts first and the eye carries it (the
head has not started); (2) the eye saturates at E_max while the head turns; (3) the torso
starts after the head; (4) once eye + head + torso reach A the eye counter-rotates, holding
the gaze on the target, while head and torso finish. For a shift from rest toward A > 0 this
is ``min(S(t), A - H(t) - B(t))`` with the saccade S carried by the gaze profile.

Timing (``TransitionParams``): gaze duration from the saccade main sequence,
``1.875 |dG| / V(|dG|)``, ``V(a) = Vmax (1 - exp(-a / C))``; head, torso, root durations
``base + per_deg * amplitude`` (amplitude over yaw and pitch together, so each joint moves
in a straight line in angle space); onsets: gaze at ``onset_s``, head ``head_latency_s``
later, torso ``torso_latency_s`` after the head, root ``root_latency_s`` after the torso.
``onset_s`` is the eye onset: the caller adds T_0 (:func:`attention_delay_s_np`).

The core functions take the array namespace ``xp`` (numpy here, ``jax.numpy`` in
``_transition.py``), so the numpy twin and the JAX model are one set of formulas; this
module never imports JAX.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

from . import _channels
from ._params import Params, ShareParams, TransitionParams
from ._share import ShareAngles, exact_split, importance_scale

CHANNELS = tuple(c.replace("eye_", "gaze_", 1) for c in _channels.CHANNELS)
"""The last axis of every :class:`TransitionSegment` array: the measured channels
(:data:`gazeshare.model.CHANNELS`, in that order), the eye's as the gaze it plans."""

JOINTS = ("gaze", "head", "torso", "root")
_JOINT_CHANNELS = ((0, 1), (2, 3), (4, 5), (6,))

MIN_JERK_PEAK_RATIO = 1.875
"""Peak over mean velocity of the minimum-jerk profile: duration = 1.875 amplitude / peak."""

AMPLITUDE_EPS_DEG = 1e-6
"""Amplitudes are ``sqrt(|d|^2 + eps^2)``: smooth at zero, so gradients stay finite."""

_ACTIVE_EPS = 1e-12


class Trajectory(ShareAngles):
    """Per-joint angles over time, degrees; the fields of :class:`ShareAngles`."""

    __slots__ = ()


class TransitionSegment(NamedTuple):
    """A planned gaze shift in closed form; every array has shape ``batch + (7,)`` over
    :data:`CHANNELS` except ``eye_limit_deg`` (``batch + (2,)``: yaw, pitch),
    ``eye_softness_deg`` (``batch``) and ``coef_deg`` (``batch + (6, 7)``: the polynomial
    coefficients c0..c5 in tau, derived from the others when the segment is built).

    Channel c follows, for ``tau = clip((t - start_s) / duration_s, 0, 1)``,
    ``p0 + v0 D hv(tau) + a0 D^2 ha(tau) + (goal - p0) hp(tau)`` (quintic Hermite: starts
    with p0, v0, a0, ends at goal with zero velocity and acceleration); before its start a
    channel holds p0 (its v0 and a0 are then zero by construction).
    """

    start_s: object
    duration_s: object
    p0_deg: object
    v0_deg_s: object
    a0_deg_s2: object
    goal_deg: object
    eye_limit_deg: object
    eye_softness_deg: object
    coef_deg: object


class SegmentState(NamedTuple):
    """Pose, velocity (deg/s) and acceleration (deg/s^2) of a segment at given times."""

    pose: Trajectory
    velocity: Trajectory
    acceleration: Trajectory


# ---------------------------------------------------------------------------
# Parameters


def split_params(params) -> tuple:
    """``(ShareParams, TransitionParams)`` from a Params, a pair, either one, or None."""
    if params is None:
        return ShareParams(), TransitionParams()
    if isinstance(params, Params):
        return params.share, params.transition
    if isinstance(params, ShareParams):
        return params, TransitionParams()
    if isinstance(params, TransitionParams):
        return ShareParams(), params
    if isinstance(params, tuple) and len(params) == 2:
        share, transition = params
        if isinstance(share, ShareParams) and isinstance(transition, TransitionParams):
            return share, transition
    raise TypeError(
        "params must be Params, (ShareParams, TransitionParams), ShareParams, "
        f"TransitionParams or None, got {type(params).__name__}"
    )


def _transition_params(params) -> TransitionParams:
    if isinstance(params, TransitionParams):
        return params
    return split_params(params)[1]


# ---------------------------------------------------------------------------
# The core, generic over the array namespace xp (numpy or jax.numpy).


def _norm(xp, parts):
    total = AMPLITUDE_EPS_DEG**2
    for part in parts:
        total = total + part * part
    return xp.sqrt(total)


def _gaze_duration(xp, amplitude, tp):
    # 1.875 a / (Vmax (1 - exp(-a / C))); a >= eps > 0, so no 0/0.
    scale = xp.asarray(tp.eye_velocity_scale_deg)
    peak = xp.asarray(tp.eye_peak_velocity_deg_s)
    return MIN_JERK_PEAK_RATIO * amplitude / (peak * -xp.expm1(-amplitude / scale))


def _fresh_duration(xp, joint, amplitude, tp):
    """Duration of a movement from rest of ``amplitude`` deg for joint 0..3 (gaze..root)."""
    if joint == 0:
        return _gaze_duration(xp, amplitude, tp)
    name = JOINTS[joint]
    base = xp.asarray(getattr(tp, f"{name}_duration_base_s"))
    return base + xp.asarray(getattr(tp, f"{name}_duration_per_deg_s")) * amplitude


def _latencies(xp, tp):
    zero = xp.zeros(())
    return (
        zero,
        xp.asarray(tp.head_latency_s),
        xp.asarray(tp.torso_latency_s),
        xp.asarray(tp.root_latency_s),
    )


def _ramp_hinge(xp, x, k):
    """C1 hinge >= max(x, 0), equal to it for |x| >= k: (x + k)^2 / 4k in between.

    Returns the value and its first and second derivatives; k = 0 gives the exact hinge.
    """
    k_safe = xp.where(k > 0.0, k, 1.0)
    inside = (x > -k) & (x < k)
    value = xp.where(x >= k, x, xp.where(inside, (x + k) ** 2 / (4.0 * k_safe), 0.0))
    slope = xp.where(x >= k, 1.0, xp.where(inside, (x + k) / (2.0 * k_safe), 0.0))
    curve = xp.where(inside, 1.0 / (2.0 * k_safe), 0.0)
    return value, slope, curve


def _clip_eye(xp, raw, raw_v, raw_a, limit, soft):
    """Eye angle, velocity and acceleration: raw clipped to [-limit, limit] (C1 if soft > 0)."""
    hi, hi_s, hi_c = _ramp_hinge(xp, raw - limit, soft)
    lo, lo_s, lo_c = _ramp_hinge(xp, -raw - limit, soft)
    gain = 1.0 - hi_s - lo_s
    eye = raw - hi + lo
    eye_v = raw_v * gain
    eye_a = raw_a * gain - raw_v * raw_v * (hi_c - lo_c)
    return eye, eye_v, eye_a


def _coefficients(xp, p0, v0, a0, goal, d):
    """Coefficients c0..c5 in tau of the quintic Hermite segment (see TransitionSegment)."""
    vd = v0 * d
    ad = a0 * d * d
    delta = goal - p0
    return (
        p0,
        vd,
        0.5 * ad,
        10.0 * delta - 6.0 * vd - 1.5 * ad,
        -15.0 * delta + 8.0 * vd + 1.5 * ad,
        6.0 * delta - 3.0 * vd - 0.5 * ad,
    )


def _tau(xp, seg, t):
    s = t - seg.start_s
    return s, xp.minimum(xp.maximum(s / seg.duration_s, 0.0), 1.0)


def _quintic_pose(xp, seg, t):
    c = seg.coef_deg
    _, tau = _tau(xp, seg, t)
    return ((((c[..., 5, :] * tau + c[..., 4, :]) * tau + c[..., 3, :]) * tau + c[..., 2, :]) * tau
            + c[..., 1, :]) * tau + c[..., 0, :]


def _quintic(xp, seg, t):
    """Channel angles, velocities, accelerations at times t (shape batch[..., None])."""
    c = seg.coef_deg
    c1, c2, c3, c4, c5 = (c[..., i, :] for i in range(1, 6))
    s, tau = _tau(xp, seg, t)
    d = seg.duration_s
    p = _quintic_pose(xp, seg, t)
    # zero before the start and after the end (tau clipped), hence the where on s
    started = (s >= 0.0) & (s <= d)
    v = ((((5.0 * c5 * tau + 4.0 * c4) * tau + 3.0 * c3) * tau + 2.0 * c2) * tau + c1) / d
    a = (((20.0 * c5 * tau + 12.0 * c4) * tau + 6.0 * c3) * tau + 2.0 * c2) / (d * d)
    return p, xp.where(started, v, 0.0), xp.where(started, a, 0.0)


def segment_state(xp, seg: TransitionSegment, times_s, channels=None) -> SegmentState:
    """Pose, velocity and acceleration of ``seg`` at ``times_s`` (broadcast with the batch).

    ``channels``: the channel states ``_quintic(xp, seg, times_s[..., None])`` if known.
    """
    t = xp.asarray(times_s)[..., None]
    p, v, a = _quintic(xp, seg, t) if channels is None else channels

    def chan(x, i):
        return x[..., i]

    body = [p[..., 2] + p[..., 4] + p[..., 6], p[..., 3] + p[..., 5]]
    body_v = [v[..., 2] + v[..., 4] + v[..., 6], v[..., 3] + v[..., 5]]
    body_a = [a[..., 2] + a[..., 4] + a[..., 6], a[..., 3] + a[..., 5]]
    eye = []
    for axis in (0, 1):
        eye.append(
            _clip_eye(
                xp,
                chan(p, axis) - body[axis],
                chan(v, axis) - body_v[axis],
                chan(a, axis) - body_a[axis],
                seg.eye_limit_deg[..., axis],
                seg.eye_softness_deg,
            )
        )

    def traj(k, x):
        return Trajectory(
            eye[0][k], eye[1][k], x[..., 2], x[..., 3], x[..., 4], x[..., 5], x[..., 6]
        )

    return SegmentState(traj(0, p), traj(1, v), traj(2, a))


def channels_from_pose(xp, pose, velocity, acceleration):
    """Channel states (lists of 7: gaze = eye + head + torso (+ root), head, torso, root)."""

    def chans(x):
        x = [xp.asarray(v) for v in x]
        return [x[0] + x[2] + x[4] + x[6], x[1] + x[3] + x[5], *x[2:]]

    return chans(pose), chans(velocity), chans(acceleration)


def channel_state(xp, seg: TransitionSegment, t_s):
    """Channel angles, velocities, accelerations (lists of 7) and the eye at ``t_s``.

    The gaze channel is the *planned* gaze: while the eye is clipped it runs ahead of the
    actual gaze, and continuing from it keeps the eye continuous and makes re-sending the
    same target a no-op.
    """
    t = xp.asarray(t_s)
    p, v, a = _quintic(xp, seg, t[..., None])
    pose = segment_state(xp, seg, t, (p, v, a)).pose
    split = [[x[..., c] for c in range(7)] for x in (p, v, a)]
    return split[0], split[1], split[2], (pose.eye_yaw_deg, pose.eye_pitch_deg)


def build_segment(
    xp,
    onset_s,
    p0,
    v0,
    a0,
    eye0,
    target_yaw_deg,
    target_pitch_deg,
    share,
    tp,
    split,
    softness_deg,
    *,
    previous: TransitionSegment | None = None,
):
    """Plan a segment from channel states ``p0, v0, a0`` (lists of 7 batch arrays).

    ``eye0`` is the current eye (yaw, pitch). ``split(yaw, pitch, root0, base, base_eye)``
    returns the seven share angles of the attention direction relative to the current root
    ``root0`` (the joints' goals); ``base``/``base_eye`` are the channels and eye the shift
    starts from (:func:`pose_split`, for a model whose split depends on the start). Without ``previous`` a
    joint whose velocity and acceleration are zero starts after its latency and a moving one
    at ``onset_s``. With ``previous`` (a retarget at ``onset_s``) a joint whose previous start
    lies ahead keeps that start, one still moving replans at ``onset_s`` keeping its planned
    end time (plus a share of a fresh duration that grows with the goal change), one at rest
    starts after its latency.
    """
    eye = (xp.asarray(eye0[0]), xp.asarray(eye0[1]))
    root0 = p0[6]
    target_yaw = xp.asarray(target_yaw_deg)
    target_pitch = xp.asarray(target_pitch_deg)
    # where the shift starts from, for a split that depends on the start: the pose the
    # previous plan is heading to (the pose itself once it has settled), so re-sending
    # the same target mid-movement changes nothing
    base = p0 if previous is None else [previous.goal_deg[..., c] for c in range(7)]
    base_eye = eye if previous is None else (base[0] - base[2] - base[4] - base[6],
                                             base[1] - base[3] - base[5])
    g = split(target_yaw - root0, target_pitch, root0, base, base_eye)
    goal = [target_yaw, target_pitch, g[2], g[3], g[4], g[5], root0 + g[6]]

    amplitudes = tuple(
        _norm(xp, [goal[c] - p0[c] for c in chans]) for chans in _JOINT_CHANNELS
    )
    fresh = [_fresh_duration(xp, j, amplitudes[j], tp) for j in range(4)]
    latency = _latencies(xp, tp)
    onset = xp.asarray(onset_s)

    starts, durations = [], []
    upstream = onset
    for j, chans in enumerate(_JOINT_CHANNELS):
        if previous is None:
            activity = sum(xp.abs(v0[c]) + xp.abs(a0[c]) for c in chans)
            moving = activity > _ACTIVE_EPS
            start = xp.where(moving, onset, upstream + latency[j])
            duration = fresh[j]
        else:
            c0 = chans[0]
            old_start = previous.start_s[..., c0]
            old_end = old_start + previous.duration_s[..., c0]
            activity = sum(
                xp.abs(previous.goal_deg[..., c] - previous.p0_deg[..., c])
                + xp.abs(previous.v0_deg_s[..., c])
                + xp.abs(previous.a0_deg_s2[..., c])
                for c in chans
            )
            pending = onset < old_start
            moving = (~pending) & (onset < old_end) & (activity > _ACTIVE_EPS)
            change2 = sum((goal[c] - previous.goal_deg[..., c]) ** 2 for c in chans)
            change = xp.sqrt(change2 + AMPLITUDE_EPS_DEG**2)
            change_duration = _fresh_duration(xp, j, change, tp)
            # exactly zero for an unchanged goal (idempotent), smooth in the change
            extra = change_duration * -xp.expm1(-change2 / xp.asarray(tp.retarget_scale_deg) ** 2)
            remaining = xp.where(moving, old_end - onset, 1.0)
            start = xp.where(pending, old_start, xp.where(moving, onset, upstream + latency[j]))
            duration = xp.where(moving, remaining + extra, fresh[j])
        starts.append(start)
        durations.append(duration)
        upstream = start

    start_c = [starts[j] for j, chans in enumerate(_JOINT_CHANNELS) for _ in chans]
    dur_c = [durations[j] for j, chans in enumerate(_JOINT_CHANNELS) for _ in chans]
    limit = [
        xp.maximum(xp.maximum(xp.asarray(tp.eye_max_deg), xp.abs(g[0])), xp.abs(eye[0])),
        xp.maximum(xp.maximum(xp.asarray(tp.eye_max_pitch_deg), xp.abs(g[1])), xp.abs(eye[1])),
    ]
    soft = xp.asarray(softness_deg)
    fields7 = (start_c, dur_c, p0, v0, a0, goal)
    flat = [x for group in fields7 for x in group] + limit + [soft]
    flat = xp.broadcast_arrays(*flat)
    stacked = [xp.stack(flat[7 * i : 7 * i + 7], axis=-1) for i in range(6)]
    coef = xp.stack(_coefficients(xp, *stacked[2:], stacked[1]), axis=-2)
    return TransitionSegment(*stacked, xp.stack(flat[42:44], axis=-1), flat[44], coef)


def attention_delay(xp, tp: TransitionParams, cue: str, dbfs):
    """T_0 for a cue (see :func:`attention_delay_s_np`)."""
    t0 = xp.asarray(tp.t0_s)
    t_min = xp.asarray(tp.t0_min_s)
    t_max = xp.asarray(tp.t0_max_s)
    if cue == "none":
        scale = 1.0
    elif cue == "motion":
        scale = xp.asarray(tp.t0_motion_scale)
    elif cue == "speech":
        if dbfs is None:
            raise ValueError("attention_delay_s(cue='speech') needs the speech level dbfs")
        louder_db = xp.asarray(dbfs) - xp.asarray(tp.t0_speech_ref_dbfs)
        scale = xp.exp2(-louder_db / xp.asarray(tp.t0_speech_db_per_halving))
    else:
        raise ValueError(f"cue must be 'none', 'motion' or 'speech', got {cue!r}")
    return xp.clip(t_min + (t0 - t_min) * scale, t_min, t_max)


def rest_state(xp, start):
    """(pose, zero velocity, zero acceleration) from a ShareAngles/Trajectory-like or None."""
    if start is None:
        pose = (xp.zeros(()),) * 7
    else:
        pose = tuple(xp.asarray(getattr(start, name)) for name in Trajectory._fields)
    zero = (xp.zeros(()),) * 7
    return pose, zero, zero


def velocity_state(xp, start_velocity):
    if start_velocity is None:
        return (xp.zeros(()),) * 7
    return tuple(xp.asarray(getattr(start_velocity, name)) for name in Trajectory._fields)


def select(xp, mask, new, old):
    """Rows of ``new`` where ``mask`` (batch-shaped bool) is true, else ``old``."""
    mask = xp.asarray(mask)
    out = []
    for a, b in zip(new, old):
        m = xp.reshape(mask, mask.shape + (1,) * (a.ndim - mask.ndim))
        out.append(xp.where(m, a, b))
    return type(new)(*out)


# ---------------------------------------------------------------------------
# The numpy public API


def pose_split(ops, share, scale):
    """The goals of a shift under the eye-range model (docs/share-model.md): its split
    predicts each joint's change from the shift's amplitude (the target minus the current
    gaze) and its start (the current eye-in-head and head-on-torso angles), so a goal is
    the current angle plus its change. ``ops``: the model's primitives (exact or smooth)."""
    from ._eye_range import eye_range_split

    def split(yaw, pitch, root0, p0, eye0):
        d = eye_range_split(ops, yaw + root0 - p0[0], pitch - p0[1], eye0[0], eye0[1], p0[2],
                            share, scale)
        return (eye0[0] + d[0], eye0[1] + d[1], p0[2] + d[2], p0[3] + d[3], p0[4] + d[4],
                p0[5] + d[5], p0[6] + d[6] - root0)

    return split


def _np_split(share, importance):
    scale = importance_scale(importance)
    if share.model != "paper":
        from ._eye_range import exact_ops

        return pose_split(exact_ops(np), share, np.asarray(scale, dtype=float))

    def split(yaw, pitch, *start):
        return exact_split(np, yaw, pitch, share, scale)

    return split


def _check_exact(temperature_deg):
    if np.any(np.asarray(temperature_deg) != 0.0):
        raise ValueError(
            "the numpy twin is the exact model: temperature_deg must be 0 "
            "(the smooth path is gazeshare.model.transition_trajectories)"
        )


def transition_segment_np(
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
    """Plan a gaze shift toward (yaw, pitch) from ``start`` (default rest) at ``onset_s``.

    ``start`` and ``start_velocity`` are ShareAngles/Trajectory-likes (deg, deg/s); the target
    is in the frame of ``start.root_yaw_deg``'s zero, and its share split is taken relative
    to the current root. Arrays broadcast to the segment's batch shape.
    """
    _check_exact(temperature_deg)
    share, tp = split_params(params)
    pose, _, zero = rest_state(np, start)
    vel = velocity_state(np, start_velocity)
    p0, v0, a0 = channels_from_pose(np, pose, vel, zero)
    return build_segment(
        np, onset_s, p0, v0, a0, pose[:2], np.asarray(target_yaw_deg, dtype=float),
        np.asarray(target_pitch_deg, dtype=float), share, tp, _np_split(share, importance), 0.0,
    )


def segment_state_np(segment: TransitionSegment, times_s) -> SegmentState:
    """Pose, velocity and acceleration of a segment at ``times_s`` (closed form)."""
    return segment_state(np, segment, np.asarray(times_s, dtype=float))


def segment_trajectory_np(segment: TransitionSegment, times_s) -> Trajectory:
    """Pose of a segment at ``times_s`` (broadcast against the segment's batch shape).

    The runtime's per-tick call: about twenty numpy operations whatever the batch size.
    """
    t = np.asarray(times_s, dtype=float)[..., None]
    p = _quintic_pose(np, segment, t)
    if np.any(segment.eye_softness_deg):
        return segment_state(np, segment, t[..., 0]).pose
    raw = p @ _EYE_FROM_CHANNELS
    limit = segment.eye_limit_deg
    eye = np.minimum(np.maximum(raw, -limit), limit)
    return Trajectory(
        eye[..., 0], eye[..., 1], p[..., 2], p[..., 3], p[..., 4], p[..., 5], p[..., 6]
    )


# eye = gaze - head - torso (- root on yaw), as a (7, 2) matrix
_EYE_FROM_CHANNELS = np.array(
    [[1.0, 0.0], [0.0, 1.0], [-1.0, 0.0], [0.0, -1.0], [-1.0, 0.0], [0.0, -1.0], [-1.0, 0.0]]
)


def retarget_np(
    segment: TransitionSegment,
    t_s,
    target_yaw_deg,
    target_pitch_deg,
    params=None,
    *,
    importance=1.0,
    where=None,
) -> TransitionSegment:
    """A new segment toward a new target, continuing from ``segment``'s state at ``t_s``.

    Angle, velocity and acceleration of every channel are continuous at ``t_s``. Call it at
    the time the new shift begins (cue time + T_0). ``where`` (batch-shaped bool) retargets
    only those rows and keeps the others.
    """
    share, tp = split_params(params)
    t = np.asarray(t_s, dtype=float)
    if where is None or (np.size(where) == 1 and np.all(where)):
        fast = _retarget_one(segment, t, target_yaw_deg, target_pitch_deg, share, tp,
                             importance, np.shape(where))
        if fast is not None:
            return fast
    p0, v0, a0, eye0 = channel_state(np, segment, t)
    new = build_segment(
        np, t, p0, v0, a0, eye0,
        np.asarray(target_yaw_deg, dtype=float), np.asarray(target_pitch_deg, dtype=float),
        share, tp, _np_split(share, importance), segment.eye_softness_deg, previous=segment,
    )
    if where is None:
        return new
    return select(np, where, new, segment)


def transition_trajectories_np(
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
    """Eye/head/torso/root angles (degrees) at ``times_s`` of a gaze shift (fig. 7).

    Exact numpy twin of :func:`gazeshare.model.transition_trajectories`; ``times_s`` broadcasts
    against the target's shape. ``onset_s`` is the eye onset: add T_0
    (:func:`attention_delay_s_np`) yourself.
    """
    seg = transition_segment_np(
        target_yaw_deg, target_pitch_deg, params, start=start, onset_s=onset_s,
        importance=importance, temperature_deg=temperature_deg,
    )
    return segment_trajectory_np(seg, times_s)


def attention_delay_s_np(transition_params=None, *, cue="none", dbfs=None):
    """T_0, the time to direct attention after a cue (paper sec. 3.2, 6.2, 6.3), seconds.

    ``cue="none"``: ``t0_s``; ``"motion"`` (sudden movement, sec. 6.2): the reducible part
    ``t0_s - t0_min_s`` times ``t0_motion_scale``; ``"speech"`` (sec. 6.3, needs ``dbfs``):
    the reducible part halved every ``t0_speech_db_per_halving`` dB above
    ``t0_speech_ref_dbfs`` (doubled every as many dB below). Kept in [t0_min_s, t0_max_s].
    """
    tp = _transition_params(transition_params)
    out = attention_delay(np, tp, cue, None if dbfs is None else np.asarray(dbfs, dtype=float))
    return out


# ---------------------------------------------------------------------------
# One row in scalar arithmetic: the runtime's common case (one character starting a shift).
# Same formulas and operation order as build_segment / channel_state above (the vectorised
# path), on Python floats: a numpy call costs about a microsecond whatever its size, and a
# retarget is ~200 of them. Used by retarget_np when everything is a single row.

_SHARE_FIELDS = ("yaw_breakpoints_deg", "pitch_breakpoints_deg", "alpha", "beta")
_scalar_cache: list = [None, None, None]  # (share, tp, floats) of the last call


def _scalar_params(share, tp):
    """The parameters as Python floats, or None when any of them is batched."""
    cache = _scalar_cache
    if cache[0] is share and cache[1] is tp:
        return cache[2]
    b, c = tuple(share.yaw_breakpoints_deg), tuple(share.pitch_breakpoints_deg)
    fields = {f: getattr(tp, f) for f in tp.__dataclass_fields__}
    leaves = (*b, *c, share.alpha, share.beta, *fields.values())
    if len(b) != 4 or len(c) != 2 or any(np.ndim(x) != 0 for x in leaves):
        return None  # batched parameters: the vectorised path
    try:
        vals = (tuple(float(x) for x in b), tuple(float(x) for x in c), float(share.alpha),
                float(share.beta), {f: float(v) for f, v in fields.items()})
    except (TypeError, ValueError):
        return None
    cache[:] = [share, tp, vals]
    return vals


def _retarget_one(segment, t, yaw, pitch, share, tp, importance, where_shape=()):
    """:func:`retarget_np` for a single row in scalar math, or None when not applicable."""
    if share.model != "paper":
        return None  # the scalar goals below are eq. 3-8's; the vectorised path splits
    yaw = np.asarray(yaw, dtype=float)
    pitch = np.asarray(pitch, dtype=float)
    scale = np.asarray(importance_scale(importance), dtype=float)
    start = np.asarray(segment.start_s)
    if not (start.size == 7 and t.size == 1 and yaw.size == 1 and pitch.size == 1
            and scale.size == 1):
        return None
    soft = np.asarray(segment.eye_softness_deg)
    if soft.size != 1 or float(soft.reshape(())) != 0.0:
        return None
    pv = _scalar_params(share, tp)
    if pv is None:
        return None
    try:
        batch = np.broadcast_shapes(start.shape[:-1], soft.shape, t.shape, yaw.shape,
                                    pitch.shape, scale.shape, where_shape)
    except ValueError:
        return None
    (b1, b2, b3, b4), (c1, c2), alpha, beta, q = pv
    ts = float(t.reshape(()))
    ty = float(yaw.reshape(()))
    tpi = float(pitch.reshape(()))
    if not (math.isfinite(ts) and math.isfinite(ty) and math.isfinite(tpi)):
        return None  # the vectorised path propagates NaN/inf as it always did
    st = start.reshape(7).tolist()
    du = np.asarray(segment.duration_s).reshape(7).tolist()
    coef = np.asarray(segment.coef_deg).reshape(6, 7).T.tolist()
    lim = np.asarray(segment.eye_limit_deg).reshape(2).tolist()
    prev_p0 = np.asarray(segment.p0_deg).reshape(7).tolist()
    prev_v0 = np.asarray(segment.v0_deg_s).reshape(7).tolist()
    prev_a0 = np.asarray(segment.a0_deg_s2).reshape(7).tolist()
    prev_goal = np.asarray(segment.goal_deg).reshape(7).tolist()

    # channel state at ts (_quintic)
    p0, v0, a0 = [], [], []
    for ch in range(7):
        c0_, c1_, c2_, c3_, c4_, c5_ = coef[ch]
        d = du[ch]
        s = ts - st[ch]
        tau = min(max(s / d, 0.0), 1.0)
        p0.append(((((c5_ * tau + c4_) * tau + c3_) * tau + c2_) * tau + c1_) * tau + c0_)
        if s >= 0.0 and s <= d:
            v0.append(((((5.0 * c5_ * tau + 4.0 * c4_) * tau + 3.0 * c3_) * tau
                        + 2.0 * c2_) * tau + c1_) / d)
            a0.append((((20.0 * c5_ * tau + 12.0 * c4_) * tau + 6.0 * c3_) * tau
                       + 2.0 * c2_) / (d * d))
        else:
            v0.append(0.0)
            a0.append(0.0)
    # the eye (segment_state with softness 0: raw - max(raw - L, 0) + max(-raw - L, 0))
    body = (p0[2] + p0[4] + p0[6], p0[3] + p0[5])
    eye = []
    for axis in (0, 1):
        raw = p0[axis] - body[axis]
        hi = raw - lim[axis]
        lo = -raw - lim[axis]
        eye.append(raw - (hi if hi >= 0.0 else 0.0) + (lo if lo >= 0.0 else 0.0))

    # goals: the share split relative to the current root (exact_split)
    sc = float(scale.reshape(()))
    root0 = p0[6]
    y = ty - root0
    a_alpha = alpha * sc
    abs_yaw = abs(y)
    sign = 1.0 if y > 0.0 else (-1.0 if y < 0.0 else 0.0)
    root = sign * max(abs_yaw - b4, 0.0)
    rest = y - root
    ax = min(abs_yaw, b4)
    ay = abs(tpi)
    eye_x = a_alpha * (1.0 - min(max((ax - b1) / (b2 - b1), 0.0), 1.0))
    head_x = beta * (1.0 - eye_x - 0.5 * min(max((ax - b3) / (b4 - b3), 0.0), 1.0))
    eye_y = a_alpha * (1.0 - min(max((ay - c1) / (c2 - c1), 0.0), 1.0))
    head_y = beta * (1.0 - eye_y)
    ex = eye_x * rest
    hx = head_x * rest
    ey = eye_y * tpi
    hy = head_y * tpi
    g = (ex, ey, hx, hy, rest - ex - hx, tpi - ey - hy, root)
    goal = [ty, tpi, g[2], g[3], g[4], g[5], root0 + g[6]]

    eps2 = AMPLITUDE_EPS_DEG**2
    peak = q["eye_peak_velocity_deg_s"]
    vscale = q["eye_velocity_scale_deg"]
    rscale2 = q["retarget_scale_deg"] ** 2

    def fresh_duration(j, a):
        if j == 0:
            return MIN_JERK_PEAK_RATIO * a / (peak * -math.expm1(-a / vscale))
        name = JOINTS[j]
        return q[f"{name}_duration_base_s"] + q[f"{name}_duration_per_deg_s"] * a

    latency = (0.0, q["head_latency_s"], q["torso_latency_s"], q["root_latency_s"])
    start_c, dur_c = [0.0] * 7, [0.0] * 7
    upstream = ts
    for j, chans in enumerate(_JOINT_CHANNELS):
        total = eps2
        for c in chans:
            part = goal[c] - p0[c]
            total = total + part * part
        fresh = fresh_duration(j, math.sqrt(total))
        c0 = chans[0]
        old_start = st[c0]
        old_end = old_start + du[c0]
        activity = 0
        change2 = 0
        for c in chans:
            activity = activity + (abs(prev_goal[c] - prev_p0[c]) + abs(prev_v0[c])
                                   + abs(prev_a0[c]))
            change2 = change2 + (goal[c] - prev_goal[c]) ** 2
        pending = ts < old_start
        moving = (not pending) and ts < old_end and activity > _ACTIVE_EPS
        if pending:
            start_j = old_start
        elif moving:
            start_j = ts
        else:
            start_j = upstream + latency[j]
        if moving:
            change = math.sqrt(change2 + eps2)
            extra = fresh_duration(j, change) * -math.expm1(-change2 / rscale2)
            duration = (old_end - ts) + extra
        else:
            duration = fresh
        for c in chans:
            start_c[c] = start_j
            dur_c[c] = duration
        upstream = start_j

    limit = [max(max(q["eye_max_deg"], abs(g[0])), abs(eye[0])),
             max(max(q["eye_max_pitch_deg"], abs(g[1])), abs(eye[1]))]
    coefs = []
    for c in range(7):
        d = dur_c[c]
        vd = v0[c] * d
        ad = a0[c] * d * d
        delta = goal[c] - p0[c]
        coefs.append((p0[c], vd, 0.5 * ad, 10.0 * delta - 6.0 * vd - 1.5 * ad,
                      -15.0 * delta + 8.0 * vd + 1.5 * ad, 6.0 * delta - 3.0 * vd - 0.5 * ad))
    shape7 = batch + (7,)
    six = np.array([start_c, dur_c, p0, v0, a0, goal])
    return TransitionSegment(
        six[0].reshape(shape7), six[1].reshape(shape7), six[2].reshape(shape7),
        six[3].reshape(shape7), six[4].reshape(shape7), six[5].reshape(shape7),
        np.array(limit).reshape(batch + (2,)), np.zeros(batch),
        np.array(coefs).T.reshape(batch + (6, 7)),
    )
