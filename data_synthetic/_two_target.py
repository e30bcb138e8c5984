"""Two-target cohorts: alternating gaze shifts between targets at +-A/2, one block per A,
drawn from the eye-range share model (or the paper's) with the start carried over.

Real labs run head-free gaze shifts this way: every shift starts where the previous one
ended, so the eye starts eccentric, and the start is part of the trial. Per subject and
block (amplitude ``A``) the person first looks from centre to ``-A/2``, then alternates
``+A/2``, ``-A/2``, ... Before each shift the fixation wanders: the eye moves by a
``start_jitter_deg`` spread within the head while the head makes up for it (the gaze
stays), and the gaze lands ``fixation_sd_deg`` off the previous target. The shift's
changes are the subject's share model (:func:`gazeshare.model.share_angles`) of its
amplitude from that start; the pose carries them to the next shift. Each channel is
measured with its own Gaussian noise plus rare outliers. Where the torso is not measured
the subject sits and the trunk does not turn (``trunk_turns`` says otherwise): the head
takes all the eye leaves.

The endpoint table has the measurement-table columns (docs/conventions.md) of a lab's
importer output: ``subject``, ``block`` (``A<amplitude>``), ``trial`` (unique within the
subject), ``target_yaw_deg`` (the shift), ``target_pitch_deg`` (0), the eye and head
changes (``torso=False``: the head in the world, no torso column, as an eye tracker with
a head tracker records it; ``torso=True``: head on torso and torso), and the starts
``eye_start_yaw_deg``, ``eye_start_pitch_deg``, ``head_start_yaw_deg`` (NaN without a
torso: the head is measured in the world).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np
import pandas as pd

from gazeshare.model import (Params, ShareAngles, ShareParams, TransitionParams, paper_params,
                             share_angles, transition_trajectories_np)

from . import _seeding
from ._population import TIMING_FIELDS, Population

_TWO_TARGET = 9  # the seeding streams of this design (independent of the others)
_COURSES = 10  # its time courses: the timing draw, the onsets, the samples' noise
_ONSET_SD_S = 0.03  # the eye onset's spread from trial to trial around the subject's T_0


@dataclass(frozen=True)
class TwoTargetDesign:
    """The protocol: amplitudes (one block each), trials per block, what is measured, noise."""

    amplitudes_deg: tuple = (20.0, 40.0, 60.0, 90.0, 120.0, 150.0)
    trials_per_block: int = 40
    torso: bool = False
    # None: the trunk turns where the torso is measured and stays still where it is not
    # (a seated lab with an eye tracker and a head tracker); True: it turns either way
    trunk_turns: bool | None = None
    start_jitter_deg: float = 6.0
    fixation_sd_deg: float = 2.0
    noise_deg: tuple = (1.0, 1.0, 1.5)  # eye, head, torso
    outlier_rate: float = 0.02
    outlier_deg: float = 12.0
    # time courses (``sample_two_target(recordings=True)``): samples per second, the span
    # of each trial around its target onset, and each sample's white noise (eye, head,
    # torso; the eye tracker's noisier than the head tracker's)
    rate_hz: float = 200.0
    trial_span_s: tuple = (-0.25, 1.75)
    sample_noise_deg: tuple = (0.5, 0.3, 0.3)

    def __post_init__(self):
        if not self.amplitudes_deg or not all(0 < a <= 170 for a in self.amplitudes_deg):
            raise ValueError("amplitudes_deg must be amplitudes in (0, 170] deg")
        if self.trials_per_block < 2:
            raise ValueError("trials_per_block must be >= 2")
        lo, hi = self.trial_span_s
        if not (self.rate_hz > 0 and lo < 0 < hi):
            raise ValueError("rate_hz must be positive and trial_span_s (before, after) must "
                             "hold the target onset")


@dataclass(frozen=True)
class EyeRangePopulation:
    """Uniform ranges the subjects' share parameters are drawn from. ``model="paper"``:
    the eye-range parameters stay at the paper's point (eq. 3-8). b4 lies beyond every
    amplitude, so no shift turns the root (a seated subject)."""

    model: str = "eye_range"
    b1_deg: tuple = (6.0, 14.0)
    b2_gap_deg: tuple = (15.0, 35.0)
    b3_gap_deg: tuple = (10.0, 30.0)
    b4_deg: tuple = (165.0, 178.0)
    alpha: tuple = (0.9, 1.0)
    beta: tuple = (0.85, 1.0)
    eye_start_gain: tuple = (0.3, 0.9)
    head_gain: tuple = (0.6, 0.85)
    eye_range_deg: tuple = (35.0, 50.0)
    head_start_gain: tuple = (0.0, 0.5)


@dataclass(frozen=True)
class TwoTargetCohort:
    """``endpoints``: the table; ``truth``: subject -> Params (``share.model`` says which);
    ``recordings``: the trials' time courses (``sample_two_target(recordings=True)``)."""

    endpoints: pd.DataFrame
    truth: dict
    design: TwoTargetDesign
    population: EyeRangePopulation
    recordings: pd.DataFrame | None = None


