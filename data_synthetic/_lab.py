"""Lab formats: BVH (torso + head, motion capture) and a Pupil-Labs-Neon-style gaze.csv (eyes).

One continuous session per subject: trial after trial, each ``duration_s``
long; session time 0 is the start of trial 0's window, trial ``k``'s target
appears at ``k * duration_s + baseline_s``. Between trials the subject is back
at rest at once (no return movement is simulated). The two devices have their
own clocks and rates (see :class:`~gazeshare.data_synthetic._cohort.LabFormats`);
``clocks.json`` gives the known offset between them.

BVH joint mapping (Y up, the character faces +Z, +X is its left; ZXY channels,
intrinsic, so a joint's rotation is ``Rz Rx Ry``):

- Hips: position (0, 100, 0) cm, ``Yrotation = root_yaw_deg``
- Spine: ``Yrotation = torso_yaw_deg``; Chest: ``Xrotation = -torso_pitch_deg``
- Neck: ``Yrotation = head_yaw_deg``; Head: ``Xrotation = -head_pitch_deg``

so the chest in the pelvis frame is ``Ry(torso_yaw) Rx(-torso_pitch)`` and the
head in the chest frame ``Ry(head_yaw) Rx(-head_pitch)``: for either, the forward
vector ``f = R (0, 0, 1)`` gives ``yaw = atan2(f_x, f_z)`` and ``pitch = asin(f_y)``
exactly. Pupil azimuth is positive to the RIGHT, ours yaw positive left:
``azimuth [deg] = -eye_yaw_deg``, ``elevation [deg] = eye_pitch_deg``.
"""

from __future__ import annotations

import uuid
from dataclasses import dataclass

import numpy as np
import pandas as pd

from gazeshare.model import transition_trajectories_np
from gazeshare.model import BvhJoint, BvhSkeleton

from . import _seeding
from ._noise import CHANNELS, _in_intervals, apply_noise

ROT = ("Zrotation", "Xrotation", "Yrotation")
HIPS_HEIGHT_CM = 100.0
SKELETON = BvhSkeleton((
    BvhJoint("Hips", (0.0, 0.0, 0.0), None,
             ("Xposition", "Yposition", "Zposition", *ROT)),
    BvhJoint("Spine", (0.0, 10.0, 0.0), "Hips", ROT),
    BvhJoint("Chest", (0.0, 15.0, 0.0), "Spine", ROT),
    BvhJoint("Neck", (0.0, 25.0, 0.0), "Chest", ROT),
    BvhJoint("Head", (0.0, 10.0, 0.0), "Neck", ROT, end_site=(0.0, 15.0, 0.0)),
))
"""The synthetic mocap skeleton: Hips > Spine > Chest > Neck > Head (centimetres)."""

GAZE_COLUMNS = ("section id", "recording id", "timestamp [ns]", "gaze x [px]", "gaze y [px]",
                "worn", "fixation id", "blink id", "azimuth [deg]", "elevation [deg]")
BLINK_COLUMNS = ("section id", "recording id", "blink id", "start timestamp [ns]",
                 "end timestamp [ns]", "duration [ms]")


@dataclass(frozen=True)
class LabRecording:
    """One subject's lab files in memory.

    ``bvh_frames``: (n_frames, 15) in :data:`SKELETON` channel order;
    ``mocap``: the measured head/torso/root angles per BVH frame with session and
    trial time; ``eye``: the measured eye angles per gaze sample; ``gaze`` and
    ``blinks``: the gaze.csv / blinks.csv tables; ``trials``: per trial, its onset
    on the session clock, in BVH frames and in gaze nanoseconds; ``clocks``: the
    sidecar JSON.
    """

    bvh_frames: np.ndarray
    bvh_frame_time_s: float
    mocap: pd.DataFrame
    eye: pd.DataFrame
    gaze: pd.DataFrame
    blinks: pd.DataFrame
    trials: pd.DataFrame
    clocks: dict


