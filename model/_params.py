"""The one parameter container: share, transition and attention parameters.

Plain frozen dataclasses (numpy only, so the runtime can import them without
JAX). ``gazeshare.model._smooth`` registers them as JAX pytrees, so a whole
``Params`` can be passed through ``jit``/``vmap``/``grad``; every numeric field
is a leaf (a float, or an array when batched over subjects).

Units are in the field names (docs/conventions.md). Defaults are the paper's values
(Hoshino & Mori, sec. 3.1-3.2, Table 1, sec. 6) and, for timing, values from
the gaze-shift literature documented on :class:`TransitionParams`.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Any

IMPORTANCE_SCALE = {"low": 1.0, "medium": 0.75, "high": 0.5}
"""Importance of the attended point scales alpha (paper sec. 3.2)."""

SHARE_MODELS = ("paper", "eye_range")
"""Share models: ``paper`` is eq. 3-8 as printed; ``eye_range`` adds the start position, a
head gain and the eye's motor range (docs/share-model.md) and contains ``paper``."""

CONVERSATION_STATES = ("idle", "speaking_start", "speaking", "speaking_end", "listening")


@dataclass(frozen=True)
class ShareParams:
    """Breakpoints and weights of the share ratios (paper eq. 3-8).

    Horizontal: eye only below b1, eye+head b1..b2, head only b2..b3,
    head+torso b3..b4, root turn beyond b4. Vertical: eye only below c1,
    eye+head c1..c2, head only beyond. ``alpha`` weights the eye share,
    ``beta`` the head share (eq. 3-8).

    ``model="eye_range"`` (Stahl 1999; Freedman & Sparks 1997; Guitton & Volle 1987)
    moves the eye-only range by ``eye_start_gain`` times the eye's start toward the
    target, gives the head ``head_gain`` of the shift beyond it (the eye keeps the rest),
    caps the eye's end position at ``eye_range_deg`` from centre (the head takes what the
    eye cannot) and moves the torso range by ``head_start_gain`` times the head's start.
    At ``eye_start_gain = head_start_gain = 0``, ``head_gain = 1`` and
    ``eye_range_deg = 180`` it is eq. 3-8 exactly.
    """

    yaw_breakpoints_deg: tuple = (15.0, 30.0, 50.0, 130.0)
    pitch_breakpoints_deg: tuple = (10.0, 20.0)
    alpha: Any = 1.0
    beta: Any = 1.0
    # The eye-range model (``model="eye_range"``, docs/share-model.md); at these defaults
    # it is eq. 3-8 exactly, and ``model="paper"`` ignores them.
    model: str = "paper"
    eye_start_gain: Any = 0.0
    head_gain: Any = 1.0
    eye_range_deg: Any = 180.0
    head_start_gain: Any = 0.0

    def __post_init__(self):
        if self.model not in SHARE_MODELS:
            raise ValueError(f"share model must be one of {list(SHARE_MODELS)}, "
                             f"got {self.model!r}")


