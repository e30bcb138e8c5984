"""Time series of a cohort: the JAX transition model, jit + vmap over trials, in chunks.

Each chunk is a whole number of subjects padded to one fixed number of trials,
so one compiled function serves the cohort. The model runs in float32 unless
JAX x64 is on; the noise is added in float64 per subject and the angles are
stored as float32 rounded to 0.0001 deg.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pandas as pd

from gazeshare.model import ShareParams, TransitionParams, transition_segment_np

from . import _seeding
from ._noise import CHANNELS, apply_noise, jitter_times

_KERNEL = None


def _kernel():
    global _KERNEL  # a compile cache, not state: same inputs, same outputs
    if _KERNEL is None:
        import jax
        import jax.numpy as jnp

        from gazeshare.model import transition_trajectories

        def one(times, yaw, pitch, onset, scale, share, tp):
            traj = transition_trajectories(times, yaw, pitch, (share, tp), onset_s=onset,
                                           importance=scale)
            return jnp.stack(traj, axis=-1)

        _KERNEL = jax.jit(jax.vmap(one))
    return _KERNEL


def subject_share(subjects, index) -> ShareParams:
    """ShareParams whose leaves are arrays over ``index`` (subject indices)."""
    alpha = subjects.alpha[index]
    base = ShareParams()  # the paper's model: its eye-range fields at the paper's point
    return ShareParams(
        yaw_breakpoints_deg=tuple(subjects.yaw_breakpoints_deg[index, k] for k in range(4)),
        pitch_breakpoints_deg=tuple(subjects.pitch_breakpoints_deg[index, k] for k in range(2)),
        alpha=alpha, beta=subjects.beta[index],
        **{k: np.full(np.shape(alpha), float(getattr(base, k))) for k in (
            "eye_start_gain", "head_gain", "eye_range_deg", "head_start_gain")})


def subject_transition(subjects, index) -> TransitionParams:
    """TransitionParams whose leaves are arrays over ``index`` (defaults where not drawn)."""
    n = np.shape(index)
    values = {}
    for f in dataclasses.fields(TransitionParams):
        if f.name in subjects.timing:
            values[f.name] = subjects.timing[f.name][index]
        else:
            values[f.name] = np.full(n, float(f.default))
    return TransitionParams(**values)


def settle_times(subjects, yaw, pitch, scale, eye_onset):
    """When each trial's last joint reaches its goal (s from target onset), (S, T)."""
    idx = np.arange(len(subjects))[:, None]
    seg = transition_segment_np(yaw, pitch, (subject_share(subjects, idx),
                                             subject_transition(subjects, idx)),
                                onset_s=eye_onset, importance=scale)
    return np.max(np.asarray(seg.start_s) + np.asarray(seg.duration_s), axis=-1)


def _as32(tree):
    import jax

    return jax.tree_util.tree_map(lambda x: np.asarray(x, dtype=np.float32), tree)


def simulate_recordings(entropy, subjects, noises, yaw, pitch, scale, eye_onset, noise, *,
                        rate_hz, n_samples, baseline_s, chunk_trials, progress=None):
    """The sample table (without subject/age/group/importance) and the settle times."""
    n_subj, n_trials = yaw.shape
    n_rows = n_subj * n_trials * n_samples
    time_s = np.empty(n_rows, dtype=np.float64)
    out = np.empty((len(CHANNELS), n_rows), dtype=np.float32)
    nominal = -baseline_s + np.arange(n_samples) / rate_hz
    per_chunk = min(max(1, int(chunk_trials) // n_trials), n_subj)
    width = per_chunk * n_trials
    kernel = _kernel()
    for a in range(0, n_subj, per_chunk):
        b = min(a + per_chunk, n_subj)
        times = np.empty((b - a, n_trials, n_samples))
        for i in range(a, b):
            rng = _seeding.stream(entropy, i, _seeding.JITTER)
            t = jitter_times(np.broadcast_to(nominal, (n_trials, n_samples)), noise, rate_hz, rng)
            times[i - a] = np.round(t, 6)
        m = (b - a) * n_trials
        pad = np.concatenate([np.arange(m), np.full(width - m, m - 1)])
        sidx = np.repeat(np.arange(a, b), n_trials)[pad]
        flat = (slice(a, b),)
        args = [times.reshape(m, n_samples)[pad], yaw[flat].ravel()[pad],
                pitch[flat].ravel()[pad], eye_onset[flat].ravel()[pad],
                scale[flat].ravel()[pad]]
        share = subject_share(subjects, sidx)
        tp = subject_transition(subjects, sidx)
        res = np.asarray(kernel(*_as32(args), _as32(share), _as32(tp)))[:m]
        res = res.reshape(b - a, n_trials, n_samples, len(CHANNELS))
        for i in range(a, b):
            rng = _seeding.stream(entropy, i, _seeding.SAMPLE_NOISE)
            measured = apply_noise(res[i - a], times[i - a], noises[i], noise, rng)
            lo = i * n_trials * n_samples
            hi = lo + n_trials * n_samples
            time_s[lo:hi] = times[i - a].ravel()
            out[:, lo:hi] = (np.round(measured.reshape(-1, len(CHANNELS)), 4) + 0.0).T
        if progress is not None:
            progress(b - a)
    settled = settle_times(subjects, yaw, pitch, scale, eye_onset)
    # the seven angle columns as one float32 block without a copy; the others go in front
    table = pd.DataFrame(out.T, columns=list(CHANNELS), copy=False)
    front = {
        "trial": np.tile(np.repeat(np.arange(n_trials, dtype=np.int64), n_samples), n_subj),
        "time_s": time_s,
        "target_yaw_deg": np.repeat(yaw.ravel(), n_samples),
        "target_pitch_deg": np.repeat(pitch.ravel(), n_samples),
    }
    for pos, (name, values) in enumerate(front.items()):
        table.insert(pos, name, values)
    return table, settled