def _session_eval(session_s, params, sn, noise, rng, yaw, pitch, scale, onset, *,
                  duration_s, baseline_s, hold_gaps):
    """Measured angles at session times (sorted) -> (trial, local t, measured (n, 7), in blink)."""
    n_trials = len(yaw)
    k = np.clip(np.floor(session_s / duration_s).astype(np.int64), 0, n_trials - 1)
    local = session_s - k * duration_s - baseline_s
    traj = transition_trajectories_np(local, yaw[k], pitch[k], params, onset_s=onset[k],
                                      importance=scale[k])
    angles = np.stack(traj, axis=-1)
    # group samples per trial (padded), so the trial-local noise events apply
    first = np.searchsorted(k, np.arange(n_trials))
    pos = np.arange(len(k)) - first[k]
    n_max = int(pos.max()) + 1
    t_pad = 1e6 + np.broadcast_to(np.arange(n_max, dtype=float), (n_trials, n_max)).copy()
    a_pad = np.zeros((n_trials, n_max, len(CHANNELS)))
    t_pad[k, pos] = local
    a_pad[k, pos] = angles
    measured = apply_noise(a_pad, t_pad, sn, noise, rng, hold_gaps=hold_gaps)[k, pos]
    blink = _in_intervals(t_pad, sn.blink)[k, pos]
    return k, local, measured, blink


def _uuid(rng) -> str:
    return str(uuid.UUID(bytes=rng.bytes(16), version=4))