@dataclass(frozen=True)
class TransitionParams:
    """Timing of a gaze shift (paper sec. 3.3, fig. 7); the model is in ``_transition_np.py``.

    Every field is a plain number (or an array when batched); all are learnable (the JAX
    trajectories are differentiable in each). Defaults from the gaze-shift literature
    (sources in ``docs/transition.md``):

    - Gaze saccade main sequence: peak velocity
      ``V(A) = eye_peak_velocity_deg_s * (1 - exp(-A / eye_velocity_scale_deg))``, saturating
      at 400-700 deg/s (Bahill, Clark & Stark 1975; Baloh et al. 1975). The gaze follows a
      minimum-jerk profile of duration ``1.875 A / V(A)`` (1.875 is the profile's peak/mean
      velocity ratio).
    - ``eye_max_deg`` / ``eye_max_pitch_deg``: oculomotor range, about +-45-55 deg horizontally
      (Guitton & Volle 1987), smaller vertically; the eye is clipped there (E_max of fig. 7).
    - Head onset lags the gaze (eye) onset by tens of ms (``head_latency_s``; Freedman & Sparks
      1997, Zangemeister & Stark 1982); the head duration grows with its amplitude,
      ``head_duration_base_s + head_duration_per_deg_s * amplitude`` (200-600 ms over 10-90 deg).
    - The torso starts ``torso_latency_s`` after the head and moves slower (Land 2004;
      McCluskey & Cullen 2007); the root (feet) turn beyond b4 starts ``root_latency_s``
      after the torso (eye-head-trunk-feet order: Hollands et al. 2004; Anastasopoulos et al.
      2009).
    - ``retarget_scale_deg``: a joint already moving when a new target arrives keeps its
      planned end time plus ``D_fresh(c) * (1 - exp(-(c / retarget_scale_deg)^2))`` for a goal change c,
      so re-sending the same target changes nothing and a large jump gets a full movement time.
    - ``t0_s``: time to direct attention after a cue (paper sec. 3.2, 6.2, 6.3), see
      ``attention_delay_s``: its reducible part ``t0_s - t0_min_s`` is scaled by
      ``t0_motion_scale`` after sudden motion and halved every ``t0_speech_db_per_halving`` dB
      above ``t0_speech_ref_dbfs`` (Pieron's law), the result kept in [t0_min_s, t0_max_s].
    """

    eye_peak_velocity_deg_s: Any = 500.0
    eye_velocity_scale_deg: Any = 14.0
    eye_max_deg: Any = 45.0
    eye_max_pitch_deg: Any = 40.0
    head_latency_s: Any = 0.04
    head_duration_base_s: Any = 0.20
    head_duration_per_deg_s: Any = 0.004
    torso_latency_s: Any = 0.10
    torso_duration_base_s: Any = 0.30
    torso_duration_per_deg_s: Any = 0.005
    root_latency_s: Any = 0.15
    root_duration_base_s: Any = 0.50
    root_duration_per_deg_s: Any = 0.01
    retarget_scale_deg: Any = 5.0
    t0_s: Any = 0.25
    t0_motion_scale: Any = 0.4
    t0_speech_ref_dbfs: Any = -30.0
    t0_speech_db_per_halving: Any = 10.0
    t0_min_s: Any = 0.05
    t0_max_s: Any = 1.0


@dataclass(frozen=True)
class StateAttention:
    """Attention rate R (share of time on the user) and mean duration L_s (sec. 5.1)."""

    R: Any = 0.5
    L_s: Any = 1.0


def _paper_states() -> dict:
    # Table 1 of the paper.
    return {
        "idle": StateAttention(0.5, 1.0),
        "speaking": StateAttention(0.5, 1.0),
        "speaking_start": StateAttention(0.75, 1.0),
        "speaking_end": StateAttention(0.75, 1.0),
        "listening": StateAttention(0.75, 1.5),
    }


@dataclass(frozen=True)
class AttentionParams:
    """Conversation-state attention (Table 1) and the reflexive rules (sec. 6)."""

    states: dict = field(default_factory=_paper_states)
    mutual_gaze_aversion_after_s: Any = 1.0
    joint_attention_dwell_s: Any = 2.0
    motion: StateAttention = field(default_factory=lambda: StateAttention(0.1, 1.0))
    speech_onset: StateAttention = field(default_factory=lambda: StateAttention(1.0, 1.5))


@dataclass(frozen=True)
class BlinkRates:
    """Spontaneous blinks per minute in each conversation state: about 17 at rest and 26 in
    conversation (Bentivoglio et al. 1997, Mov Disord 12:1028)."""

    idle: float = 17.0
    speaking_start: float = 26.0
    speaking: float = 26.0
    speaking_end: float = 26.0
    listening: float = 26.0


