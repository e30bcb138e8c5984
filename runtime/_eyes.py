"""Living eyes on top of the share and transition models: blinks, saccades while the gaze is
held (the user's eyes and mouth in mutual gaze, microsaccades in every fixation), two eyes
that converge on the 3D point they look at, and lids that follow the eyes (docs/eyes.md).

The share model moves one cyclopean eye (the pose's ``eye_*``); this layer adds to it, per
eye, the vergence toward the fixation point and the small saccades, and never moves the
head. Event-driven: a character is updated on the ticks its pose moves, a blink or a saccade
is in flight, or an event falls due, so a quiet tick costs one comparison. Plain Python
floats and ``math`` (one character at a time), so the arithmetic is the same in a port.
"""

from __future__ import annotations

import math

import numpy as np

EYE_FIELDS = ("eye_left_yaw_deg", "eye_left_pitch_deg", "eye_right_yaw_deg",
              "eye_right_pitch_deg")
"""Per-eye angles in the head (as the pose's eye_*: yaw left +, pitch up +), degrees."""

BLINK_CAUSES = ("spontaneous", "gaze_evoked")
FACE_FEATURES = ("eyes_midpoint", "right_eye", "left_eye", "mouth")
"""Where the eyes rest in mutual gaze: the user's face point C_u (between the eyes) after a
shift, then the user's right eye, left eye or mouth."""

_TALKING_STATES = frozenset((1, 2, 3))  # speaking_start, speaking, speaking_end
_INF = math.inf
_DEG = 180.0 / math.pi
_RAD = math.pi / 180.0
_EYE_SIGNS = np.array([-1.0, 1.0])  # (left, right): dx = f_x + sign hc, dz = f_z - sign hs


def direction_deg(p):
    """Yaw (left +) and pitch (up +) of a point seen from the character's eyes at rest."""
    x, y, z = p
    return math.degrees(math.atan2(x, z)), math.degrees(math.atan2(y, math.hypot(x, z)))


def wrap_deg(a):
    """An angle in [-180, 180)."""
    return (a + 180.0) % 360.0 - 180.0


def smoothstep(s):
    """3 s^2 - 2 s^3 on [0, 1] (clamped): the lid and saccade profile (arithmetic only)."""
    if s <= 0.0:
        return 0.0
    if s >= 1.0:
        return 1.0
    return s * s * (3.0 - 2.0 * s)


def gaze_blink_probability(amplitude_deg, eyes):
    """The gaze-evoked blink curve: max / (1 + exp(-(A - half) / width)). The exponent is
    capped where exp overflows (a narrow curve far from its half point): the curve is 0
    there to within 1e-304, as JavaScript's Math.exp (Infinity) makes it."""
    z = -(amplitude_deg - eyes.gaze_blink_half_deg) / eyes.gaze_blink_width_deg
    return eyes.gaze_blink_max / (1.0 + math.exp(min(z, 700.0)))


def blink_closure(tau, close_s, closed_s, open_s):
    """Lid closure (0 open .. 1 shut) ``tau`` seconds into a blink."""
    if tau < close_s:
        return smoothstep(tau / close_s)
    tau -= close_s
    if tau < closed_s:
        return 1.0
    tau -= closed_s
    if tau < open_s:
        return 1.0 - smoothstep(tau / open_s)
    return 0.0


def face_features_m(user_m, ipd_m, mouth_below_m):
    """The user's right eye, left eye and mouth around their face point ``user_m`` (between
    the eyes), across the character's line of sight: the user faces the character, so the
    user's right is the character's left (+x when the user is straight ahead)."""
    x, y, z = user_m
    d = math.hypot(x, z)
    lx, lz = (z / d, -x / d) if d > 0.0 else (1.0, 0.0)
    h = 0.5 * ipd_m
    return ((x + h * lx, y, z + h * lz), (x - h * lx, y, z - h * lz),
            (x, y - mouth_below_m, z))


def _smooth_np(x):
    s = np.minimum(np.maximum(x, 0.0), 1.0)  # clip, without np.clip's Python overhead
    return s * s * (3.0 - 2.0 * s)