def simulate_lab(entropy, index, subject, params, sn, noise, lab, yaw, pitch, scale, onset, *,
                 duration_s, baseline_s) -> LabRecording:
    n_trials = len(yaw)
    end_s = n_trials * duration_s
    rng = _seeding.stream(entropy, index, _seeding.LAB)
    section_id, recording_id = _uuid(rng), _uuid(rng)
    epoch_ns = int(lab.gaze_epoch_ns + round(index * lab.gaze_epoch_step_s * 1e9))

    # motion capture: regular frames on its own clock
    n_frames = int(np.floor((end_s - lab.bvh_start_s) * lab.bvh_rate_hz))
    frame_s = lab.bvh_start_s + np.arange(n_frames) / lab.bvh_rate_hz
    k, local, m, _ = _session_eval(frame_s, params, sn, noise, rng, yaw, pitch, scale, onset,
                                   duration_s=duration_s, baseline_s=baseline_s, hold_gaps=True)
    m = np.round(m, 4) + 0.0
    head_yaw, head_pitch, torso_yaw, torso_pitch, root_yaw = (m[:, c] for c in range(2, 7))
    zeros = np.zeros(n_frames)
    frames = np.stack([zeros, zeros + HIPS_HEIGHT_CM, zeros, zeros, zeros, root_yaw,
                       zeros, zeros, torso_yaw,
                       zeros, -torso_pitch + 0.0, zeros,
                       zeros, zeros, head_yaw,
                       zeros, -head_pitch + 0.0, zeros], axis=1)
    mocap = pd.DataFrame({"frame": np.arange(n_frames), "session_s": np.round(frame_s, 9) + 0.0,
                          "trial": k, "time_s": np.round(local, 9) + 0.0,
                          **{c: m[:, j] for j, c in enumerate(CHANNELS)
                             if not c.startswith("eye_")}})

    # eye tracker: jittered timestamps on another clock
    n_gaze = int(np.floor((end_s - lab.gaze_start_s) * lab.gaze_rate_hz))
    jit = np.clip(rng.standard_normal(n_gaze) * lab.gaze_jitter_s, -0.4 / lab.gaze_rate_hz,
                  0.4 / lab.gaze_rate_hz)
    ts_ns = epoch_ns + np.round((lab.gaze_start_s + np.arange(n_gaze) / lab.gaze_rate_hz
                                 + jit) * 1e9).astype(np.int64)
    gaze_s = (ts_ns - epoch_ns) / 1e9
    k, local, m, blink = _session_eval(gaze_s, params, sn, noise, rng, yaw, pitch, scale,
                                       onset, duration_s=duration_s, baseline_s=baseline_s,
                                       hold_gaps=False)
    eye_yaw = np.round(m[:, 0], 4) + 0.0
    eye_pitch = np.round(m[:, 1], 4) + 0.0
    eye = pd.DataFrame({"timestamp_ns": ts_ns, "session_s": gaze_s, "trial": k,
                        "time_s": np.round(local, 9) + 0.0, "eye_yaw_deg": eye_yaw,
                        "eye_pitch_deg": eye_pitch, "blink": blink})

    # blink ids: blinks numbered in session order; a sample inside blink j carries id j
    bl_trial, bl_k = np.nonzero(np.isfinite(sn.blink[..., 0]))
    bl_start = bl_trial * duration_s + baseline_s + sn.blink[bl_trial, bl_k, 0]
    bl_end = bl_trial * duration_s + baseline_s + sn.blink[bl_trial, bl_k, 1]
    order = np.argsort(bl_start, kind="stable")
    bl_start, bl_end = bl_start[order], bl_end[order]
    blink_id = np.full(n_gaze, -1, dtype=np.int64)
    for j, (s0, s1) in enumerate(zip(bl_start, bl_end)):
        blink_id[(gaze_s >= s0) & (gaze_s < s1)] = j + 1
    az = -eye_yaw + 0.0
    w, h = lab.camera_size_px
    f = lab.camera_focal_px
    with np.errstate(invalid="ignore"):
        az_r, el_r = np.radians(az), np.radians(eye_pitch)
        gx = np.round(w / 2 + f * np.tan(az_r), 3) + 0.0
        gy = np.round(h / 2 - f * np.tan(el_r) / np.cos(az_r), 3) + 0.0
    gaze = pd.DataFrame({
        "section id": section_id, "recording id": recording_id, "timestamp [ns]": ts_ns,
        "gaze x [px]": gx, "gaze y [px]": gy, "worn": np.ones(n_gaze, dtype=np.int64),
        "fixation id": pd.array([pd.NA] * n_gaze, dtype="Int64"),
        "blink id": pd.Series(blink_id, dtype="Int64").mask(blink_id <= 0),
        "azimuth [deg]": az, "elevation [deg]": eye_pitch})
    start_ns = epoch_ns + np.round(bl_start * 1e9).astype(np.int64)
    end_ns = epoch_ns + np.round(bl_end * 1e9).astype(np.int64)
    blinks = pd.DataFrame({
        "section id": section_id, "recording id": recording_id,
        "blink id": np.arange(1, len(bl_start) + 1, dtype=np.int64),
        "start timestamp [ns]": start_ns, "end timestamp [ns]": end_ns,
        "duration [ms]": np.round((end_ns - start_ns) / 1e6).astype(np.int64)})

    onset_session = np.arange(n_trials) * duration_s + baseline_s
    trials = pd.DataFrame({
        "trial": np.arange(n_trials, dtype=np.int64),
        "onset_session_s": np.round(onset_session, 9) + 0.0,
        "onset_bvh_frame": np.round((onset_session - lab.bvh_start_s) * lab.bvh_rate_hz, 6),
        "onset_gaze_timestamp_ns": epoch_ns + np.round(onset_session * 1e9).astype(np.int64),
        "target_yaw_deg": yaw, "target_pitch_deg": pitch})
    clocks = {
        "format": "gazeshare.synthetic_lab_clocks", "schema_version": 1, "subject": subject,
        "session": {"trial_period_s": duration_s, "baseline_s": baseline_s,
                    "n_trials": n_trials,
                    "trial_onset_session_s": "trial * trial_period_s + baseline_s"},
        "bvh": {"file": "mocap.bvh", "rate_hz": lab.bvh_rate_hz,
                "frame0_session_s": lab.bvh_start_s, "frames": n_frames},
        "gaze": {"file": "gaze.csv", "rate_hz": lab.gaze_rate_hz,
                 "timestamp_ns_at_session_zero": epoch_ns,
                 "first_sample_session_s": lab.gaze_start_s, "jitter_s": lab.gaze_jitter_s,
                 "samples": n_gaze, "azimuth_sign": "positive to the right (= -eye_yaw_deg)",
                 "camera_size_px": list(lab.camera_size_px),
                 "camera_focal_px": lab.camera_focal_px},
        "gaze_timestamp_ns_at_bvh_frame0": epoch_ns + int(round(lab.bvh_start_s * 1e9)),
    }
    return LabRecording(frames, 1.0 / lab.bvh_rate_hz, mocap, eye, gaze, blinks, trials, clocks)
