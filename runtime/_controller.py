"""The real-time controller: conversation states, the S_u/S_o attention process, the
reflexive rules, and the pose of one or N characters at a fixed tick (paper sec. 5-6).

One :meth:`Controller.tick` per frame. Cues (:class:`~gazeshare.runtime.Cue`, already
parsed) whose time has come are handed to the tick that passes them; everything the tick
needs is preallocated, and the pose comes from buffers that the transition model's numpy
twin fills when a shift is planned, so a quiet tick is a handful of scalar comparisons and
one gather. The rules and their settings are documented in docs/runtime.md.

All characters of one controller share the scene and the cues (one user); each has its own
attention process. Every random draw comes from the PCG32 streams of one seed
(:mod:`._random`; the algorithm and the order of draws: docs/runtime.md).
"""

from __future__ import annotations

import heapq
import math

import numpy as np

from gazeshare.model import CHANNELS, Params, paper_params
from gazeshare.model._share import importance_scale
from gazeshare.model._transition_np import (
    attention_delay_s_np,
    _EYE_FROM_CHANNELS,
    retarget_np,
    transition_segment_np,
)

from ._cues import ASR, CHARACTER_SPEECH, MOTION, SPEECH_LEVEL, USER_FACE, USER_GAZE, Cue
from ._eyes import EyeLayer, direction_deg, wrap_deg
from ._random import runtime_streams
from ._scene import Scene, _normalise_text, default_scene

CONVERSATION_STATES = ("idle", "speaking_start", "speaking", "speaking_end", "listening")
IDLE, SPEAKING_START, SPEAKING, SPEAKING_END, LISTENING = range(5)
ATTENTION_STATES = ("other", "user")  # index = 1 for S_u
TARGET_KINDS = ("user", "idle", "motion", "joint", "aversion")
K_USER, K_IDLE, K_MOTION, K_JOINT, K_AVERSION = range(5)
POSE_FIELDS = CHANNELS
"""The columns of a pose (N, 7): the measured channels, :data:`gazeshare.model.CHANNELS`."""

_PHASE_GROUPS = 8  # N characters decide in 8 staggered groups (batched shift planning)
_BUFFER_S = 2.0  # seconds of pose samples planned ahead per shift (refilled while moving)
_DEFAULT_IDLE = ((0.35, -0.45, 1.2), (-0.45, -0.35, 1.3), (0.6, 0.1, 1.0), (-0.7, 0.05, 1.0))