def _draw_share(rng, pop: EyeRangePopulation, torso: bool, trunk_turns: bool) -> ShareParams:
    u = lambda r: float(rng.uniform(*r))  # noqa: E731
    b1 = u(pop.b1_deg)
    b2 = b1 + u(pop.b2_gap_deg)
    b3 = b2 + u(pop.b3_gap_deg)
    b4 = max(u(pop.b4_deg), b3 + 5.0)
    alpha, beta = u(pop.alpha), u(pop.beta)
    if not trunk_turns:  # the head takes all the eye leaves (b3 beyond every shift)
        b3, beta = b4 - 1.0, 1.0
    share = ShareParams((b1, b2, b3, b4), (10.0, 20.0), alpha, beta)
    extra = (u(pop.eye_start_gain), u(pop.head_gain), u(pop.eye_range_deg),
             u(pop.head_start_gain) if torso else 0.0)
    if pop.model == "paper":
        return share
    return dataclasses.replace(share, model="eye_range", eye_start_gain=extra[0],
                               head_gain=extra[1], eye_range_deg=extra[2],
                               head_start_gain=extra[3])


def _simulate(rng, share: ShareParams, design: TwoTargetDesign, subject: str) -> tuple:
    """The endpoint rows, and each trial's start pose in the world (eye-in-head,
    head-on-torso, torso yaw) and shift (``(n, 4)``) for its time course."""
    rows, poses = [], []
    trial = 0
    n_e, n_h, n_t = design.noise_deg
    for amp in design.amplitudes_deg:
        eye = head = torso = 0.0
        target = 0.0
        for k in range(design.trials_per_block):
            nxt = -amp / 2 if k % 2 == 0 else amp / 2
            j = rng.normal(0.0, design.start_jitter_deg)
            eye, head = eye + j, head - j  # the head makes up for the eye: the gaze stays
            eye += rng.normal(0.0, design.fixation_sd_deg) if k else 0.0
            gaze = eye + head + torso
            shift = nxt - gaze if k else nxt - target
            a = share_angles(shift, 0.0, share, eye_start_yaw_deg=eye,
                             head_start_yaw_deg=head)
            d_eye, d_head, d_torso = (float(a.eye_yaw_deg), float(a.head_yaw_deg),
                                      float(a.torso_yaw_deg) + float(a.root_yaw_deg))
            noise = rng.normal(0.0, 1.0, 3) * np.array([n_e, n_h, n_t])
            spikes = rng.random(3) < design.outlier_rate
            noise += spikes * rng.normal(0.0, design.outlier_deg, 3)
            row = {"subject": subject, "block": f"A{amp:g}", "trial": trial,
                   "target_yaw_deg": round(shift, 4), "target_pitch_deg": 0.0,
                   "eye_yaw_deg": round(d_eye + noise[0], 4),
                   "eye_start_yaw_deg": round(eye, 4), "eye_start_pitch_deg": 0.0}
            if design.torso:
                row.update(head_yaw_deg=round(d_head + noise[1], 4),
                           torso_yaw_deg=round(d_torso + noise[2], 4),
                           head_start_yaw_deg=round(head, 4))
            else:
                row.update(head_yaw_deg=round(d_head + d_torso + noise[1], 4),
                           head_start_yaw_deg=np.nan)
            rows.append(row)
            poses.append((eye, head, torso, shift))
            eye, head, torso = eye + d_eye, head + d_head, torso + d_torso
            target = nxt
            trial += 1
    return rows, np.array(poses)


def _draw_timing(rng, population: Population) -> TransitionParams:
    """A subject's timing, each field log-normal around the synthetic population's mean
    with its coefficient of variation (:class:`Population`, adults: no age scaling)."""
    values = {}
    for name in TIMING_FIELDS:
        mean, cv = getattr(population, name)
        sigma = np.sqrt(np.log1p(cv * cv))
        values[name] = round(float(mean * np.exp(sigma * rng.standard_normal()
                                                 - 0.5 * sigma * sigma)), 6)
    return TransitionParams(**values)