@dataclass(frozen=True)
class FaceScan:
    """Saccades between the user's eyes and mouth while the character looks at the user, in
    one conversation mode: the mean interval between them and the share aimed at the mouth."""

    interval_mean_s: float = 1.0
    mouth_probability: float = 0.2


@dataclass(frozen=True)
class EyeParams:
    """Blinks, saccades while the gaze is held, and the two eyes (docs/eyes.md, with sources).

    - Spontaneous blinks: log-normal intervals with mean ``60 / blink_rate_per_min[state]``
      and coefficient of variation ``blink_interval_cv``.
    - A blink closes in ``blink_close_s``, stays shut ``blink_closed_s`` and opens in
      ``blink_open_s`` (fast down, slower up: VanderWerf et al. 2003, J Neurophysiol 89:2784).
    - Gaze-evoked blinks (Evinger et al. 1994, Exp Brain Res 100:337): a gaze shift of
      amplitude A blinks with probability ``gaze_blink_max / (1 + exp(-(A -
      gaze_blink_half_deg) / gaze_blink_width_deg))``.
    - The lids follow the eyes down (Becker & Fuchs 1988, J Neurophysiol 60:1227):
      ``lid_per_deg_down`` of closure per degree of downward eye pitch.
    - Face scanning in mutual gaze (Lee, Badler & Badler 2002, "Eyes Alive"): per mode
      (``talking`` while the character speaks, ``listening`` otherwise) a mean interval
      (log-normal, ``face_interval_cv``) and the share of saccades to the mouth
      (``mouth_below_eyes_m`` below the user's eyes); a saccade of A degrees lasts ``saccade_base_s + saccade_per_deg_s * A``.
    - Microsaccades (Martinez-Conde et al. 2004, Nat Rev Neurosci 5:229): about
      ``microsaccade_rate_hz`` per second, log-normal amplitudes of mean
      ``microsaccade_mean_deg`` capped at ``microsaccade_max_deg``.
    - ``interpupillary_distance_m``: the character's eyes (and the user's, for the face
      features) for vergence.

    Not fitted by the JAX solvers (a pytree with no leaves); ``gazeshare calibrate`` estimates
    the blink rate and the gaze-evoked blink curve from recordings with blink events.
    """

    interpupillary_distance_m: float = 0.063
    blink_rate_per_min: BlinkRates = field(default_factory=BlinkRates)
    blink_interval_cv: float = 0.8
    blink_close_s: float = 0.08
    blink_closed_s: float = 0.03
    blink_open_s: float = 0.17
    gaze_blink_max: float = 0.9
    gaze_blink_half_deg: float = 30.0
    gaze_blink_width_deg: float = 6.0
    lid_per_deg_down: float = 0.01
    face_talking: FaceScan = field(default_factory=lambda: FaceScan(0.8, 0.1))
    face_listening: FaceScan = field(default_factory=lambda: FaceScan(1.2, 0.3))
    face_interval_cv: float = 0.5
    mouth_below_eyes_m: float = 0.07
    saccade_base_s: float = 0.025
    saccade_per_deg_s: float = 0.0024
    microsaccade_rate_hz: float = 1.5
    microsaccade_interval_cv: float = 0.5
    microsaccade_mean_deg: float = 0.35
    microsaccade_cv: float = 0.5
    microsaccade_max_deg: float = 1.0


@dataclass(frozen=True)
class Params:
    """Everything a character needs: share, transition, attention and eye parameters."""

    share: ShareParams = field(default_factory=ShareParams)
    transition: TransitionParams = field(default_factory=TransitionParams)
    attention: AttentionParams = field(default_factory=AttentionParams)
    eyes: EyeParams = field(default_factory=EyeParams)

    def replace(self, **changes) -> "Params":
        return dataclasses.replace(self, **changes)


def paper_params() -> Params:
    """The paper's values (sec. 3.1-3.2, Table 1, sec. 6) with literature timing defaults."""
    return Params()
