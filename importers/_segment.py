"""Segmentation of a continuous recording into gaze-shift trials (docs/importers.md).

Gaze-in-world is the sum of the measured chain (root + torso + head + eye yaw;
torso + head + eye pitch). Its angular speed (after a ``smooth_s`` moving
average, at least one frame, and over a whole stride where the body walks: the
heading, not the gait's sway; NaN runs up to ``max_gap_s`` bridged for the
velocity only) drives a hysteresis detector: a shift starts when the speed
rises above ``onset_speed_deg_s`` and ends when it falls below
``offset_speed_deg_s``. Both are raised, keeping their ratio, only when
``noise_factor`` times the speed that measurement noise alone gives (estimated
from second differences, which gait and slow turns hardly touch) exceeds the
offset threshold; inside a movement longer than ``max_trial_s`` they follow
twice the local median speed. The onset is walked back from the threshold
crossing down the rising flank to its foot (at most 0.1 s). A shift followed by
less than ``min_fixation_s`` of fixation before the next one is merged with it
(a multi-step gaze shift). A run of lost samples (a blink) next to a movement,
or across which the gaze jumps by more than ``min_amplitude_deg``, counts as
part of the movement, so a shift that starts during a blink keeps its true
start pose. Per shift:

- start pose: mean of each channel over ``start_window_s`` before onset (half a
  stride while walking), also written as ``<joint>_start_<axis>_deg``;
- settled pose: mean over the first ``settle_window_s`` after the gaze offset in
  which every body channel (head, torso, root) moves slower than
  ``settle_speed_deg_s``; when that never happens before the next shift, the
  last ``settle_window_s`` of the fixation and the flag ``head_unsettled``;
- attention direction ``target_*_deg`` = settled minus start gaze-in-world;
  every channel is reported relative to its start value, so at the settled pose
  eye + head + torso + root = target on each axis; a target beyond +-180 deg yaw
  or +-90 deg pitch is never written;
- shifts smaller than ``min_amplitude_deg`` are dropped;
- ``head_latency_s``: head movement onset minus eye movement onset (physiology,
  not a clock offset);
- the recording table keeps, per trial, the samples from ``pre_s`` before the
  onset (never reaching back into the previous shift) to ``post_s`` after the
  settled window begins (never into the next shift), with ``time_s`` from the
  shift onset: the detected movement onset stands in for the target onset,
  which a continuous recording does not have (give ``onsets`` when it does).

Quality flags (``quality`` column, ``ok`` or ``;``-joined):
``lost_samples`` (over 10 % of the trial's gaze samples lost), ``blink`` (a
lost run inside the movement itself), ``head_unsettled``, ``eye_off_centre``
(the eye started more than ``centred_eye_deg`` from centre, where eye-head
coordination differs: Freedman & Sparks 1997), ``moving_start`` (the body was
already moving over the start window), ``cut_short`` (the recording ends within
``min_fixation_s`` of the offset), ``locomotion`` (the body walked: pelvis
faster than ``walk_speed_leg_s`` over more than half the trial) and
``non_upright`` (trunk or head more than ``max_tilt_deg`` from upright).
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pandas as pd

from gazeshare.errors import InputError

from ._align import _fill_short, smooth
from ._common import ANGLE_COLUMNS

_YAW = ("root_yaw_deg", "torso_yaw_deg", "head_yaw_deg", "eye_yaw_deg")
_PITCH = ("torso_pitch_deg", "head_pitch_deg", "eye_pitch_deg")
_BODY = ("root_yaw_deg", "torso_yaw_deg", "torso_pitch_deg", "head_yaw_deg", "head_pitch_deg")


@dataclasses.dataclass(frozen=True)
class SegmentOptions:
    """Thresholds of the gaze-shift detector (degrees, seconds)."""

    onset_speed_deg_s: float = 40.0
    offset_speed_deg_s: float = 15.0
    min_amplitude_deg: float = 5.0
    min_fixation_s: float = 0.08
    start_window_s: float = 0.05
    settle_window_s: float = 0.1
    settle_speed_deg_s: float = 10.0
    smooth_s: float = 0.04
    noise_factor: float = 3.0
    max_gap_s: float = 0.1
    max_trial_s: float = 3.0
    max_latency_s: float = 1.0
    centred_eye_deg: float = 10.0
    pre_s: float = 0.1
    post_s: float = 0.3
    walk_speed_leg_s: float = 0.3
    stride_s: float = 0.0
    max_tilt_deg: float = 60.0
    local_window_s: float = 1.0

    def __post_init__(self):
        if not self.offset_speed_deg_s < self.onset_speed_deg_s:
            raise ValueError(
                f"offset_speed_deg_s ({self.offset_speed_deg_s}) must be below onset_speed_deg_s "
                f"({self.onset_speed_deg_s}) for hysteresis"
            )
        for f in dataclasses.fields(self):
            if getattr(self, f.name) < 0:
                raise ValueError(f"{f.name} must be >= 0, got {getattr(self, f.name)}")


def gaze_in_world(df: pd.DataFrame):
    """Gaze-in-world yaw and pitch (degrees): the sum of the measured chain."""
    yaw_cols = [c for c in _YAW if c in df]
    pitch_cols = [c for c in _PITCH if c in df]
    if not yaw_cols:
        raise InputError("recording has no yaw channel to segment")
    yaw = np.sum([df[c].to_numpy(dtype=float) for c in yaw_cols], axis=0)
    pitch = (
        np.sum([df[c].to_numpy(dtype=float) for c in pitch_cols], axis=0)
        if pitch_cols
        else np.zeros(len(df))
    )
    return yaw, pitch


def _runs(mask):
    """(start, end_exclusive) of True runs."""
    m = np.asarray(mask, dtype=bool)
    d = np.diff(np.r_[0, m.astype(np.int8), 0])
    return list(zip(np.flatnonzero(d == 1), np.flatnonzero(d == -1)))


def _box(x, n):
    """Centred moving average over ``n`` samples, the ends padded with the end values
    (so a recording's first and last samples are not pulled toward zero); NaN
    propagates."""
    x = np.asarray(x, dtype=float)
    if n <= 1 or len(x) < 2:
        return x
    h = n // 2
    pad = np.pad(x, (h, n - 1 - h), mode="edge")
    c = np.convolve(pad, np.ones(n) / n, mode="valid")
    return c[: len(x)]


def _dilate(mask, n):
    if n <= 0 or not mask.any():
        return mask
    return np.convolve(mask.astype(float), np.ones(2 * n + 1), mode="same") > 0


def stride_period_s(continuous: pd.DataFrame, walking, rate, default=1.0):
    """Stride period of a walk (seconds): the autocorrelation peak, between 0.7 and
    1.6 s, of the pelvis' yaw oscillation (torso-on-pelvis yaw, else the root's
    heading minus its 1.5 s trend) over the walking samples; ``default`` when the
    walk is too short or shows no clear peak (correlation below 0.3)."""
    col = next((c for c in ("torso_yaw_deg", "root_yaw_deg") if c in continuous), None)
    if col is None or walking.sum() < 1.8 * rate:
        return default, "default"
    x = continuous[col].to_numpy(dtype=float)
    x = x - _box(x, int(round(1.5 * rate)))
    x = np.where(walking & np.isfinite(x), x, np.nan)
    best, best_lag = -1.0, None
    for lag in range(int(0.7 * rate), int(1.6 * rate) + 1):
        a, b = x[:-lag], x[lag:]
        m = np.isfinite(a) & np.isfinite(b)
        if m.sum() < 0.5 * rate:
            continue
        aa, bb = a[m] - a[m].mean(), b[m] - b[m].mean()
        den = np.sqrt((aa * aa).sum() * (bb * bb).sum())
        r = (aa * bb).sum() / den if den > 0 else 0.0
        if r > best:
            best, best_lag = r, lag
    if best_lag is None or best < 0.3:
        return default, "default"
    return best_lag / rate, "measured"


def noise_speed_deg_s(yaw_deg, pitch_deg, n_smooth, rate):
    """The median gaze speed that measurement noise alone gives after the detector's
    smoothing (deg/s).

    The noise of each angle is estimated from its second differences (1.4826 MAD /
    sqrt 6), which slow movements (gait, head turns) hardly touch, and carried
    through the smoothing and the central difference; the median of the 2-D speed
    is 1.18 times the per-axis speed noise (Rayleigh).
    """
    k = np.convolve(np.ones(n_smooth) / n_smooth, [0.5, 0.0, -0.5])
    gain = float(np.sqrt((k * k).sum())) * rate
    sig = []
    for x in (yaw_deg, pitch_deg):
        x = np.asarray(x, dtype=float)
        if x.size > 400_000:  # the MAD of 100 k+ second differences is plenty
            stride = x.size // 200_000
            x = x[: (x.size // stride) * stride].reshape(-1, stride)[:, :3].T  # triples
            d2 = (x[2] - 2 * x[1] + x[0]).ravel()
        else:
            d2 = np.diff(x, 2)
        d2 = d2[np.isfinite(d2)]
        if d2.size < 10:
            sig.append(0.0)
            continue
        sig.append(1.4826 * float(np.median(np.abs(d2 - np.median(d2)))) / np.sqrt(6.0))
    sigma = float(np.sqrt(0.5 * (sig[0] ** 2 + sig[1] ** 2)))
    return 1.1774 * sigma * gain


def thresholds(noise_deg_s, options: SegmentOptions):
    """Offset and onset speeds (deg/s) actually used: the offset threshold is at least
    ``noise_factor`` times the noise speed, the onset threshold keeps its ratio."""
    v_off = max(options.offset_speed_deg_s, options.noise_factor * noise_deg_s)
    v_on = v_off * options.onset_speed_deg_s / options.offset_speed_deg_s
    return v_off, v_on


def _walking(continuous, options, rate):
    if "walk_speed_leg_s" not in continuous:
        return np.zeros(len(continuous), dtype=bool)
    w = continuous["walk_speed_leg_s"].to_numpy(dtype=float)
    return np.nan_to_num(w) > options.walk_speed_leg_s


def _smoothing(continuous, options, rate):
    """Per-sample smoothing: ``smooth_s`` (at least one frame), and over a whole stride
    where the body walks (a heading, not the gait's sway). Returns a function that
    smooths a series, and a dict describing it."""
    n_s = max(1, int(round(options.smooth_s * rate)))
    walking = _walking(continuous, options, rate)
    desc = {"smooth_samples": n_s, "smooth_s": n_s / rate, "walking_fraction": float(walking.mean())}
    if not walking.any():
        return (lambda x: _box(x, n_s)), walking, desc, n_s
    if options.stride_s > 0:
        stride, how = options.stride_s, "given"
    else:
        stride, how = stride_period_s(continuous, walking, rate)
    n_w = max(n_s, int(round(stride * rate)))
    near = _dilate(walking, n_w // 2)
    desc.update(stride_s=stride, stride_source=how, walking_smooth_samples=n_w)

    def f(x):
        return np.where(near, _box(x, n_w), _box(x, n_s))

    return f, walking, desc, n_w


def detect_shifts(time_s, yaw_deg, pitch_deg, options: SegmentOptions, *, smoother=None,
                  n_smooth=None):
    """Movement intervals ``(onset, offset)`` as sample indices (hysteresis, merged),
    the gaze speed, and the thresholds used (a dict)."""
    t = np.asarray(time_s, dtype=float)
    dt = float(np.median(np.diff(t)))
    rate = 1.0 / dt
    n_s = max(1, int(round(options.smooth_s * rate)))
    if smoother is None:
        smoother = lambda x: _box(x, n_s)  # noqa: E731
    n_gap = int(round(options.max_gap_s * rate))
    y = smoother(_fill_short(yaw_deg, n_gap))
    p = smoother(_fill_short(pitch_deg, n_gap))
    speed = np.hypot(np.gradient(y), np.gradient(p)) * rate
    noise = noise_speed_deg_s(yaw_deg, pitch_deg, n_smooth or n_s, rate)
    v_off, v_on = thresholds(noise, options)
    used = {"onset_speed_deg_s": v_on, "offset_speed_deg_s": v_off, "noise_speed_deg_s": noise,
            "raised_for_noise": bool(v_off > options.offset_speed_deg_s)}
    n = len(speed)
    above = speed > v_on
    moving = speed > v_off
    # A movement longer than max_trial_s is no gaze shift: the gaze-in-world drifts
    # (a head the eye does not fully counter, a body in flight). Inside such a run
    # the thresholds follow twice the local median speed (over local_window_s), so
    # the saccades in it still stand out; elsewhere they stay as set.
    n_max = int(round(options.max_trial_s * rate))
    long_runs = [(s, e) for s, e in _runs(moving | ~np.isfinite(speed)) if e - s > n_max]
    raised = 0
    if long_runs:
        n_loc = max(3, int(round(options.local_window_s * rate)))
        local = (pd.Series(speed).rolling(n_loc, center=True, min_periods=n_loc // 3)
                 .median().to_numpy())
        for s, e in long_runs:
            v_loc = np.fmax(v_off, 2.0 * np.nan_to_num(local[s:e]))
            moving[s:e] = speed[s:e] > v_loc
            above[s:e] = speed[s:e] > v_loc * v_on / v_off
            raised += e - s
    used["raised_locally_fraction"] = raised / max(1, n)
    # A lost run (blink, dropout) next to a movement, or across which the gaze has
    # jumped, is part of that movement: large gaze shifts often come with a blink.
    for s, e in _runs(~np.isfinite(speed)):
        before = s > 0 and moving[s - 1]
        after = e < n and moving[e]
        jump = False
        if s > 0 and e < n:
            jump = np.hypot(y[e] - y[s - 1], p[e] - p[s - 1]) >= options.min_amplitude_deg
        if before or after or jump:
            moving[s:e] = True
            if jump:
                above[s:e] = True
    shifts = []
    n_back = int(round(0.1 * rate))
    floor = noise
    for s, e in _runs(moving):  # hysteresis: a 'moving' run that reaches the onset speed
        if above[s:e].any():
            # the threshold crossing lags the movement's start: walk back down the
            # rising flank to its foot (at most 0.1 s, not below the noise level)
            k = s
            while (
                k > max(0, s - n_back)
                and np.isfinite(speed[k - 1])
                and floor < speed[k - 1] <= speed[k]
            ):
                k -= 1
            if shifts and k < shifts[-1][1]:
                k = shifts[-1][1]
            shifts.append([k, e])
    merged = []
    min_fix = int(round(options.min_fixation_s * rate))
    for s, e in shifts:
        if merged and s - merged[-1][1] < min_fix:
            merged[-1][1] = e
        else:
            merged.append([s, e])
    return [tuple(m) for m in merged], speed, used


def _stack(parts, columns) -> pd.DataFrame:
    """One frame from per-trial dicts of arrays and scalars (one concatenation per column)."""
    if not parts:
        return pd.DataFrame(columns=columns)
    n = [len(p["time_s"]) for p in parts]
    data = {}
    for c in columns:
        vals = [p[c] for p in parts]
        if np.ndim(vals[0]) == 0:
            data[c] = np.repeat(
                np.asarray(vals, dtype=object if isinstance(vals[0], str) else None), n
            )
        else:
            data[c] = np.concatenate(vals)
    return pd.DataFrame(data, columns=columns)


def _peak(x):
    x = x[np.isfinite(x)]
    return float(x.max()) if x.size else float("nan")


def _window_mean(stacked, names, lost, window):
    """Mean pose over the samples of ``window`` where every channel is present (so the
    chain still sums to gaze), or None when there are none. ``stacked``: samples x
    channels (the measured channels, then gaze yaw and pitch), one mean per window."""
    ok = ~lost[window]
    if not ok.any():
        return None
    m = stacked[window][ok].mean(axis=0)
    return dict(zip(names, m.tolist()))


_JOINT_AXIS = {c: c[: -len("_deg")].rsplit("_", 1) for c in ANGLE_COLUMNS}


def start_column(channel: str) -> str:
    """``eye_yaw_deg`` -> ``eye_start_yaw_deg`` (the channel at the shift's onset)."""
    joint, axis = _JOINT_AXIS[channel]
    return f"{joint}_start_{axis}_deg"


LEFT_OUT_REASONS = {
    "below_min_amplitude": "gaze moved less than min_amplitude_deg",
    "no_start_pose": "no gaze sample in the start window (lost, or the previous shift)",
    "no_settled_pose": "no fixation after the movement (the next shift or the end came first)",
    "target_out_of_range": "attention direction beyond +-180 deg yaw or +-90 deg pitch",
}


def segment_gaze_shifts(
    continuous: pd.DataFrame,
    *,
    subject="subject",
    options: SegmentOptions | None = None,
    first_trial=0,
    source="",
    onsets=None,
    head_reference="torso",
):
    """Cut a continuous recording (``time_s`` + angle columns) into trials.

    ``onsets``: known target onsets, a mapping with ``time_s`` (on the recording's
    time base) and optionally ``trial``, ``target_yaw_deg``, ``target_pitch_deg``.
    Each onset takes the first usable detected shift that starts within
    ``max_latency_s`` after it (and before the next onset); ``time_s`` then runs
    from the target onset, the targets come from ``onsets`` when given, and the
    endpoint table gains ``latency_s``. Onsets with no response are left out.
    ``head_reference``: ``"torso"`` when ``head_*`` is head-on-torso, ``"world"``
    when it is head-in-world (then ``head_start_*`` is unknown, NaN).

    Returns ``(recording_df, endpoint_df)`` in the measurement-table layout; both carry
    per trial the start pose ``<joint>_start_<axis>_deg`` (absolute, in the
    device's frame) and ``quality``; the endpoint table also ``onset_s`` (time in
    the continuous recording), ``duration_s`` (onset to settled),
    ``peak_speed_deg_s``, ``head_latency_s`` (head movement onset minus eye
    movement onset, where both are measured) and ``source``.
    ``endpoint_df.attrs["segmentation"]`` holds the thresholds actually used, the
    smoothing, and the detected shifts left out, by reason.
    """
    opt = options or SegmentOptions()
    t = continuous["time_s"].to_numpy(dtype=float)
    if len(t) < 10:
        raise InputError(f"{source}: recording has {len(t)} samples: too short to segment")
    rate = 1.0 / float(np.median(np.diff(t)))
    order = [c for c in ANGLE_COLUMNS if c in continuous]
    values = {c: continuous[c].to_numpy(dtype=float) for c in order}
    gy, gp = gaze_in_world(continuous)
    smoother, walking, smooth_desc, n_eff = _smoothing(continuous, opt, rate)
    shifts, speed, used = detect_shifts(t, gy, gp, opt, smoother=smoother,
                                        n_smooth=n_eff if walking.mean() > 0.5 else None)
    n_gap = int(round(opt.max_gap_s * rate))
    body = [c for c in _BODY if c in values]
    body_speed = np.zeros(len(t))
    vel = {}  # smoothed velocity per channel, computed once

    def velocity(c):
        if c not in vel:
            vel[c] = np.gradient(smoother(_fill_short(values[c], n_gap))) * rate
        return vel[c]

    for c in body:
        body_speed = np.fmax(body_speed, np.abs(velocity(c)))
    tilt = (continuous["tilt_deg"].to_numpy(dtype=float) if "tilt_deg" in continuous
            else None)
    n_start = max(1, int(round(opt.start_window_s * rate)))
    n_settle = max(1, int(round(opt.settle_window_s * rate)))
    n_minfix = int(round(opt.min_fixation_s * rate))
    n_pre = int(round(opt.pre_s * rate))
    n_post = int(round(opt.post_s * rate))
    n_max = int(round(opt.max_trial_s * rate))
    lost_gaze = ~(np.isfinite(gy) & np.isfinite(gp))
    names = [*order, "gaze_yaw", "gaze_pitch"]
    stacked = np.column_stack([values[c] for c in order] + [gy, gp])
    eye_speed = head_speed = None
    if "eye_yaw_deg" in values and "head_yaw_deg" in values:
        def _speed(cols):
            parts = [velocity(c) for c in cols if c in values]
            return np.hypot(parts[0], parts[1]) if len(parts) > 1 else np.abs(parts[0])

        eye_speed = _speed(("eye_yaw_deg", "eye_pitch_deg"))
        head_speed = _speed(("head_yaw_deg", "head_pitch_deg"))
        eye_noise = noise_speed_deg_s(values["eye_yaw_deg"], values.get("eye_pitch_deg", 0 * gy),
                                      n_eff, rate)
        head_noise = noise_speed_deg_s(values["head_yaw_deg"],
                                       values.get("head_pitch_deg", 0 * gy), n_eff, rate)
    left_out = dict.fromkeys(LEFT_OUT_REASONS, 0)
    any_walk = bool(walking.any())

    rec_parts, ends = [], []

    on_ref = [0]

    def movement_onset(sp, noise, lo, hi):
        """Where a channel starts to move in ``[lo, hi)``: the first sample above 20 %
        of its peak speed there, walked back down the rising flank to its foot (twice
        the channel's noise speed). None when it does not move clearly."""
        w = sp[lo:hi]
        peak = float(np.fmax.reduce(w)) if w.size else float("nan")  # NaN only if all are
        if not np.isfinite(peak):
            return None
        if not peak > max(5.0 * noise, used["offset_speed_deg_s"]):
            return None
        k = lo + int(np.argmax(w > 0.2 * peak))
        before = sp[max(lo, on_ref[0] - n_start):on_ref[0]]
        if before.size and np.mean(before > 0.2 * peak) > 0.5:
            return None  # already moving before the shift: no onset to time
        seg = sp[lo : k + 1]
        ok = (seg[:-1] > 2.0 * noise) & (seg[:-1] <= seg[1:])  # NaN compares False
        stop = np.flatnonzero(~ok)
        return lo + (int(stop[-1]) + 1 if stop.size else 0)

    def latency(on, nxt, prev_off):
        """Head movement onset minus eye movement onset (s), each found in its own
        speed from just before the shift to the next shift: a measured quantity of
        the person (the head follows the eye by 20-100 ms), not a clock error."""
        if eye_speed is None:
            return float("nan")
        lo = max(prev_off, on - n_pre)
        hi = min(nxt, on + n_max)
        on_ref[0] = on
        ke = movement_onset(eye_speed, eye_noise, lo, hi)
        kh = movement_onset(head_speed, head_noise, lo, hi)
        if ke is None or kh is None:
            return float("nan")
        return float((kh - ke) / rate)

    def one_trial(k, trial, t_ref=None, target=None, extra=None):
        """The trial of detected shift ``k`` (a reason string when it is not usable)."""
        on, off = shifts[k]
        nxt = shifts[k + 1][0] if k + 1 < len(shifts) else len(t)
        prev_off = shifts[k - 1][1] if k > 0 else 0
        walk_shift = any_walk and (bool(walking[on:off].mean() > 0.5) if off > on
                                   else bool(walking[on]))
        # a walking body is averaged over a stride (its heading), a still one over start_window_s
        n_win = max(n_start, n_eff // 2) if walk_shift else n_start
        a = max(prev_off, on - n_win)
        if on - a < 1:
            return "no_start_pose"
        start = _window_mean(stacked, names, lost_gaze, slice(a, on))
        if start is None:
            return "no_start_pose"
        flags = []
        fix_end = min(nxt, on + n_max)
        if fix_end - off < n_minfix and nxt == len(t):
            flags.append("cut_short")
        if fix_end <= off:
            return "no_settled_pose"
        # settled: first window after the gaze offset in which the body is still
        still = body_speed[off:fix_end] < opt.settle_speed_deg_s
        s_idx = None
        n_set = max(n_settle, n_eff // 2) if walk_shift else n_settle
        if body:
            run = np.convolve(still.astype(float), np.ones(n_set), mode="valid")
            hits = np.flatnonzero(run >= n_set)
            if hits.size:
                s_idx = off + int(hits[0])
        else:
            s_idx = off
        if s_idx is None:
            flags.append("head_unsettled")
            s_idx = max(off, fix_end - n_set)
        s_end = min(s_idx + n_set, fix_end)
        settled = _window_mean(stacked, names, lost_gaze, slice(s_idx, s_end))
        if settled is None:
            return "no_settled_pose"
        dyaw = settled["gaze_yaw"] - start["gaze_yaw"]
        dpitch = settled["gaze_pitch"] - start["gaze_pitch"]
        if target is None and not np.hypot(dyaw, dpitch) >= opt.min_amplitude_deg:
            return "below_min_amplitude"
        ty, tp = (dyaw, dpitch) if target is None else target
        # the chain sums to the target: a turn past +-180 or a pitch past +-90 (a
        # somersault) is no attention direction, and wrapping it would break the sum
        if not (abs(ty) <= 180.0 and abs(tp) <= 90.0):
            return "target_out_of_range"
        t0 = t[on] if t_ref is None else t_ref
        i0 = on if t_ref is None else min(on, int(np.searchsorted(t, t_ref)))
        r0 = max(prev_off, i0 - n_pre)
        rows = slice(r0, max(s_end, min(fix_end, s_idx + n_post)))
        if lost_gaze[r0:s_end].mean() > 0.1:
            flags.append("lost_samples")
        if lost_gaze[on:off].any():
            flags.append("blink")
        if (
            "eye_yaw_deg" in values
            and max(abs(start["eye_yaw_deg"]), abs(start.get("eye_pitch_deg", 0.0)))
            > opt.centred_eye_deg
        ):
            flags.append("eye_off_centre")
        if body and np.median(body_speed[a:on]) > opt.settle_speed_deg_s:
            flags.append("moving_start")
        if any_walk and walking[a:s_end].mean() > 0.5:
            flags.append("locomotion")
        if tilt is not None and np.nanmax(np.r_[tilt[a:s_end], 0.0]) > opt.max_tilt_deg:
            flags.append("non_upright")
        quality = ";".join(flags) if flags else "ok"
        starts = {}
        for c in order:
            starts[start_column(c)] = start[c]
        if head_reference != "torso":
            for c in ("head_yaw_deg", "head_pitch_deg"):
                if c in values:
                    starts[start_column(c)] = float("nan")  # head-in-world: not on a torso
        part = {
            "subject": subject,
            "trial": trial,
            "time_s": t[rows] - t0,
            "target_yaw_deg": ty,
            "target_pitch_deg": tp,
        }
        for c in order:
            part[c] = values[c][rows] - start[c]
        part.update(starts)
        part["quality"] = quality
        end = {"subject": subject, "trial": trial, "target_yaw_deg": ty, "target_pitch_deg": tp}
        for c in order:
            end[c] = settled[c] - start[c]
        end.update(starts)
        end.update(
            onset_s=float(t[on]),
            duration_s=float(t[min(s_end, len(t) - 1)] - t[on]),
            peak_speed_deg_s=_peak(speed[on:off]),
            head_latency_s=latency(on, nxt, prev_off),
            quality=quality,
            source=source,
            **(extra or {}),
        )
        return part, end

    def take(out):
        if isinstance(out, str):
            left_out[out] += 1
            return False
        rec_parts.append(out[0])
        ends.append(out[1])
        return True

    if onsets is None:
        trial = first_trial
        for k in range(len(shifts)):
            if take(one_trial(k, trial)):
                trial += 1
    else:
        on_t = np.asarray(onsets["time_s"], dtype=float)
        ids = onsets["trial"] if "trial" in onsets else np.arange(len(on_t)) + first_trial
        starts_t = np.array([t[a] for a, _ in shifts]) if shifts else np.zeros(0)
        taken = set()  # a shift answers one onset: the window reaches 50 ms before each
        for n, t_on in enumerate(on_t):
            t_next = on_t[n + 1] if n + 1 < len(on_t) else np.inf
            cand = np.flatnonzero(
                (starts_t >= t_on - 0.05) & (starts_t < min(t_on + opt.max_latency_s, t_next))
            )
            target = None
            if "target_yaw_deg" in onsets:
                target = (float(onsets["target_yaw_deg"][n]), float(onsets["target_pitch_deg"][n]))
            for k in cand:  # the first detected shift after the target onset that is usable
                if int(k) in taken:
                    continue
                out = one_trial(
                    int(k),
                    int(ids[n]),
                    t_ref=t_on,
                    target=target,
                    extra={"latency_s": float(starts_t[k] - t_on)},
                )
                if not isinstance(out, str):
                    take(out)
                    taken.add(int(k))
                    break
    start_cols = [start_column(c) for c in order]
    cols_rec = [
        "subject",
        "trial",
        "time_s",
        "target_yaw_deg",
        "target_pitch_deg",
        *order,
        *start_cols,
        "quality",
    ]
    rec = _stack(rec_parts, cols_rec)
    cols_end = [
        "subject",
        "trial",
        "target_yaw_deg",
        "target_pitch_deg",
        *order,
        *start_cols,
        "onset_s",
        "duration_s",
        "peak_speed_deg_s",
        "head_latency_s",
        *(["latency_s"] if onsets is not None else []),
        "quality",
        "source",
    ]
    endpoints = pd.DataFrame(ends, columns=cols_end)
    rec["trial"] = rec["trial"].astype(int)
    endpoints["trial"] = endpoints["trial"].astype(int)
    lat = endpoints["head_latency_s"].to_numpy(dtype=float)
    lat = lat[np.isfinite(lat)]
    endpoints.attrs["segmentation"] = {
        **{k: float(v) if not isinstance(v, bool) else v for k, v in used.items()},
        **smooth_desc,
        "shifts_detected": len(shifts),
        "trials": int(len(endpoints)),
        "left_out": {k: v for k, v in left_out.items() if v},
        "head_latency_s": {
            "median": float(np.median(lat)) if lat.size else None,
            "iqr": [float(np.percentile(lat, 25)), float(np.percentile(lat, 75))] if lat.size else None,
            "n": int(lat.size),
        },
    }
    return rec[cols_rec], endpoints
