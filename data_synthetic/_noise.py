"""Measurement realism: noise, drift, offsets, blinks, dropouts, outliers, jitter.

Everything is defined in continuous time, per subject and trial, so the same
blinks, drift and marker swaps appear in every stream sampled from a trial (the
measurement table at its rate, the BVH at 120 Hz, gaze.csv at 200 Hz); only the
white noise is drawn per sample. Channels: the eye tracker measures ``eye_*``;
motion capture measures ``head_*``, ``torso_*`` and ``root_yaw_deg``.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np
import pandas as pd

from gazeshare.model import CHANNELS, channel_index

from . import _seeding

EYE = tuple(channel_index("eye_yaw_deg", "eye_pitch_deg"))
HEAD = tuple(channel_index("head_yaw_deg", "head_pitch_deg"))
TORSO = tuple(channel_index("torso_yaw_deg", "torso_pitch_deg"))
_IS_EYE = np.array([c.startswith("eye_") for c in CHANNELS])
_MAX_EVENTS = 4  # per trial and kind; Poisson counts are capped here (documented)

EVENT_KINDS = ("blink", "eye_dropout", "mocap_dropout", "spike", "swap")


@dataclass(frozen=True)
class NoiseModel:
    """Measurement noise; every default is documented in docs/synthetic-data.md.

    Standard deviations are degrees, rates events per second of recording,
    ``(low, high)`` pairs uniform ranges. :meth:`off` gives a noiseless model;
    :meth:`scaled` multiplies every standard deviation, amplitude and rate.
    """

    eye_sd_deg: float = 0.7
    mocap_sd_deg: float = 0.2
    eye_offset_sd_deg: float = 0.5
    mocap_offset_sd_deg: float = 0.3
    eye_drift_sd_deg: float = 0.4
    mocap_drift_sd_deg: float = 0.1
    drift_time_constant_s: float = 60.0
    blink_rate_hz: float = 0.25
    blink_duration_s: tuple = (0.08, 0.30)
    eye_dropout_rate_hz: float = 0.05
    eye_dropout_duration_s: tuple = (0.02, 0.20)
    mocap_dropout_rate_hz: float = 0.01
    mocap_dropout_duration_s: tuple = (0.02, 0.15)
    spike_rate_hz: float = 0.1
    spike_amplitude_deg: tuple = (3.0, 15.0)
    swap_rate_hz: float = 0.01
    swap_duration_s: tuple = (0.02, 0.10)
    swap_amplitude_deg: tuple = (10.0, 30.0)
    timestamp_jitter_s: float = 0.0005
    endpoint_eye_sd_deg: float = 0.5
    endpoint_mocap_sd_deg: float = 0.15
    endpoint_outlier_prob: float = 0.01
    endpoint_outlier_deg: tuple = (5.0, 15.0)
    endpoint_missing_prob: float = 0.01

    def __post_init__(self):
        for f in dataclasses.fields(self):
            v = getattr(self, f.name)
            vals = v if isinstance(v, tuple) else (v,)
            if not all(np.isfinite(x) and x >= 0 for x in vals):
                raise ValueError(f"noise.{f.name} must be finite and >= 0, got {v!r}")
            if isinstance(v, tuple) and (len(v) != 2 or v[0] > v[1]):
                raise ValueError(f"noise.{f.name} must be a (low, high) pair, got {v!r}")
        if self.drift_time_constant_s <= 0:
            raise ValueError("noise.drift_time_constant_s must be > 0")
        if self.endpoint_outlier_prob > 1 or self.endpoint_missing_prob > 1:
            raise ValueError("noise endpoint probabilities must be in [0, 1]")

    @classmethod
    def off(cls) -> "NoiseModel":
        """No noise at all: every sd, rate and probability 0 (durations and amplitudes kept,
        so ``dataclasses.replace(NoiseModel.off(), spike_rate_hz=1.0)`` gives real spikes)."""
        zero = {f.name: 0.0 for f in dataclasses.fields(cls)
                if f.name.endswith(("_sd_deg", "_rate_hz", "_prob", "_jitter_s"))}
        return cls(**zero)

    def scaled(self, factor: float) -> "NoiseModel":
        """Every standard deviation, amplitude, rate and probability times ``factor``."""
        factor = float(factor)
        if not (factor >= 0 and np.isfinite(factor)):
            raise ValueError(f"noise scale must be finite and >= 0, got {factor!r}")
        out = {}
        for f in dataclasses.fields(self):
            v = getattr(self, f.name)
            if f.name == "drift_time_constant_s" or f.name.endswith("_duration_s"):
                continue
            if f.name.endswith("_prob"):
                out[f.name] = min(1.0, v * factor)
            elif isinstance(v, tuple):
                out[f.name] = (v[0] * factor, v[1] * factor)
            else:
                out[f.name] = v * factor
        return dataclasses.replace(self, **out)

    @property
    def sample_sd_deg(self) -> np.ndarray:
        return np.where(_IS_EYE, self.eye_sd_deg, self.mocap_sd_deg)

    @property
    def endpoint_sd_deg(self) -> np.ndarray:
        return np.where(_IS_EYE, self.endpoint_eye_sd_deg, self.endpoint_mocap_sd_deg)


@dataclass(frozen=True)
class SubjectNoise:
    """One subject's continuous-time disturbances (trial-local times, seconds from onset)."""

    offsets_deg: np.ndarray  # (7,)
    drift_knots_deg: np.ndarray  # (n_trials + 1, 7): drift at each trial's window start
    window_start_s: float  # trial-local time of the window start (-baseline)
    trial_period_s: float
    blink: np.ndarray  # (n_trials, K, 2) start, end; NaN where absent
    eye_dropout: np.ndarray  # (n_trials, K, 2)
    mocap_dropout: np.ndarray  # (n_trials, K, 3) start, end, group (0 head, 1 torso)
    spike: np.ndarray  # (n_trials, K, 3) time, yaw amplitude, pitch amplitude
    swap: np.ndarray  # (n_trials, K, 5) start, end, group, yaw amplitude, pitch amplitude

    def drift_deg(self, t_local: np.ndarray) -> np.ndarray:
        """Drift at trial-local times ``(n_trials, n)`` -> ``(n_trials, n, 7)``."""
        frac = np.clip((t_local - self.window_start_s) / self.trial_period_s, 0.0, 1.0)
        k0 = self.drift_knots_deg[:-1][:, None, :]
        k1 = self.drift_knots_deg[1:][:, None, :]
        return k0 + (k1 - k0) * frac[..., None]