class Controller:
    """Reactive attention for ``n_characters`` characters at ``rate_hz``.

    Parameters: ``params`` (:class:`~gazeshare.model.Params`, default the paper's), ``scene``
    (default the packaged weapon shop), ``seed`` (the one random stream), ``reactive`` (False:
    the paper's baseline without sec. 6: user speech level, motion and gaze are ignored),
    ``dialogue`` (answer ``asr`` cues from the scene's script), ``animate`` (False: attention
    process only, no poses; for statistics), ``record_events`` (keep a list of detected cues
    and utterances for the timeline figure).

    After each :meth:`tick`: :attr:`t`, :attr:`pose` (N, 7; :data:`POSE_FIELDS`),
    :attr:`attention_state` (N; 1 = user), :attr:`target_kind`, :attr:`target_m` (N, 3),
    :attr:`attention_yaw_deg`, :attr:`attention_pitch_deg`, :attr:`R`, :attr:`L_s`,
    :attr:`conversation_state` (index into :data:`CONVERSATION_STATES`).
    """

    def __init__(self, params: Params | None = None, scene: Scene | None = None, *,
                 n_characters: int = 1, rate_hz: float = 60.0, seed: int = 0,
                 reactive: bool = True, dialogue: bool = True, animate: bool = True,
                 record_events: bool = False, record_eyes: bool = False):
        if not (isinstance(n_characters, (int, np.integer)) and n_characters >= 1):
            raise ValueError(f"n_characters must be a positive integer, got {n_characters!r}")
        if not (rate_hz > 0 and math.isfinite(rate_hz)):
            raise ValueError(f"rate_hz must be positive, got {rate_hz!r}")
        self.params = paper_params() if params is None else params
        self.scene = default_scene() if scene is None else scene
        self.settings = self.scene.controller
        self.n = n = int(n_characters)
        self.rate_hz = float(rate_hz)
        self.dt = 1.0 / self.rate_hz
        self.reactive = bool(reactive)
        self.use_dialogue = bool(dialogue)
        self.animate = bool(animate)
        # one stream per process of one seed: the S_u/S_o decisions and the choice of idle
        # targets apart, so that where the character looks never changes when it looks
        # (rules on C_o only), and the eyes' draws never move either
        self.streams = runtime_streams(seed)
        self._decision_rng = self.streams["decisions"]
        self._target_rng = self.streams["idle_targets"]
        self.events = [] if record_events else None

        att = self.params.attention
        self._state_params = [(float(att.states[s].R), float(att.states[s].L_s))
                              for s in CONVERSATION_STATES]
        self._speech_rule = (float(att.speech_onset.R), float(att.speech_onset.L_s))
        self._motion_rule = (float(att.motion.R), float(att.motion.L_s))
        self._aversion_after_s = float(att.mutual_gaze_aversion_after_s)
        self._joint_dwell_s = float(att.joint_attention_dwell_s)
        tp = self.params.transition
        self._t0_none = float(attention_delay_s_np(tp, cue="none"))
        self._t0_motion = float(attention_delay_s_np(tp, cue="motion"))
        self._t0_track = float(tp.t0_min_s)
        self._tp = tp

        # idle targets (points for S_o when no rule applies)
        pois = self.scene.points_of_interest
        if self.scene.idle_targets:
            self._idle = [(pois[name].position_m, importance_scale(pois[name].importance))
                          for name in self.scene.idle_targets]
        else:
            self._idle = [(p, 1.0) for p in _DEFAULT_IDLE]
        self._idle_m = np.array([p for p, _ in self._idle], dtype=float)
        self._idle_imp = np.array([imp for _, imp in self._idle], dtype=float)
        self._idle_dir = np.array([direction_deg(p) for p, _ in self._idle])

        # -- global (one user) state ------------------------------------------------------
        self.k = 0
        self.t = 0.0
        self.conversation_state = IDLE
        self.user_face_m = tuple(self.scene.virtual_camera_m)
        self._user_dir = direction_deg(self.user_face_m)
        self._char_speaking = False
        self._char_start_t = 0.0
        self._char_end_t = math.inf  # known end of the current utterance
        self._end_window_until = -math.inf  # speaking_end after an end cue of unknown timing
        self._user_speaking = False
        self._user_onset_t = -math.inf
        self._user_loud_t = -math.inf
        self._onset_fired = False
        self._sensor_utterance = False  # between a speech_level "onset" and its "offset"
        self._override = None  # (kind, R, L, until)
        self._override_point = None  # motion location while the motion override holds
        self._motion_importance = 1.0
        # a reflex requested by a cue of this tick: ("speech", dbfs) or ("motion", p, amount)
        self._req = None
        self._gaze_t = -math.inf
        self._mutual_start = None
        self._mutual_active = False
        self._dwell_anchor = None
        self._dwell_start = None
        self._dwell_poi = None
        self._joint_point = None
        self._joint_importance = 1.0
        self._events_heap = []  # (t, seq, Cue) from the dialogue script
        self._seq = 0
        self.R, self.L_s = self._state_params[IDLE]
        self._last_params = None

        # -- per-character state ----------------------------------------------------------
        self.attention_state = np.ones(n, dtype=np.int8)
        self.target_kind = np.zeros(n, dtype=np.int8)
        self.target_m = np.tile(np.asarray(self.user_face_m, dtype=float), (n, 1))
        self.attention_yaw_deg = np.full(n, self._user_dir[0])
        self.attention_pitch_deg = np.full(n, self._user_dir[1])
        self.importance = np.ones(n)
        self._next_dec = np.zeros(n)
        self._next_dec_min = 0.0
        self._retarget = np.zeros(n, dtype=bool)
        self._retarget_any = False
        self._retarget_t0 = np.full(n, self._t0_none)
        self._pend_t = np.full(n, math.inf)
        self._pend_min = math.inf
        self._pend_yaw = np.zeros(n)
        self._pend_pitch = np.zeros(n)
        self._pend_imp = np.ones(n)
        self._pend_m = np.tile(np.asarray(self.user_face_m, dtype=float), (n, 1))
        self._pend_user = np.ones(n, dtype=bool)
        # the speech-onset reflex's shift, until it starts: its T_0 follows the utterance's
        # loudest level so far (sec. 6.3), counted from the reflex's tick
        self._reflex_pending = np.zeros(n, dtype=bool)
        self._reflex_t = -math.inf
        self._reflex_dbfs = -math.inf
        self._ar = np.arange(n)
        # decision phase groups: a fresh schedule starts (1 - g / G) periods ahead for group g
        groups = min(n, _PHASE_GROUPS)
        self._phase_left = 1.0 - (np.arange(n) % groups) / groups

        self.pose = np.zeros((n, 7))
        # the eyes over the pose (docs/eyes.md): blinks, saccades, vergence, lids
        self.eye_log = [] if record_eyes else None
        self._eyes = EyeLayer(self.params.eyes, n, self.streams, dt=self.dt, state=IDLE,
                              log=self.eye_log)
        self._eye_state = IDLE
        if self.animate:
            kbuf = max(2, int(math.ceil(_BUFFER_S * self.rate_hz)) + 1)
            self._kbuf = kbuf
            self._steps = np.arange(kbuf) * self.dt
            self._buf = np.zeros((n, kbuf, 7))
            self._buf_k0 = np.zeros(n, dtype=np.int64)
            self._buf_last = np.zeros(n, dtype=np.int64)  # index of the last valid sample
            self._refill_k = np.full(n, np.iinfo(np.int64).max)
            self._refill_min = np.iinfo(np.int64).max
            self._active_until_k = -1
            seg = transition_segment_np(np.zeros(n), np.zeros(n), self.params)
            self._segment = type(seg)(*(np.array(f) for f in seg))
            self._seg_end = np.zeros(n)
            # start at rest already looking at the user: plan the first shift at t = 0
            self._pend_t[:] = 0.0
            self._pend_min = 0.0
            self._pend_yaw[:] = self._user_dir[0]
            self._pend_pitch[:] = self._user_dir[1]

    @property
    def eye_angles_deg(self):
        """(N, 4) per-eye yaw and pitch in the head (left yaw, left pitch, right yaw, right
        pitch; :data:`~gazeshare.runtime.EYE_FIELDS`): the cyclopean ``pose`` eye with
        vergence, face saccades and microsaccades (docs/eyes.md)."""
        return self._eyes.angles_deg

    @property
    def lid_closed(self):
        """(N,) lid closure, 0 open .. 1 shut: blinks, and the lids following the eyes down."""
        return self._eyes.lid_closed

    @property
    def fixation_m(self):
        """(N, 3) the point the two eyes converge on (character frame, metres)."""
        return self._eyes.fixation_m

    @property
    def blink_counts(self):
        """(N, 2) blinks so far by cause (spontaneous, gaze-evoked)."""
        return self._eyes.blinks

    @property
    def motion_point_m(self):
        """The motion location (character frame) while the motion rule holds, else None."""
        return self._override_point

    @property
    def joint_point_m(self):
        """The joint-attention region's centre while the user's gaze dwells there, else None."""
        return self._joint_point

    # -- cues ---------------------------------------------------------------------------
    def push_event(self, cue: Cue) -> None:
        """Schedule an internal cue (dialogue replies) for the tick that reaches ``cue.t``."""
        heapq.heappush(self._events_heap, (cue.t, self._seq, cue))
        self._seq += 1

    def _event(self, t, label, text=""):
        if self.events is not None:
            self.events.append((t, label, text))

    def apply_cue(self, cue: Cue) -> None:
        """Update the user/conversation state from one cue (called by :meth:`tick`)."""
        code = cue.code
        if code == SPEECH_LEVEL:
            if not self.reactive:
                return
            s = self.settings
            marker = cue.text  # the sensor's "onset"/"offset" (relative to its noise floor)
            if marker == "onset":
                self._sensor_utterance = True
            elif marker == "offset":
                self._sensor_utterance = False
            # speech: the absolute threshold, or inside an utterance the sensor marked
            # (its onset block included; its offset block is the quiet that ended it)
            if cue.value >= s.speech_threshold_dbfs or self._sensor_utterance:
                if not self._user_speaking:
                    self._user_speaking = True
                    self._user_onset_t = cue.t
                    self._onset_fired = False
                    self._event(cue.t, "user_speech_start")
                elif marker == "onset" and not self._onset_fired:
                    self._user_onset_t = cue.t  # a new utterance by the sensor's account
                self._user_loud_t = cue.t
                if self._onset_fired and cue.value > self._reflex_dbfs:
                    self._louder_onset(cue.value)
                if not self._onset_fired and (
                        marker == "onset"
                        or (cue.value >= s.speech_onset_threshold_dbfs
                            and cue.t - self._user_onset_t <= s.speech_onset_window_s)):
                    self._onset_fired = True
                    self._reflex_dbfs = cue.value
                    self._req = ("speech", cue.value)
                    self._event(cue.t, "speech_onset", f"{cue.value:.0f} dBFS"
                                + (" (sensor onset)" if marker == "onset" else ""))
        elif code == USER_GAZE:
            if self.reactive:
                self._gaze(cue)
        elif code == USER_FACE:
            self._user_face(cue.point_m)
        elif code == MOTION:
            if self.reactive and cue.value >= self.settings.motion_threshold:
                self._req = ("motion", cue.point_m, cue.value)
                self._event(cue.t, "motion", f"{cue.value:.2g}")
        elif code == CHARACTER_SPEECH:
            if cue.text == "start":
                self._char_speaking = True
                self._char_start_t = cue.t
                self._char_end_t = cue.t + cue.value if cue.value == cue.value else math.inf
                self._end_window_until = -math.inf
                self._event(cue.t, "character_speech_start")
            elif self._char_speaking:
                self._char_speaking = False
                if self._char_end_t == math.inf:
                    self._end_window_until = cue.t + self.settings.speaking_end_s
                self._char_end_t = math.inf
                self._event(cue.t, "character_speech_end")
        elif code == ASR:
            self._event(cue.t, "asr", cue.text)
            if self.use_dialogue:
                self._reply(cue)

    def _louder_onset(self, dbfs):
        """A louder block of the utterance whose onset fired the reflex: a shorter T_0 for
        the reflex's shift while it has not started (louder speech: sooner, sec. 6.3)."""
        self._reflex_dbfs = dbfs
        req = self._req
        if req is not None and req[0] == "speech":  # the reflex fires at the end of this tick
            self._req = ("speech", max(req[1], dbfs))
            return
        if not (self.animate and self._reflex_pending.any()):
            return
        t0 = float(attention_delay_s_np(self._tp, cue="speech", dbfs=dbfs))
        start = max(self.t, self._reflex_t + t0)
        rows = self._reflex_pending & (self._pend_t > start)
        if self._retarget_any:  # planned later this tick: the T_0 it will use
            self._retarget_t0[rows & self._retarget] = start - self.t
        self._pend_t[rows & ~self._retarget] = start
        self._pend_min = float(self._pend_t.min())

    def _reply(self, cue):
        script = self.scene.dialogue
        text = f" {_normalise_text(cue.text)} "
        for rule in script.rules:
            if any(f" {m} " in text for m in rule.match):
                start = cue.t + script.reply_delay_s
                if self._char_speaking and self._char_end_t < math.inf:
                    start = max(start, self._char_end_t)
                self.push_event(Cue(start, CHARACTER_SPEECH, None, rule.duration_s, "start"))
                self.push_event(Cue(start + rule.duration_s, CHARACTER_SPEECH, None, math.nan,
                                    "end"))
                self._event(start, "reply", rule.reply)
                return

    def _user_face(self, p):
        old = self._user_dir
        self.user_face_m = p
        self._user_dir = new = direction_deg(p)
        moved = abs(wrap_deg(new[0] - old[0])) + abs(new[1] - old[1])
        if moved > self.settings.retarget_threshold_deg:
            rows = (self.attention_state == 1) & (self.target_kind == K_USER)
            if rows.any():
                self._set_target(rows, K_USER, p, 1.0, self._t0_track)
        elif self.animate:  # the eyes follow (the distance, a small step); the head stays
            self._pend_m[self._pend_user & (self._pend_t < math.inf)] = p  # not started yet
            self._eyes.user_moved(self.t, tuple(p))

    def _gaze(self, cue):
        s = self.settings
        p = cue.point_m
        self._gaze_t = cue.t
        if math.dist(p, (0.0, 0.0, 0.0)) <= self.scene.face_radius_m:
            if self._mutual_start is None:
                self._mutual_start = cue.t
            self._dwell_anchor = self._dwell_start = None
            return
        self._mutual_start = None
        poi = self.scene.poi_at(p)
        if poi is not None:
            p = poi.position_m
        if self._dwell_anchor is None or math.dist(p, self._dwell_anchor) > s.gaze_dwell_radius_m:
            self._dwell_anchor = p
            self._dwell_start = cue.t
            self._dwell_poi = poi

    # -- the tick -----------------------------------------------------------------------
    def tick(self, cues=()):
        """Advance one tick: apply ``cues`` (those with ``t`` up to this tick's time), then
        update states, decide, plan shifts and sample the pose."""
        t = self.t = self.k * self.dt
        for cue in cues:
            self.apply_cue(cue)
        heap = self._events_heap
        while heap and heap[0][0] <= t:
            self.apply_cue(heapq.heappop(heap)[2])

        self._update_conversation(t)
        if self._override is not None and t >= self._override[3]:
            self._override = None
            self._override_point = None
        if self._gaze_t > -math.inf:
            self._update_gaze_rules(t)

        if self._override is not None:
            self.R, self.L_s = self._override[1], self._override[2]
        else:
            self.R, self.L_s = self._state_params[self.conversation_state]
        params = (self.R, self.L_s)
        if params != self._last_params:
            self._last_params = params
            if self._req is None:
                self._decide(self._ar, t, fresh=True)
        if self._req is not None:
            self._reflex(t)
        if t >= self._next_dec_min:
            due = np.flatnonzero(self._next_dec <= t)
            self._decide(due, t, fresh=False)
        if self._retarget_any:
            self._plan(t)
        if self.animate:
            if self.conversation_state != self._eye_state:  # the eyes' blink rate, mode
                self._eye_state = self.conversation_state
                self._eyes.set_state(self.conversation_state, t)
            if t >= self._pend_min:
                self._start_shifts(t)
            k = self.k
            if k >= self._refill_min:
                self._refill(np.flatnonzero(self._refill_k <= k), t)
            if k <= self._active_until_k:
                if self.n == 1:  # scalar indexing: a third of the cost of the gather
                    j = k - int(self._buf_k0[0])
                    last = int(self._buf_last[0])
                    self.pose[0] = self._buf[0, j if j < last else last]
                else:
                    j = k - self._buf_k0
                    np.minimum(j, self._buf_last, out=j)
                    self.pose[:] = self._buf[self._ar, j]
            self._tick_eyes(k, t)
        self.k += 1
        return self

    def _tick_eyes(self, k, t):
        """The eyes of the characters whose pose moved on this tick or whose eye events are
        due (blinks, saccades in flight)."""
        eyes = self._eyes
        moving = k <= self._active_until_k
        if not moving and t < eyes.wake_min:
            return
        if self.n > 1:
            moving = ((k - self._buf_k0) <= self._buf_last) if moving else False
        eyes.update(t, self.pose, moving)

    def _update_conversation(self, t):
        s = self.settings
        if self._user_speaking and t - self._user_loud_t >= s.speech_offset_hold_s:
            self._user_speaking = False
            self._event(t, "user_speech_end")
        if self._char_speaking:
            if t - self._char_start_t < s.speaking_start_s:
                state = SPEAKING_START
            elif self._char_end_t - t <= s.speaking_end_s:
                state = SPEAKING_END
            else:
                state = SPEAKING
        elif t < self._end_window_until and not self._user_speaking:
            state = SPEAKING_END
        elif self._user_speaking:
            state = LISTENING
        else:
            state = IDLE
        self.conversation_state = state

    def _update_gaze_rules(self, t):
        s = self.settings
        if t - self._gaze_t > s.cue_timeout_s:  # gaze tracking lost: no dwell
            self._mutual_start = self._dwell_anchor = self._dwell_start = None
        # dwell times run to the latest gaze sample (sample-and-hold up to cue_timeout_s)
        g = self._gaze_t
        mutual = self._mutual_start is not None and g - self._mutual_start > self._aversion_after_s
        if mutual and not self._mutual_active:
            self._event(t, "mutual_gaze")
            # raise the probability of looking away: decide now for those on the user
            self._mutual_active = True
            rows = np.flatnonzero(self.attention_state == 1)
            if rows.size and not (self._override is not None and self._override[0] == "speech"):
                self._decide(rows, t, fresh=True)
        self._mutual_active = mutual
        joint = None
        if self._dwell_start is not None and g - self._dwell_start > self._joint_dwell_s:
            joint = self._dwell_anchor
            dwell = g - self._dwell_start
            level = "high" if dwell > s.importance_high_dwell_s else "medium"
            poi = self._dwell_poi
            imp = min(importance_scale(level), importance_scale(poi.importance) if poi else 1.0)
            if joint != self._joint_point or imp != self._joint_importance:
                if joint != self._joint_point:
                    self._event(t, "joint_attention", poi.name if poi else "")
                self._joint_point, self._joint_importance = joint, imp
                if self._override is None or self._override[0] != "motion":
                    rows = (self.attention_state == 0) & (
                        (self.target_kind == K_IDLE) | (self.target_kind == K_JOINT)
                        | (self.target_kind == K_AVERSION))
                    if rows.any():
                        self._set_target(rows, K_JOINT, joint, imp, self._t0_none)
        self._joint_point = joint
        if joint is None:
            self._joint_importance = 1.0

    def _period(self, R, L):
        # eq. 17: t = (1 - R) L; at R = 1 the period would vanish: decide every L instead
        return L if R >= 1.0 else (1.0 - R) * L

    def _reflex(self, t):
        req, self._req = self._req, None
        if req[0] == "speech":
            R, L = self._speech_rule
            hold = self.settings.speech_onset_hold_s
            self._override = ("speech", R, L, t + (L if hold is None else hold))
            self.R, self.L_s = R, L
            t0 = float(attention_delay_s_np(self._tp, cue="speech", dbfs=req[1]))
            self.attention_state[:] = 1
            self._set_target(np.ones(self.n, dtype=bool), K_USER, self.user_face_m, 1.0, t0)
            self._reflex_pending[:] = True
            self._reflex_t, self._reflex_dbfs = t, req[1]
        else:
            R, L = self._motion_rule
            hold = self.settings.motion_hold_s
            self._override = ("motion", R, L, t + (L if hold is None else hold))
            self.R, self.L_s = R, L
            p, amount = req[1], req[2]
            self._override_point = p
            level = "high" if amount >= self.settings.motion_threshold * \
                self.settings.motion_high_factor else "medium"
            self._motion_importance = importance_scale(level)
            self.attention_state[:] = 0
            self._set_target(np.ones(self.n, dtype=bool), K_MOTION, p, self._motion_importance,
                             self._t0_motion)
        self._last_params = (self.R, self.L_s)
        self._next_dec[:] = t + self._period(self.R, self.L_s) * self._phase_left
        self._next_dec_min = float(self._next_dec.min())

    def _decide(self, rows, t, *, fresh):
        """Draw the next attention state for ``rows`` (eq. 15-16: S_u with probability R
        whatever the current state, S_o otherwise)."""
        if len(rows) == 0:
            return
        R, L = self.R, self.L_s
        period = self._period(R, L)
        if fresh:
            # characters keep their phase group, so N characters do not glance in lockstep
            self._next_dec[rows] = t + period * self._phase_left[rows]
        else:
            # keep the schedule on its own grid; several elapsed periods are one draw
            # (the next state does not depend on the current one)
            nd = self._next_dec[rows]
            late = np.floor((t - nd) / period) + 1.0
            self._next_dec[rows] = nd + np.maximum(late, 1.0) * period
        self._next_dec_min = float(self._next_dec.min())
        old = self.attention_state[rows]
        uniform = self._decision_rng.uniform
        u = np.array([uniform() for _ in range(len(rows))])  # one per row, in row order
        if self._mutual_active and not (self._override is not None
                                        and self._override[0] == "speech"):
            # sec. 6.1: mutual gaze over 1 s raises P_uo for those on the user
            p_stay = min(R, 1.0 - self.settings.mutual_gaze_aversion_probability)
            p_user = np.where(old == 1, p_stay, R)
            new = (u < p_user).astype(np.int8)
        else:
            new = (u < R).astype(np.int8)
        self.attention_state[rows] = new
        change = new != old
        if change.any():
            to_user = rows[change & (new == 1)]
            to_other = rows[change & (new == 0)]
            if len(to_user):
                self._set_target(to_user, K_USER, self.user_face_m, 1.0, self._t0_none)
            if len(to_other):
                self._choose_other(to_other)

    def _choose_other(self, rows):
        """C_o: the motion location, the joint-attention region, or an idle target."""
        if self._override_point is not None:
            self._set_target(rows, K_MOTION, self._override_point, self._motion_importance,
                             self._t0_none)
        elif self._joint_point is not None:
            self._set_target(rows, K_JOINT, self._joint_point, self._joint_importance,
                             self._t0_none)
        else:
            below, m = self._target_rng.below, len(self._idle_m)
            picks = np.array([below(m) for _ in range(len(rows))], dtype=np.int64)
            self._set_targets(rows, K_AVERSION if self._mutual_active else K_IDLE,
                              self._idle_m[picks], self._idle_imp[picks],
                              self._idle_dir[picks], self._t0_none)

    def _set_target(self, rows, kind, point, imp, t0):
        """One target for ``rows`` (indices or a boolean mask)."""
        self._reflex_pending[rows] = False
        self.target_kind[rows] = kind
        self.target_m[rows] = point
        self.importance[rows] = imp
        yaw, pitch = direction_deg(point)
        self.attention_yaw_deg[rows] = yaw
        self.attention_pitch_deg[rows] = pitch
        self._retarget_t0[rows] = t0
        self._retarget[rows] = True
        self._retarget_any = True

    def _set_targets(self, rows, kind, points, imps, dirs, t0):
        """Per-row targets (``points`` (M, 3), ``imps`` (M,), ``dirs`` (M, 2) yaw/pitch)."""
        self._reflex_pending[rows] = False
        self.target_kind[rows] = kind
        self.target_m[rows] = points
        self.importance[rows] = imps
        self.attention_yaw_deg[rows] = dirs[:, 0]
        self.attention_pitch_deg[rows] = dirs[:, 1]
        self._retarget_t0[rows] = t0
        self._retarget[rows] = True
        self._retarget_any = True

    def _plan(self, t):
        """Schedule the shift of every retargeted character at t + T_0 (the eye onset)."""
        rows = self._retarget
        self._retarget_any = False
        if self.animate:
            self._pend_t[rows] = t + self._retarget_t0[rows]
            self._pend_yaw[rows] = self.attention_yaw_deg[rows]
            self._pend_pitch[rows] = self.attention_pitch_deg[rows]
            self._pend_imp[rows] = self.importance[rows]
            self._pend_m[rows] = self.target_m[rows]
            self._pend_user[rows] = self.target_kind[rows] == K_USER
            self._pend_min = float(self._pend_t.min())
        rows[:] = False

    def _start_shifts(self, t):
        rows = self._pend_t <= t
        at = np.where(rows, self._pend_t, t)
        root0 = self.pose[:, 6]
        # the target relative to the current root stays within (-180, 180]
        yaw = root0 + wrap_deg(self._pend_yaw - root0)
        if rows.all():
            seg = retarget_np(self._segment, at, yaw, self._pend_pitch, self.params,
                              importance=self._pend_imp)
            self._segment = type(seg)(*(np.array(f) for f in seg))  # writable, own memory
        else:
            # plan only the rows that start a shift (the twin's cost is per call, not per row)
            idx = np.flatnonzero(rows)
            sub = type(self._segment)(*(f[idx] for f in self._segment))
            new = retarget_np(sub, at[idx], yaw[idx], self._pend_pitch[idx], self.params,
                              importance=self._pend_imp[idx])
            for full, part in zip(self._segment, new):
                full[idx] = part
        self._shifts_to_eyes(np.flatnonzero(rows), t, yaw)
        self._pend_t[rows] = math.inf
        self._reflex_pending[rows] = False
        self._pend_min = float(self._pend_t.min())
        seg_end = (self._segment.start_s + self._segment.duration_s).max(axis=-1)
        self._seg_end[rows] = seg_end[rows]
        self._refill(np.flatnonzero(rows), t)

    def _shifts_to_eyes(self, idx, t, yaw):
        """Tell the eyes about the shifts starting now (ascending characters): the target
        point and the gaze amplitude from the current pose (for gaze-evoked blinks)."""
        pose = self.pose
        for i in idx.tolist():
            p = pose[i]
            gaze_yaw = float(p[0] + p[2] + p[4] + p[6])
            gaze_pitch = float(p[1] + p[3] + p[5])
            amp = math.hypot(wrap_deg(float(yaw[i]) - gaze_yaw),
                             float(self._pend_pitch[i]) - gaze_pitch)
            self._eyes.shift_started(i, t, tuple(self._pend_m[i].tolist()),
                                     bool(self._pend_user[i]), amp)

    def _sample(self, idx, times):
        """Poses (len(idx), len(times), 7) of the planned shifts of ``idx`` at ``times``.

        ``segment_trajectory_np`` in the buffer's layout: the channels' quintics in Horner
        form, the eye = clip(gaze - head - torso (- root)) (the runtime's segments are exact:
        eye softness 0).
        """
        seg = self._segment
        if len(idx) == 1:
            i = int(idx[0])
            st, du, c, lim = (seg.start_s[i], seg.duration_s[i], seg.coef_deg[i],
                              seg.eye_limit_deg[i])
            tau = np.subtract.outer(times, st)  # (m, 7)
            tau /= du
            np.clip(tau, 0.0, 1.0, out=tau)
            p = c[5] * tau
            for j in (4, 3, 2, 1):
                p += c[j]
                p *= tau
            p += c[0]
            raw = p @ _EYE_FROM_CHANNELS
            np.clip(raw, -lim, lim, out=p[:, :2])
            return p[None]
        st = seg.start_s[idx][:, None, :]
        du = seg.duration_s[idx][:, None, :]
        c = seg.coef_deg[idx][:, :, None, :]  # (n, 6, 1, 7)
        lim = seg.eye_limit_deg[idx][:, None, :]
        tau = times[None, :, None] - st
        tau /= du
        np.clip(tau, 0.0, 1.0, out=tau)
        p = c[:, 5] * tau
        for j in (4, 3, 2, 1):
            p += c[:, j]
            p *= tau
        p += c[:, 0]
        raw = p @ _EYE_FROM_CHANNELS
        np.clip(raw, -lim, lim, out=p[..., :2])
        return p

    def _refill(self, idx, t):
        """Sample the planned shifts of ``idx`` at the coming tick times into the buffers."""
        if len(idx) == 0:
            return
        kbuf = self._kbuf
        need = np.ceil((self._seg_end[idx] - t) * self.rate_hz + 1e-9).astype(np.int64) + 1
        need = np.clip(need, 1, kbuf)
        m = int(need.max())
        times = t + self._steps[:m]
        self._buf[idx, :m] = self._sample(idx, times)
        k = self.k
        self._buf_k0[idx] = k
        self._buf_last[idx] = need - 1
        # still moving past the buffer's end: refill when its last sample is reached
        covered = t + (need - 1) * self.dt
        self._refill_k[idx] = np.where(self._seg_end[idx] > covered + 1e-9, k + need - 1,
                                       np.iinfo(np.int64).max)
        self._refill_min = int(self._refill_k.min())
        self._active_until_k = max(self._active_until_k, int((k + need - 1).max()))
