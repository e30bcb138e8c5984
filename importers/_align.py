"""Clock alignment: put the streams of one recording on one time base.

Each stream keeps its own clock. ``offsets_s`` (per stream name) is added to
that stream's timestamps first; then every stream is linearly resampled onto a
common grid at ``rate_hz`` (default: the fastest stream's rate) over the span
all streams cover. A resampled sample is lost (NaN) when the source samples on
either side are more than ``max_gap_s`` apart (default: three sample intervals
of that stream), so blinks and dropouts are never bridged by interpolation.

Residual misalignment: when a recording has eye-in-head and head streams, the
vestibulo-ocular reflex makes eye velocity the negative of head velocity while
the gaze holds still, so the two streams share a signal. The lag that
maximises the correlation of ``-eye velocity`` and ``head velocity`` over the
non-saccadic samples (eye speed below ``saccade_speed_deg_s``, head moving) is
reported as ``residual_lag_s``: the offset to ADD to the head stream's
timestamps to align it (it includes the reflex's own latency, under 10 ms). It is
estimated only between streams stamped by different clocks (``Stream.clock``):
with a single clock (BVH, Salient360's eye and head on the eye clock) it is zero
by construction, and a lag between head and eye there is the person's own
(head-after-eye latency, reported by the segmentation, never an offset); with no
shared signal it is reported as unknown (NaN), as it is when the peak
correlation stays below 0.3.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pandas as pd

from gazeshare.errors import InputError

from ._common import ANGLE_COLUMNS, AUX_COLUMNS, Recording


@dataclasses.dataclass(frozen=True)
class Alignment:
    """How the streams were put on one time base, and what is left of the misalignment."""

    rate_hz: float
    start_s: float
    offsets_s: dict
    stream_rates_hz: dict
    residual_lag_s: float
    residual_correlation: float
    residual_method: str

    def as_dict(self) -> dict:
        return dataclasses.asdict(self)


def resample(time_s, values, grid_s, *, max_gap_s) -> np.ndarray:
    """Linear resampling of one series onto ``grid_s``; NaN across gaps and outside."""
    t = np.asarray(time_s, dtype=float)
    v = np.asarray(values, dtype=float)
    ok = np.isfinite(v) & np.isfinite(t)
    out = np.full(len(grid_s), np.nan)
    if ok.sum() < 2:
        return out
    t, v = t[ok], v[ok]
    out = np.interp(grid_s, t, v, left=np.nan, right=np.nan)
    i = np.clip(np.searchsorted(t, grid_s), 1, len(t) - 1)
    gap = (t[i] - t[i - 1]) > max_gap_s
    exact = np.isclose(
        t[np.clip(np.searchsorted(t, grid_s), 0, len(t) - 1)], grid_s, rtol=0, atol=1e-9
    )
    out[gap & ~exact] = np.nan
    return out


def _fill_short(x, max_n):
    """Linear fill of NaN runs up to ``max_n`` samples (for velocities only)."""
    x = np.asarray(x, dtype=float)
    ok = np.isfinite(x)
    if ok.all() or ok.sum() < 2:
        return x
    idx = np.arange(len(x))
    filled = np.interp(idx, idx[ok], x[ok])
    # run lengths of NaN
    bad = ~ok
    starts = np.flatnonzero(bad & ~np.r_[False, bad[:-1]])
    ends = np.flatnonzero(bad & ~np.r_[bad[1:], False])
    out = x.copy()
    for s, e in zip(starts, ends):
        if e - s + 1 <= max_n and s > 0 and e < len(x) - 1:
            out[s : e + 1] = filled[s : e + 1]
    return out


def smooth(x, n):
    """Centred moving average over ``n`` samples (NaN propagates)."""
    if n <= 1:
        return np.asarray(x, dtype=float)
    k = np.ones(n) / n
    return np.convolve(np.asarray(x, dtype=float), k, mode="same")


def estimate_lag_s(a, b, rate_hz, *, max_lag_s=0.3, mask=None):
    """The shift ``d`` (seconds) maximising corr(a(t), b(t - d)) over ``mask``.

    Positive ``d``: ``b`` must be delayed (its timestamps increased) by ``d`` to
    line up with ``a``. Returns ``(d, peak correlation)``; NaN when too few samples.
    Sub-sample precision by a parabola through the peak.
    """
    a = np.asarray(a, dtype=float)
    b = np.asarray(b, dtype=float)
    m = (
        np.isfinite(a) & np.isfinite(b)
        if mask is None
        else (mask & np.isfinite(a) & np.isfinite(b))
    )
    n_lag = int(round(max_lag_s * rate_hz))
    lags = np.arange(-n_lag, n_lag + 1)
    corr = np.full(len(lags), np.nan)
    n = len(a)
    for j, k in enumerate(lags):
        # b(t - d) at sample i is b[i - k]
        lo, hi = max(0, k), min(n, n + k)
        if hi - lo < 50:  # a lag longer than the recording (a rate gone wrong)
            continue
        aa, bb = a[lo:hi], b[lo - k : hi - k]
        mm = m[lo:hi] & np.isfinite(bb)
        if mm.sum() < 50:
            continue
        x, y = aa[mm], bb[mm]
        x = x - x.mean()
        y = y - y.mean()
        den = np.sqrt((x * x).sum() * (y * y).sum())
        corr[j] = (x * y).sum() / den if den > 0 else np.nan
    if not np.isfinite(corr).any():
        return float("nan"), float("nan")
    j = int(np.nanargmax(corr))
    frac = 0.0
    if 0 < j < len(lags) - 1 and np.isfinite(corr[j - 1]) and np.isfinite(corr[j + 1]):
        y0, y1, y2 = corr[j - 1], corr[j], corr[j + 1]
        den = y0 - 2 * y1 + y2
        if den < 0:
            frac = 0.5 * (y0 - y2) / den
    return float((lags[j] + frac) / rate_hz), float(corr[j])


MAX_RATE_HZ = 100_000.0
"""Fastest sample rate a stream may have: beyond any eye tracker or motion capture, so a
faster one is a time column in another unit than seconds."""
MAX_UPSAMPLING = 20
"""How many times more samples than its densest stream the common grid may have."""


def _check_rates(shifted, source) -> None:
    """Refuses a stream whose median sample interval means more than MAX_RATE_HZ (its
    time is not in seconds; resampling or smoothing over it would allocate without end)."""
    for s, t in shifted:
        dt = np.diff(t)
        dt = dt[dt > 0]
        if dt.size and 1.0 / np.median(dt) > MAX_RATE_HZ:
            raise InputError(
                f"{s.source or source}: stream {s.name!r}: samples {np.median(dt):.3g} s "
                f"apart ({1.0 / np.median(dt):.3g} Hz, beyond {MAX_RATE_HZ:g} Hz): its time "
                "is not in seconds (a missing or wrong scale?)")


def _secs(t) -> str:
    """A time for a message: milliseconds, or 3 digits where an offset made it huge."""
    return f"{t:.3f}" if abs(t) < 1e9 else f"{t:.3g}"



def align_streams(
    recording: Recording,
    *,
    rate_hz=None,
    offsets_s=None,
    max_gap_s=None,
    saccade_speed_deg_s=100.0,
    max_lag_s=0.3,
) -> tuple[pd.DataFrame, Alignment]:
    """Resample a recording's streams onto one grid; returns the continuous table
    (``time_s`` from the common start, angle columns) and the :class:`Alignment`."""
    offsets_s = dict(offsets_s or {})
    for name in offsets_s:
        if name not in {s.name for s in recording.streams}:
            raise InputError(
                f"{recording.source}: offset for unknown stream {name!r} "
                f"(streams: {', '.join(s.name for s in recording.streams)})"
            )
    shifted = []
    rates = {}
    for s in recording.streams:
        t = np.asarray(s.time_s, dtype=float) + float(offsets_s.get(s.name, 0.0))
        if t.size < 2:
            raise InputError(
                f"{s.source or recording.source}: stream {s.name!r} has fewer than 2 samples (empty stream)"
            )
        shifted.append((s, t))
        rates[s.name] = s.rate_hz
    start = max(t[0] for _, t in shifted)
    end = min(t[-1] for _, t in shifted)
    if not end > start:
        spans = "; ".join(f"{s.name} {_secs(t[0])}..{_secs(t[-1])} s" for s, t in shifted)
        raise InputError(
            f"{recording.source}: the streams do not overlap in time ({spans}); check --offset-s"
        )
    _check_rates(shifted, recording.source)
    rate = float(rate_hz) if rate_hz else float(max(rates.values()))
    if not rate > 0:
        raise InputError(f"{recording.source}: cannot tell the sample rate; give rate_hz")
    n = int(np.floor((end - start) * rate + 1e-9)) + 1
    if n < 2:
        raise InputError(f"{recording.source}: a common rate of {rate:g} Hz (--rate) gives "
                         f"{n} sample over the {end - start:.3g} s the streams share: too "
                         "slow to resample onto")
    measured = max(t.size for _, t in shifted)
    if n > MAX_UPSAMPLING * measured + 10_000:
        raise InputError(f"{recording.source}: a common rate of {rate:g} Hz (--rate) makes "
                         f"{n:.3g} samples over {end - start:.3g} s, where the densest stream has "
                         f"{measured}: more than {MAX_UPSAMPLING} times as many")
    grid = np.minimum(
        start + np.arange(n) / rate, end
    )  # float round-off must not lose the last sample
    cols = {"time_s": grid - start}
    for s, t in shifted:
        gap = max_gap_s if max_gap_s is not None else 3.0 / s.rate_hz
        for name, v in s.angles.items():
            if name in cols:
                raise InputError(f"{recording.source}: column {name!r} comes from two streams")
            cols[name] = resample(t, v, grid, max_gap_s=gap)
    keep = ["time_s", *[c for c in (*ANGLE_COLUMNS, *AUX_COLUMNS) if c in cols]]
    df = pd.DataFrame({k: cols[k] for k in keep})
    lag, peak, method = _residual(df, recording, rate, saccade_speed_deg_s, max_lag_s)
    return df, Alignment(
        rate_hz=rate,
        start_s=float(start),
        offsets_s={k: float(v) for k, v in offsets_s.items()},
        stream_rates_hz=rates,
        residual_lag_s=lag,
        residual_correlation=peak,
        residual_method=method,
    )


def _residual(df, recording, rate, saccade_speed, max_lag_s, min_correlation=0.3):
    names = [s.name for s in recording.streams]
    if len(names) == 1:
        return 0.0, float("nan"), "single clock"
    one_clock = len({s.clock_id for s in recording.streams}) == 1
    if one_clock:
        # one clock: nothing to align; the VOR correlation is still a check of the signs
        _, peak, _ = _vor_lag(df, rate, saccade_speed, max_lag_s, min_correlation)
        return 0.0, peak, "single clock (all streams are stamped by one clock)"
    return _vor_lag(df, rate, saccade_speed, max_lag_s, min_correlation)


def _vor_lag(df, rate, saccade_speed, max_lag_s, min_correlation):
    if "eye_yaw_deg" not in df or "head_yaw_deg" not in df:
        return float("nan"), float("nan"), "unknown: no signal shared between the streams"
    n_s = max(1, int(round(0.02 * rate)))
    vel = {}
    for k in ("eye_yaw_deg", "eye_pitch_deg", "head_yaw_deg", "torso_yaw_deg", "root_yaw_deg"):
        if k in df:
            x = smooth(_fill_short(df[k].to_numpy(), int(0.05 * rate)), n_s)
            vel[k] = np.gradient(x) * rate
    ve = vel["eye_yaw_deg"]
    # the reflex counters the head's motion in the world: head + torso + root
    vh = sum(vel[k] for k in ("head_yaw_deg", "torso_yaw_deg", "root_yaw_deg") if k in vel)
    eye_speed = np.hypot(ve, vel.get("eye_pitch_deg", 0 * ve))
    mask = (eye_speed < saccade_speed) & (np.abs(vh) > 5.0)
    if mask.sum() < 100:
        return float("nan"), float("nan"), "unknown: too little head movement outside saccades"
    lag, peak = estimate_lag_s(np.where(mask, -ve, np.nan), vh, rate, max_lag_s=max_lag_s)
    if not peak >= min_correlation:
        return (
            float("nan"),
            peak,
            (
                f"unknown: eye and head velocity do not correlate clearly (peak {peak:.2f} < {min_correlation})"
            ),
        )
    return lag, peak, "VOR cross-correlation of eye and head yaw velocity"