def _intervals(rng, n_trials, rate_hz, duration_range, t0, window_s, extra=0):
    lam = rate_hz * window_s
    count = np.minimum(rng.poisson(lam, size=n_trials), _MAX_EVENTS) if lam > 0 else \
        np.zeros(n_trials, dtype=int)
    start = t0 + rng.random((n_trials, _MAX_EVENTS)) * window_s
    dur = duration_range[0] + rng.random((n_trials, _MAX_EVENTS)) * (duration_range[1]
                                                                      - duration_range[0])
    more = rng.random((n_trials, _MAX_EVENTS, extra)) if extra else None
    present = np.arange(_MAX_EVENTS)[None, :] < count[:, None]
    # events end with their trial's window (a blink does not run into the next trial)
    # times in microseconds, as the tables write them (the events table is then exact)
    out = np.round(np.stack([start, np.minimum(start + dur, t0 + window_s)], axis=-1), 6)
    if extra:
        out = np.concatenate([out, more], axis=-1)
    out[~present] = np.nan
    return out


def draw_offsets_and_drift(entropy, n_subjects, n_trials, noise: NoiseModel, *,
                           duration_s: float):
    """Per-subject constant offsets (S, 7) and drift knots (S, n_trials + 1, 7), degrees.

    The drift is an Ornstein-Uhlenbeck process (stationary sd ``*_drift_sd_deg``, time
    constant ``drift_time_constant_s``) sampled at each trial's window start.
    """
    offsets = np.empty((n_subjects, 7))
    knots = np.empty((n_subjects, n_trials + 1, 7))
    phi = np.exp(-duration_s / noise.drift_time_constant_s)
    innov = np.sqrt(1.0 - phi * phi)
    block = max(1, 32768 // (n_trials + 1))  # subjects per block: about 2 MiB, in cache
    for first in range(0, n_subjects, block):
        last = min(first + block, n_subjects)
        for i in range(first, last):
            offsets[i] = _seeding.stream(entropy, i, _seeding.OFFSETS).standard_normal(7)
            knots[i] = _seeding.stream(entropy, i, _seeding.DRIFT).standard_normal(
                (n_trials + 1, 7))
        # AR(1) over time-major rows, vectorised over the block's subjects:
        # knot[k] = phi * knot[k - 1] + innov * eps[k]
        rows = knots[first:last].transpose(1, 0, 2).copy()
        for k in range(1, n_trials + 1):
            row = rows[k]
            row *= innov
            row += phi * rows[k - 1]
        knots[first:last] = rows.transpose(1, 0, 2)
    offsets *= np.where(_IS_EYE, noise.eye_offset_sd_deg, noise.mocap_offset_sd_deg)
    knots *= np.where(_IS_EYE, noise.eye_drift_sd_deg, noise.mocap_drift_sd_deg)
    return offsets, knots


def draw_subject_noise(entropy, subject_index, n_trials, noise: NoiseModel, offsets, knots, *,
                       baseline_s: float, duration_s: float) -> SubjectNoise:
    """One subject's events (deterministic in the seed and index) with its offsets and drift."""
    rng = _seeding.stream(entropy, subject_index, _seeding.EVENTS)
    t0 = -baseline_s
    blink = _intervals(rng, n_trials, noise.blink_rate_hz, noise.blink_duration_s, t0, duration_s)
    eye_do = _intervals(rng, n_trials, noise.eye_dropout_rate_hz, noise.eye_dropout_duration_s,
                        t0, duration_s)
    mocap_do = _intervals(rng, n_trials, noise.mocap_dropout_rate_hz,
                          noise.mocap_dropout_duration_s, t0, duration_s, extra=1)
    mocap_do[..., 2] = np.floor(mocap_do[..., 2] * 2)
    spike = _intervals(rng, n_trials, noise.spike_rate_hz, (0.0, 0.0), t0, duration_s, extra=2)
    spike = spike[..., [0, 2, 3]]
    lo, hi = noise.spike_amplitude_deg
    signs = np.where(rng.random(spike.shape[:2] + (2,)) < 0.5, -1.0, 1.0)
    spike[..., 1:] = np.round(signs * (lo + spike[..., 1:] * (hi - lo)), 4)
    swap = _intervals(rng, n_trials, noise.swap_rate_hz, noise.swap_duration_s, t0, duration_s,
                      extra=3)
    swap[..., 2] = np.floor(swap[..., 2] * 2)
    lo, hi = noise.swap_amplitude_deg
    signs = np.where(rng.random(swap.shape[:2] + (2,)) < 0.5, -1.0, 1.0)
    swap[..., 3:] = signs * (lo + swap[..., 3:] * (hi - lo))
    swap[..., 4] *= 0.3  # swaps mostly displace yaw (markers swap around the vertical axis)
    swap[..., 3:] = np.round(swap[..., 3:], 4)
    return SubjectNoise(offsets, knots, t0, duration_s, blink, eye_do, mocap_do, spike, swap)


def _in_intervals(t, iv):
    """``t`` (n_trials, n) inside any interval of ``iv`` (n_trials, K, >=2) -> bool (n_trials, n)."""
    s = iv[:, None, :, 0]
    e = iv[:, None, :, 1]
    return ((t[..., None] >= s) & (t[..., None] < e)).any(-1)  # NaN compares False


def _nearest_index(t, times):
    """Index of the sample nearest to each event time; -1 where the time is NaN."""
    n_trials, n = t.shape
    idx = np.empty(times.shape, dtype=np.int64)
    for k in range(times.shape[1]):  # K is small; each column is one vectorised search
        tk = times[:, k]
        j = np.empty(n_trials, dtype=np.int64)
        rows = np.arange(n_trials)
        # t is sorted per row: count samples before tk, then pick the nearer neighbour
        before = (t < tk[:, None]).sum(axis=1)
        lo = np.clip(before - 1, 0, n - 1)
        hi = np.clip(before, 0, n - 1)
        nearer_hi = np.abs(t[rows, hi] - tk) < np.abs(t[rows, lo] - tk)
        j[:] = np.where(nearer_hi, hi, lo)
        j[~np.isfinite(tk)] = -1
        idx[:, k] = j
    return idx


def apply_noise(angles: np.ndarray, t_local: np.ndarray, sn: SubjectNoise, noise: NoiseModel,
                rng: np.random.Generator, *, hold_gaps: bool = False) -> np.ndarray:
    """Measured angles from true ones: ``angles`` (n_trials, n, 7) at ``t_local`` (n_trials, n).

    Adds offsets, drift, white noise, eye spikes and marker swaps, then blanks
    blinks and dropouts with NaN (``hold_gaps``: repeat the last good sample
    instead, as a BVH exporter does).
    """
    out = angles.astype(np.float64, copy=True)
    out += sn.offsets_deg
    if noise.eye_drift_sd_deg or noise.mocap_drift_sd_deg:
        out += sn.drift_deg(t_local)
    sd = noise.sample_sd_deg
    if np.any(sd > 0):
        out += rng.standard_normal(out.shape) * sd
    rows = np.arange(out.shape[0])[:, None]
    if np.isfinite(sn.spike[..., 0]).any():
        idx = _nearest_index(t_local, sn.spike[..., 0])
        ok = idx >= 0
        r = np.broadcast_to(rows, idx.shape)[ok]
        out[r, idx[ok], 0] += sn.spike[..., 1][ok]
        out[r, idx[ok], 1] += sn.spike[..., 2][ok]
    for group, chans in ((0, HEAD), (1, TORSO)):
        iv = np.where((sn.swap[..., 2] == group)[..., None], sn.swap, np.nan)
        if np.isfinite(iv[..., 0]).any():
            for k in range(iv.shape[1]):
                m = _in_intervals(t_local, iv[:, k:k + 1])
                out[..., chans[0]] += m * np.nan_to_num(iv[:, k, 3])[:, None]
                out[..., chans[1]] += m * np.nan_to_num(iv[:, k, 4])[:, None]
    gaps = np.zeros(out.shape, dtype=bool)
    eye_gap = _in_intervals(t_local, sn.blink) | _in_intervals(t_local, sn.eye_dropout)
    gaps[..., EYE[0]] = gaps[..., EYE[1]] = eye_gap
    for group, chans in ((0, HEAD), (1, TORSO)):
        iv = np.where((sn.mocap_dropout[..., 2] == group)[..., None], sn.mocap_dropout, np.nan)
        m = _in_intervals(t_local, iv)
        gaps[..., chans[0]] |= m
        gaps[..., chans[1]] |= m
    if hold_gaps:
        return _hold(out, gaps)
    out[gaps] = np.nan
    return out


def _hold(values, gaps):
    """Repeat the last good sample over gaps (the first good one before any)."""
    out = values.copy()
    n_trials, n, c = out.shape
    flat = out.transpose(0, 2, 1).reshape(-1, n)
    g = gaps.transpose(0, 2, 1).reshape(-1, n)
    idx = np.where(~g, np.arange(n)[None, :], -1)
    np.maximum.accumulate(idx, axis=1, out=idx)
    first = np.argmax(~g, axis=1)
    idx = np.where(idx < 0, first[:, None], idx)
    held = np.take_along_axis(flat, idx, axis=1)
    return held.reshape(n_trials, c, n).transpose(0, 2, 1)


def jitter_times(t_nominal: np.ndarray, noise: NoiseModel, rate_hz: float,
                 rng: np.random.Generator) -> np.ndarray:
    """Sampling times with Gaussian jitter, clipped to +-0.4 sample so they stay increasing."""
    if noise.timestamp_jitter_s <= 0:
        return t_nominal
    lim = 0.4 / rate_hz
    return t_nominal + np.clip(rng.standard_normal(t_nominal.shape) * noise.timestamp_jitter_s,
                               -lim, lim)


def endpoint_noise(entropy, settled: np.ndarray, offsets, knots, noise: NoiseModel):
    """Measured settled angles (S, T, 7): offset, drift at trial end, noise, outliers, gaps."""
    n_subj, n_trials, _ = settled.shape
    out = np.empty(settled.shape)
    u = np.empty((n_subj, n_trials, 4))
    chan = np.empty((n_subj, n_trials), dtype=np.int64)
    block = max(1, 32768 // n_trials)  # subjects per block: the noise stays in cache
    for first in range(0, n_subj, block):
        last = min(first + block, n_subj)
        z = np.empty((last - first, n_trials, 7))
        for i in range(first, last):
            rng = _seeding.stream(entropy, i, _seeding.ENDPOINT_NOISE)
            z[i - first] = rng.standard_normal((n_trials, 7))
            u[i] = rng.random((n_trials, 4))
            chan[i] = rng.integers(0, 7, size=n_trials)
        # settled + offsets + drift + z * sd, summed in that order
        part = out[first:last]
        np.add(settled[first:last], offsets[first:last, None, :], out=part)
        part += knots[first:last, 1:]
        z *= noise.endpoint_sd_deg
        part += z
    lo, hi = noise.endpoint_outlier_deg
    amp = np.where(u[..., 1] < 0.5, -1.0, 1.0) * (lo + u[..., 2] * (hi - lo))
    bad = u[..., 0] < noise.endpoint_outlier_prob
    si, ti = np.nonzero(bad)
    out[si, ti, chan[bad]] += amp[bad]
    missing = u[..., 3] < noise.endpoint_missing_prob
    out[missing, EYE[0]] = np.nan
    out[missing, EYE[1]] = np.nan
    return out


def events_table(ids, noises) -> pd.DataFrame:
    """All subjects' events as rows: kind, channel, start/end (trial-local s), amplitudes."""
    cols = {c: [] for c in EVENT_COLUMNS}
    group = np.array(["head", "torso"], dtype=object)
    for sid, sn in zip(ids, noises):
        kinds = (("blink", sn.blink, None, None, None),
                 ("eye_dropout", sn.eye_dropout, None, None, None),
                 ("mocap_dropout", sn.mocap_dropout, sn.mocap_dropout[..., 2], None, None),
                 ("spike", sn.spike, None, sn.spike[..., 1], sn.spike[..., 2]),
                 ("swap", sn.swap, sn.swap[..., 2], sn.swap[..., 3], sn.swap[..., 4]))
        for kind, arr, chan, yaw, pitch in kinds:
            trial, k = np.nonzero(np.isfinite(arr[..., 0]))
            if trial.size == 0:
                continue
            n = trial.size
            cols["subject"].append(np.full(n, sid, dtype=object))
            cols["trial"].append(trial.astype(np.int64))
            cols["kind"].append(np.full(n, kind, dtype=object))
            cols["channel"].append(np.full(n, "eye", dtype=object) if chan is None
                                   else group[chan[trial, k].astype(int)])
            cols["start_s"].append(arr[trial, k, 0])
            cols["end_s"].append(arr[trial, k, 0] if kind == "spike" else arr[trial, k, 1])
            cols["yaw_deg"].append(np.zeros(n) if yaw is None else yaw[trial, k])
            cols["pitch_deg"].append(np.zeros(n) if pitch is None else pitch[trial, k])
    if not cols["subject"]:
        return pd.DataFrame({c: pd.Series(dtype=t) for c, t in EVENT_COLUMNS.items()})
    df = pd.DataFrame({c: np.concatenate(v) for c, v in cols.items()})
    order = np.lexsort((df["start_s"].to_numpy(), df["trial"].to_numpy(),
                        pd.Categorical(df["subject"], categories=list(ids)).codes))
    return df.iloc[order].reset_index(drop=True)


EVENT_COLUMNS = {"subject": object, "trial": np.int64, "kind": object, "channel": object,
                 "start_s": float, "end_s": float, "yaw_deg": float, "pitch_deg": float}