class _Eye:
    """One character's event state, and its row of the ramp arrays as plain floats (read by
    the one-character path)."""

    __slots__ = ("face_on", "face", "feature", "face_next", "micro_next", "blink_next",
                 "blink_end", "next_event", "busy", "tdir", "f0", "f1", "f_t0", "f_d", "m0",
                 "m1", "m_t0", "m_d", "b_t0", "corr_key", "corr")

    def __init__(self):
        self.face_on = False
        self.face = None
        self.feature = 0
        self.face_next = self.micro_next = self.blink_next = self.next_event = _INF
        self.blink_end = self.busy = -_INF
        self.tdir = (0.0, 0.0)
        self.f0 = self.f1 = (0.0, 0.0, 1.0)
        self.m0 = self.m1 = (0.0, 0.0)
        self.f_t0 = self.m_t0 = self.b_t0 = -_INF
        self.f_d = self.m_d = 1.0
        self.corr_key = None
        self.corr = (0.0, 0.0, 0.0, 0.0)


class EyeLayer:
    """The eyes of ``n`` characters (:class:`~gazeshare.model.EyeParams` ``eyes``) at tick
    ``dt``, drawing from the ``blinks``, ``face_saccades`` and ``microsaccades`` streams.

    After :meth:`update`: :attr:`angles_deg` (n, 4; :data:`EYE_FIELDS`), :attr:`lid_closed`
    (n,), :attr:`fixation_m` (n, 3), :attr:`blinks` (n, 2; counts by :data:`BLINK_CAUSES`).
    ``log`` (a list, or None) receives ``(t, character, kind, value)`` per event: ``shift``
    (its amplitude, degrees), ``blink`` (the cause's index), ``blink_merged`` (a spontaneous
    blink due while the lids were already in a blink: counted, no second closure),
    ``microsaccade`` (amplitude),
    ``face_saccade`` (the drawn index of :data:`FACE_FEATURES`; no movement when the eyes
    are already there).

    One character is computed with ``math`` on floats, several with numpy over the rows
    that need it: the same formulas in the same order (equal to rounding, tested).
    """

    def __init__(self, eyes, n, streams, *, dt, state=0, log=None):
        self.p = eyes
        self.n = n
        self.dt = float(dt)
        self._blink_rng = streams["blinks"]
        self._face_rng = streams["face_saccades"]
        self._micro_rng = streams["microsaccades"]
        self.log = log
        rates = eyes.blink_rate_per_min
        self._rates = (rates.idle, rates.speaking_start, rates.speaking, rates.speaking_end,
                       rates.listening)
        self._state = state
        self._half_ipd = 0.5 * eyes.interpupillary_distance_m
        self._blink_len = eyes.blink_close_s + eyes.blink_closed_s + eyes.blink_open_s
        self._eyes = [_Eye() for _ in range(n)]
        self.angles_deg = np.zeros((n, 4))
        self.lid_closed = np.zeros(n)
        self._angles_mv = memoryview(self.angles_deg).cast("B").cast("d")
        self._lid_mv = memoryview(self.lid_closed).cast("B").cast("d")
        self.fixation_m = np.tile((0.0, 0.0, 1.0), (n, 1))
        self.blinks = np.zeros((n, 2), dtype=np.int64)
        # the ramp arrays (rows mirrored in each _Eye): target direction, fixation ramp,
        # microsaccade ramp, blink start
        self._tdir = np.zeros((n, 2))
        self._f0 = np.tile((0.0, 0.0, 1.0), (n, 1))
        self._f1 = self._f0.copy()
        self._f_t0 = np.full(n, -_INF)
        self._f_d = np.ones(n)
        self._m0 = np.zeros((n, 2))
        self._m1 = np.zeros((n, 2))
        self._m_t0 = np.full(n, -_INF)
        self._m_d = np.ones(n)
        self._b_t0 = np.full(n, -_INF)
        self._f_end = self._m_end = -_INF  # the last end of any row's ramp
        self._next_event = np.full(n, _INF)
        self._busy = np.full(n, -_INF)  # a blink or saccade in flight until then
        self._face_on = np.zeros(n, dtype=bool)
        self.wake_min = 0.0  # the next tick time at which some character needs an update
        # first draws, character by character: the first spontaneous interval (blinks), then
        # the first microsaccade interval (microsaccades)
        for e in self._eyes:
            e.blink_next = self._blink_interval(0.0)
        for e in self._eyes:
            e.micro_next = self._micro_interval(0.0)
        for i, e in enumerate(self._eyes):
            self._schedule(i, e)
        self.wake_min = float(self._next_event.min())

    # -- draws ---------------------------------------------------------------------------
    def _blink_interval(self, t):
        rate = self._rates[self._state]
        if rate <= 0.0:
            return _INF
        return t + self._blink_rng.lognormal(60.0 / rate, self.p.blink_interval_cv)

    def _micro_interval(self, t):
        rate = self.p.microsaccade_rate_hz
        if rate <= 0.0:
            return _INF
        return t + self._micro_rng.lognormal(1.0 / rate, self.p.microsaccade_interval_cv)

    def _face_interval(self, t):
        scan = self.p.face_talking if self._state in _TALKING_STATES else self.p.face_listening
        return t + self._face_rng.lognormal(scan.interval_mean_s, self.p.face_interval_cv)

    # -- state writers (array row and its float mirror together) ---------------------------
    def _schedule(self, i, e):
        e.next_event = min(e.blink_next, e.micro_next, e.face_next)
        self._next_event[i] = e.next_event
        if e.next_event < self.wake_min:
            self.wake_min = e.next_event

    def _set_busy(self, i, e, until):
        if until > e.busy:
            e.busy = until
            self._busy[i] = until
        if until > self.wake_min:
            return
        self.wake_min = until

    def _set_fix(self, i, e, f0, f1, t0, d):
        e.f0, e.f1, e.f_t0, e.f_d = f0, f1, t0, d
        self._f_end = max(self._f_end, t0 + d)  # no row ramps from then on (numpy path)
        self._f0[i] = f0
        self._f1[i] = f1
        self._f_t0[i] = t0
        self._f_d[i] = d

    def _set_micro(self, i, e, m0, m1, t0, d):
        e.m0, e.m1, e.m_t0, e.m_d = m0, m1, t0, d
        self._m_end = max(self._m_end, t0 + d)
        self._m0[i] = m0
        self._m1[i] = m1
        self._m_t0[i] = t0
        self._m_d[i] = d

    # -- events from the controller --------------------------------------------------------
    def set_state(self, state, t):
        """A new conversation state: the pending spontaneous blinks run at its rate (the time
        left is scaled by old rate / new rate: a time change of the renewal process; from a
        rate of 0, a fresh interval is drawn, in character order)."""
        old, new = self._rates[self._state], self._rates[state]
        self._state = state
        if old == new:
            return
        for i, e in enumerate(self._eyes):
            if new <= 0.0:
                e.blink_next = _INF
            elif old <= 0.0:
                e.blink_next = self._blink_interval(t)
            elif e.blink_next > t:
                e.blink_next = t + (e.blink_next - t) * (old / new)
            self._schedule(i, e)

    def shift_started(self, i, t, point, to_user, amplitude_deg):
        """Character ``i`` starts a gaze shift to ``point`` (the user's face point when
        ``to_user``): one ``blinks`` uniform for the gaze-evoked blink, then, in mutual
        gaze, one ``face_saccades`` interval; the fixation starts on the point itself."""
        e = self._eyes[i]
        e.tdir = direction_deg(point)
        self._tdir[i] = e.tdir
        e.corr_key = None
        self._set_fix(i, e, point, point, -_INF, 1.0)
        self._set_micro(i, e, (0.0, 0.0), (0.0, 0.0), -_INF, 1.0)
        if self.log is not None:
            self.log.append((t, i, "shift", amplitude_deg))
        u = self._blink_rng.uniform()
        if u < gaze_blink_probability(amplitude_deg, self.p) and t >= e.blink_end:
            self._blink(i, e, t, 1)
        e.face_on = bool(to_user)
        self._face_on[i] = e.face_on
        if e.face_on:
            p = self.p
            e.face = (point,) + face_features_m(point, p.interpupillary_distance_m,
                                                p.mouth_below_eyes_m)
            e.feature = 0
            e.face_next = self._face_interval(t)
        else:
            e.face_next = _INF
        self._schedule(i, e)
        self._set_busy(i, e, t)

    def user_moved(self, t, point):
        """The user's face point moved without a new shift (by less than the retarget
        threshold): the eyes of those in mutual gaze follow it (vergence, the face features)
        while the shift's direction, and so the head, stays."""
        p = self.p
        face = None
        for i in np.flatnonzero(self._face_on).tolist():
            e = self._eyes[i]
            if face is None:
                face = (point,) + face_features_m(point, p.interpupillary_distance_m,
                                                  p.mouth_below_eyes_m)
            e.face = face
            f = face[e.feature]
            self._set_fix(i, e, f, f, -_INF, 1.0)
            self._set_busy(i, e, t)

    # -- per tick --------------------------------------------------------------------------
    def _blink(self, i, e, t, cause):
        e.b_t0 = t
        self._b_t0[i] = t
        e.blink_end = t + self._blink_len
        self._set_busy(i, e, e.blink_end)
        self.blinks[i, cause] += 1
        if self.log is not None:
            self.log.append((t, i, "blink", cause))

    def _events(self, i, e, t):
        """Character ``i``'s due events, in this order: spontaneous blink, microsaccade,
        face saccade."""
        if t >= e.blink_next:
            if t < e.blink_end:  # due during a blink: merged with it (the lids are closing)
                self.blinks[i, 0] += 1
                if self.log is not None:
                    self.log.append((t, i, "blink_merged", 0))
            else:
                self._blink(i, e, t, 0)
            e.blink_next = self._blink_interval(t)
        if t >= e.micro_next:
            self._microsaccade(i, e, t)
        if t >= e.face_next:
            self._face_saccade(i, e, t)
        self._schedule(i, e)

    def update(self, t, pose, moving):
        """Advance to tick time ``t`` with ``pose`` (N, 7); ``moving``: whether (one
        character) or which (a boolean mask) characters' pose changed on this tick. Due
        events first, in ascending character order, then the angles and lids of every
        character that moved, has an event or a blink or saccade in flight."""
        if self.n == 1:
            e = self._eyes[0]
            if t >= e.next_event:
                self._events(0, e, t)
            if moving or e.busy > t - self.dt:
                self._pose_one(0, e, t, pose[0].tolist())
            self.wake_min = t if e.busy > t else e.next_event
            return
        due = self._next_event <= t
        if due.any():
            for i in np.flatnonzero(due).tolist():
                self._events(i, self._eyes[i], t)
        if moving is True or np.any(moving) or (self._busy > t - self.dt).any():
            self._pose_rows(t, pose)
        self.wake_min = t if (self._busy > t).any() else float(self._next_event.min())

    def _microsaccade(self, i, e, t):
        p, rng = self.p, self._micro_rng
        amp = min(rng.lognormal(p.microsaccade_mean_deg, p.microsaccade_cv),
                  p.microsaccade_max_deg)
        u = rng.uniform()
        x = (t - e.m_t0) / e.m_d
        oy, op = e.m1 if x >= 1.0 else _lerp2(e.m0, e.m1, smoothstep(x))
        if oy != 0.0 or op != 0.0:  # back toward the fixation point, within +-90 deg
            theta = math.atan2(-op, -oy) + (u - 0.5) * math.pi
        else:
            theta = (u - 0.5) * 2.0 * math.pi
        d = p.saccade_base_s + p.saccade_per_deg_s * amp
        self._set_micro(i, e, (oy, op), (oy + amp * math.cos(theta), op + amp * math.sin(theta)),
                        t, d)
        self._set_busy(i, e, t + d)
        e.micro_next = self._micro_interval(t)
        if self.log is not None:
            self.log.append((t, i, "microsaccade", amp))

    def _face_saccade(self, i, e, t):
        p, rng = self.p, self._face_rng
        scan = p.face_talking if self._state in _TALKING_STATES else p.face_listening
        u1 = rng.uniform()
        u2 = rng.uniform()
        feature = 3 if u1 < scan.mouth_probability else (1 if u2 < 0.5 else 2)
        e.face_next = self._face_interval(t)
        if self.log is not None:
            self.log.append((t, i, "face_saccade", feature))
        if feature == e.feature:  # already there: the fixation goes on
            return
        x = (t - e.f_t0) / e.f_d
        now = e.f1 if x >= 1.0 else _lerp3(e.f0, e.f1, smoothstep(x))
        new = e.face[feature]
        y0, p0 = direction_deg(now)
        y1, p1 = direction_deg(new)
        d = p.saccade_base_s + p.saccade_per_deg_s * math.hypot(y1 - y0, p1 - p0)
        e.feature = feature
        self._set_fix(i, e, now, new, t, d)
        self._set_busy(i, e, t + d)

    def _pose_one(self, i, e, t, pose):
        """The one-character path (floats): per-eye angles and the lids of row ``i``."""
        eye_yaw, eye_pitch, head_yaw, _, torso_yaw, _, root_yaw = pose
        x = (t - e.f_t0) / e.f_d
        f = e.f1 if x >= 1.0 else _lerp3(e.f0, e.f1, smoothstep(x))
        psi_deg = head_yaw + torso_yaw + root_yaw  # the head's yaw in the character frame
        key = (psi_deg, f)
        if key != e.corr_key:  # vergence only changes with the head's yaw or the fixation
            e.corr_key = key
            e.corr = self._vergence(e.tdir, f, psi_deg * _RAD)
            self.fixation_m[i] = f
        cyl, cpl, cyr, cpr = e.corr
        x = (t - e.m_t0) / e.m_d
        my, mp = e.m1 if x >= 1.0 else _lerp2(e.m0, e.m1, smoothstep(x))
        eye_yaw += my
        eye_pitch += mp
        left_pitch, right_pitch = eye_pitch + cpl, eye_pitch + cpr
        out = self._angles_mv  # flat views: a float store without numpy's item machinery
        out[4 * i] = eye_yaw + cyl
        out[4 * i + 1] = left_pitch
        out[4 * i + 2] = eye_yaw + cyr
        out[4 * i + 3] = right_pitch
        p = self.p
        down = -(0.5 * (left_pitch + right_pitch)) * p.lid_per_deg_down
        down = 0.0 if down <= 0.0 else (1.0 if down >= 1.0 else down)
        tau = t - e.b_t0
        if tau < self._blink_len:  # as the numpy path's mask
            b = blink_closure(tau, p.blink_close_s, p.blink_closed_s, p.blink_open_s)
            down = b + (1.0 - b) * down
        self._lid_mv[i] = down

    def _vergence(self, tdir, f, psi):
        """(left yaw, left pitch, right yaw, right pitch) to add to the cyclopean eye: each
        eye's direction to ``f`` less the shift target's direction from the eyes' midpoint.
        The left eye sits at +half the IPD along the head's left axis (cos psi, 0, -sin psi),
        the right eye at minus that."""
        fx, fy, fz = f
        hc = self._half_ipd * math.cos(psi)
        hs = self._half_ipd * math.sin(psi)
        ty, tp = tdir
        dx, dz = fx - hc, fz + hs
        cyl = wrap_deg(math.atan2(dx, dz) * _DEG - ty)
        cpl = math.atan2(fy, math.hypot(dx, dz)) * _DEG - tp
        dx, dz = fx + hc, fz - hs
        cyr = wrap_deg(math.atan2(dx, dz) * _DEG - ty)
        cpr = math.atan2(fy, math.hypot(dx, dz)) * _DEG - tp
        return cyl, cpl, cyr, cpr

    def _pose_rows(self, t, pose):
        """The several-character path: :meth:`_pose_one`'s formulas with numpy over every
        row (a row whose pose and ramps did not change gets the values it had)."""
        p = self.p
        f = self._f1 if t >= self._f_end else _ramp_rows(t, self._f0, self._f1, self._f_t0,
                                                          self._f_d)
        m = self._m1 if t >= self._m_end else _ramp_rows(t, self._m0, self._m1, self._m_t0,
                                                          self._m_d)
        psi = (pose[:, 2] + pose[:, 4] + pose[:, 6]) * _RAD
        hc = (self._half_ipd * np.cos(psi))[:, None]
        hs = (self._half_ipd * np.sin(psi))[:, None]
        # both eyes at once, columns (left, right): sign -1 for the left eye's offset
        dx = f[:, 0:1] + _EYE_SIGNS * hc
        dz = f[:, 2:3] - _EYE_SIGNS * hs
        out = self.angles_deg
        out[:, 0::2] = (pose[:, 0:1] + m[:, 0:1]) + wrap_deg(
            np.arctan2(dx, dz) * _DEG - self._tdir[:, 0:1])
        out[:, 1::2] = (pose[:, 1:2] + m[:, 1:2]) + (
            np.arctan2(f[:, 1:2], np.hypot(dx, dz)) * _DEG - self._tdir[:, 1:2])
        self.fixation_m[:] = f
        lid = np.minimum(np.maximum(-(0.5 * (out[:, 1] + out[:, 3])) * p.lid_per_deg_down,
                                    0.0), 1.0)
        tau = t - self._b_t0
        blinking = tau < self._blink_len
        if blinking.any():
            close, closed, opening = p.blink_close_s, p.blink_closed_s, p.blink_open_s
            tau = tau[blinking]
            b = np.where(tau < close, _smooth_np(tau / close),
                         np.where(tau - close < closed, 1.0,
                                  1.0 - _smooth_np((tau - close - closed) / opening)))
            lid[blinking] = b + (1.0 - b) * lid[blinking]
        self.lid_closed[:] = lid


def _ramp_rows(t, a0, a1, t0, d):
    """Rows of a0 -> a1 ramps (smoothstep from t0 over d) at time t: a1 where done."""
    out = a1.copy()
    x = (t - t0) / d
    ramp = x < 1.0
    if ramp.any():
        w = _smooth_np(x[ramp])[:, None]
        start = a0[ramp]
        out[ramp] = start + (a1[ramp] - start) * w
    return out


def _lerp2(a, b, w):
    return a[0] + (b[0] - a[0]) * w, a[1] + (b[1] - a[1]) * w


def _lerp3(a, b, w):
    return a[0] + (b[0] - a[0]) * w, a[1] + (b[1] - a[1]) * w, a[2] + (b[2] - a[2]) * w