def _time_courses(rng, params: Params, poses: np.ndarray, rows: list,
                  design: TwoTargetDesign) -> pd.DataFrame:
    """Every trial's samples: the transition model (:func:`transition_trajectories_np`)
    from the trial's start pose toward its target, the eye onset drawn around the
    subject's T_0, each channel's change from the start measured with white noise. The
    columns are the endpoint table's, with ``time_s`` (0: the target's onset)."""
    eye0, head0, torso0, shift = (poses[:, k, None] for k in range(4))
    zero = np.zeros_like(eye0)
    start = ShareAngles(eye0, zero, head0, zero, torso0, zero, zero)
    lo, hi = design.trial_span_s
    times = np.arange(round(lo * design.rate_hz), round(hi * design.rate_hz)) / design.rate_hz
    onset = np.maximum(rng.normal(float(params.transition.t0_s), _ONSET_SD_S,
                                  (len(poses), 1)), 0.05)
    # the paper's model as the endpoints read it: eq. 3-8 of the shift, added to the start
    # (the eye-range model at its paper point), not of the target's direction from rest
    params = params.replace(share=dataclasses.replace(params.share, model="eye_range"))
    traj = transition_trajectories_np(times[None, :], eye0 + head0 + torso0 + shift, zero,
                                      params, start=start, onset_s=onset)
    d_eye = traj.eye_yaw_deg - eye0
    d_head = traj.head_yaw_deg - head0
    d_torso = traj.torso_yaw_deg + traj.root_yaw_deg - torso0
    n_e, n_h, n_t = design.sample_noise_deg
    noise = lambda sd: sd * rng.standard_normal(d_eye.shape)  # noqa: E731
    meta = pd.DataFrame(rows).drop(columns=[c for c in ("eye_yaw_deg", "head_yaw_deg",
                                                         "torso_yaw_deg") if c in rows[0]])
    out = meta.loc[np.repeat(np.arange(len(rows)), times.size)].reset_index(drop=True)
    out.insert(3, "time_s", np.tile(times, len(rows)))
    chans = {"eye_yaw_deg": d_eye + noise(n_e)}
    if design.torso:
        chans.update(head_yaw_deg=d_head + noise(n_h), torso_yaw_deg=d_torso + noise(n_t))
    else:
        chans.update(head_yaw_deg=d_head + d_torso + noise(n_h))
    for pos, (name, v) in enumerate(chans.items()):
        out.insert(6 + pos, name, np.round(v.ravel(), 4))
    return out


def sample_two_target(seed: int, n_subjects: int, design: TwoTargetDesign | None = None,
                      population: EyeRangePopulation | None = None, *,
                      recordings: bool = False) -> TwoTargetCohort:
    """Draw ``n_subjects`` subjects from ``population`` and run ``design`` on each.

    ``recordings``: also each trial's time course at ``design.rate_hz`` (the recording
    table), with each subject's timing drawn around the synthetic population's (the truth
    holds it); without, the truth's timing is the literature's defaults. The endpoint
    table is the same either way. Subject ``i`` depends only on ``seed`` and ``i``
    (independent streams)."""
    design = design or TwoTargetDesign()
    population = population or EyeRangePopulation()
    entropy = _seeding.seed_entropy(seed)
    rows, truth, courses = [], {}, []
    for i in range(int(n_subjects)):
        rng = _seeding.stream(entropy, i, _TWO_TARGET)
        sid = f"t{i + 1:03d}"
        turns = design.torso if design.trunk_turns is None else design.trunk_turns
        share = _draw_share(rng, population, design.torso, turns)
        params = paper_params().replace(share=share)
        mine, poses = _simulate(rng, share, design, sid)
        if recordings:
            timed = _seeding.stream(entropy, i, _COURSES)
            params = params.replace(transition=_draw_timing(timed, Population()))
            courses.append(_time_courses(timed, params, poses, mine, design))
        truth[sid] = params
        rows += mine
    table = pd.DataFrame(rows)
    rec = pd.concat(courses, ignore_index=True) if courses else None
    return TwoTargetCohort(table, truth, design, population, rec)


def truth_vector(params: Params) -> np.ndarray:
    """(12,) the share parameters in the eye-range model's order (the fit's ``theta``)."""
    s = params.share
    return np.array([*s.yaw_breakpoints_deg, *s.pitch_breakpoints_deg, s.alpha, s.beta,
                     s.eye_start_gain, s.head_gain, s.eye_range_deg, s.head_start_gain],
                    dtype=float)
