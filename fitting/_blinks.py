"""Blink statistics of recordings that carry blink events: the spontaneous blink rate and the
gaze-evoked blink probability by gaze-shift amplitude, with intervals (docs/eyes.md).

Numpy and scipy only (no JAX). The interface is two calls: :func:`estimate_blinks` reads the
recordings (their blink events and their gaze, through :mod:`gazeshare.importers`) and
returns one :class:`BlinkEstimate` per recording; :func:`write_blink_estimates` puts them into
the ``eyes`` section of calibrated parameter files and writes ``blinks.csv``.

A blink is gaze-evoked when it starts within ``window_s`` of a gaze shift's onset (Evinger et
al. 1994: the blinks of gaze shifts start with them); the others are spontaneous. Shifts are
found in the gaze-in-world (eye + head) by the importers' detector with its defaults (a
movement longer than its ``max_trial_s`` is a drifting gaze, not a shift).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from gazeshare.errors import InputError

from ._layout import Z95

WINDOW_S = 0.2
BANDS_DEG = ((5.0, 15.0), (15.0, 30.0), (30.0, 60.0), (60.0, math.inf))
"""Gaze-shift amplitude bands of the gaze-evoked blink table, degrees."""

_CURVE_FIELDS = ("gaze_blink_max", "gaze_blink_half_deg", "gaze_blink_width_deg")
_CURVE_BOUNDS = ((0.01, 1.0), (0.0, 120.0), (1.0, 40.0))


@dataclass(frozen=True)
class BlinkEvents:
    """Blinks of one recording on its gaze clock (seconds from the first gaze sample)."""

    source: str
    start_s: np.ndarray
    end_s: np.ndarray


@dataclass(frozen=True)
class BlinkEstimate:
    """What one recording says about blinks (counts, rates per minute, 95% intervals)."""

    subject: str
    source: str
    minutes: float
    blinks: int
    spontaneous: int
    rate_per_min: float
    rate_ci95: tuple
    shifts: int
    bands: list = field(default_factory=list)  # dicts: lo_deg, hi_deg, shifts, evoked, ...
    curve: dict | None = None  # field -> (value, ci_low, ci_high); None: not identified
    chance: float = 0.0  # probability that a spontaneous blink falls in a shift's window
    window_s: float = WINDOW_S  # a blink starting this close to a shift's onset is evoked


def read_pupil_blinks(folder) -> BlinkEvents | None:
    """``blinks.csv`` of a Pupil Labs Neon/Invisible export (``start timestamp [ns]``, ``end
    timestamp [ns]``) on the clock of its ``gaze.csv`` (None when there is no blinks.csv)."""
    from gazeshare.importers import read_neon_blinks

    found = read_neon_blinks(folder)
    if found is None:
        return None
    folder = Path(folder)
    path = (folder.parent if folder.is_file() else folder) / "blinks.csv"
    return BlinkEvents(str(path), *found)


def poisson_rate_ci95(count, minutes):
    """Exact (Garwood) 95% interval of a Poisson rate per minute."""
    from scipy.stats import chi2

    lo = 0.0 if count == 0 else chi2.ppf(0.025, 2 * count) / 2
    hi = chi2.ppf(0.975, 2 * count + 2) / 2
    return lo / minutes, hi / minutes


def binomial_ci95(k, n):
    """Clopper-Pearson 95% interval of a proportion."""
    from scipy.stats import beta

    if n == 0:
        return math.nan, math.nan
    lo = 0.0 if k == 0 else beta.ppf(0.025, k, n - k + 1)
    hi = 1.0 if k == n else beta.ppf(0.975, k + 1, n - k)
    return float(lo), float(hi)


def fit_curve(amplitude_deg, evoked, *, chance=0.0, bootstrap=200, seed=0):
    """The logistic gaze-evoked blink curve by maximum likelihood (a shift's window holds a
    blink with probability ``chance + (1 - chance) * curve``), with percentile bootstrap
    intervals over the shifts: ``{field: (value, lo, hi)}``, or None where the data do not
    identify it (the fit or a bootstrap interval at a bound)."""
    from scipy.optimize import minimize

    a = np.asarray(amplitude_deg, dtype=float)
    y = np.asarray(evoked, dtype=float)
    if len(a) < 10 or y.sum() < 3 or y.sum() > len(y) - 3:
        return None

    def fit(a, y, starts):
        def nll(p):  # the binomial negative log-likelihood and its gradient
            mx, half, width = p
            sig = 1.0 / (1.0 + np.exp(-(a - half) / width))
            q = np.clip(chance + (1.0 - chance) * mx * sig, 1e-9, 1 - 1e-9)
            dq = -(y / q - (1 - y) / (1 - q)) * (1.0 - chance)
            ds = dq * mx * sig * (1.0 - sig)
            grad = (np.sum(dq * sig), np.sum(ds * (-1.0 / width)),
                    np.sum(ds * (-(a - half) / width ** 2)))
            return -np.sum(y * np.log(q) + (1 - y) * np.log(1 - q)), np.array(grad)

        best = None
        for p0 in starts:
            r = minimize(nll, p0, jac=True, method="TNC", bounds=_CURVE_BOUNDS)
            if best is None or r.fun < best.fun:
                best = r
        return best.x

    est = fit(a, y, [(0.8, half, 8.0) for half in (15.0, 30.0, 60.0)])
    rng = np.random.default_rng(seed)
    boots = np.array([fit(a[i], y[i], [est]) for i in  # each resample from the estimate
                      (rng.integers(0, len(a), len(a)) for _ in range(bootstrap))])
    lo, hi = np.percentile(boots, 2.5, axis=0), np.percentile(boots, 97.5, axis=0)
    out = {}
    for k, name in enumerate(_CURVE_FIELDS):
        b0, b1 = _CURVE_BOUNDS[k]
        tol = 0.01 * (b1 - b0)
        if min(est[k], lo[k]) <= b0 + tol or max(est[k], hi[k]) >= b1 - tol:
            return None
        out[name] = (float(est[k]), float(lo[k]), float(hi[k]))
    return out


def estimate_from_arrays(subject, source, time_s, gaze_yaw_deg, gaze_pitch_deg, blinks, *,
                         window_s=WINDOW_S, bootstrap=200, seed=0) -> BlinkEstimate:
    """The estimate of one recording: gaze-in-world samples and its blink events (on the
    same clock)."""
    from gazeshare.importers import SegmentOptions, detect_shifts

    t = np.asarray(time_s, dtype=float)
    yaw, pitch = np.asarray(gaze_yaw_deg, float), np.asarray(gaze_pitch_deg, float)
    inside = (blinks.start_s >= t[0]) & (blinks.start_s <= t[-1])
    starts = blinks.start_s[inside]
    minutes = (t[-1] - t[0]) / 60.0
    options = SegmentOptions()
    shifts, _, _ = detect_shifts(t, yaw, pitch, options)
    amps, evoked, onsets = [], [], []
    taken = np.zeros(len(starts), dtype=bool)
    valid = np.flatnonzero(np.isfinite(yaw) & np.isfinite(pitch))
    for s, e in shifts:
        if t[min(e, len(t) - 1)] - t[s] > options.max_trial_s:
            continue  # a drifting gaze, not a shift (the detector's own limit)
        # the last valid sample at or before the onset, the first at or after the end
        k = np.searchsorted(valid, s, side="right") - 1
        m = np.searchsorted(valid, e - 1, side="left")
        if k < 0 or m >= len(valid):
            continue
        i, j = valid[k], valid[m]
        amp = math.hypot(yaw[j] - yaw[i], pitch[j] - pitch[i])
        if amp < BANDS_DEG[0][0]:
            continue
        near = np.abs(starts - t[s]) <= window_s  # the blink starts with the shift
        onsets.append(float(t[s]))
        amps.append(amp)
        evoked.append(bool(near.any()))
        taken |= near
    amps, evoked = np.array(amps), np.array(evoked, dtype=bool)
    onsets.sort()
    # the spontaneous rate from the time outside the shifts' windows (a spontaneous blink
    # falls into a window by chance: counting those as evoked must not lower the rate)
    covered = 0.0
    end = -math.inf
    for o in onsets:
        lo, hi = max(o - window_s, end), o + window_s
        covered += max(0.0, hi - lo)
        end = max(end, hi)
    free_min = minutes - covered / 60.0
    spont = int((~taken).sum())
    rate = spont / free_min
    chance = 1.0 - math.exp(-rate / 60.0 * 2.0 * window_s)
    bands = []
    for lo, hi in BANDS_DEG:
        m = (amps >= lo) & (amps < hi)
        n, k = int(m.sum()), int(evoked[m].sum())
        c = binomial_ci95(k, n)
        bands.append({"lo_deg": lo, "hi_deg": hi, "shifts": n, "with_blink": k,
                      "evoked": _less_chance(k / n, chance) if n else math.nan,
                      "ci95_low": _less_chance(c[0], chance),
                      "ci95_high": _less_chance(c[1], chance)})
    return BlinkEstimate(
        subject=subject, source=source, minutes=minutes, blinks=int(len(starts)),
        spontaneous=spont, rate_per_min=rate, rate_ci95=poisson_rate_ci95(spont, free_min),
        shifts=int(len(amps)), bands=bands, chance=chance, window_s=window_s,
        curve=fit_curve(amps, evoked, chance=chance, bootstrap=bootstrap, seed=seed))


def _less_chance(f, chance):
    """A window's blink fraction less the spontaneous blinks that fall in it by chance:
    f = c + (1 - c) p, so p = (f - c) / (1 - c), kept in [0, 1]."""
    if not math.isfinite(f):
        return math.nan
    return min(1.0, max(0.0, (f - chance) / (1.0 - chance)))


def estimate_blinks(paths, *, format="auto", window_s=WINDOW_S) -> list:
    """One :class:`BlinkEstimate` per recording among ``paths`` that carries blink events
    (a Pupil Labs Neon/Invisible export with ``blinks.csv``, an XDF file with blink
    markers); the others are skipped. A blink is gaze-evoked when it starts within
    ``window_s`` of a shift's onset."""
    from gazeshare.importers import detect_format

    out = []
    for path in paths or ():
        path = Path(path)
        kind = format
        if kind == "auto":
            try:
                kind, _ = detect_format(path)
            except InputError:
                continue
        read = {"neon": _neon_gaze_and_blinks, "xdf": _xdf_gaze_and_blinks}.get(kind)
        found = read(path) if read is not None else None
        if found is not None:
            out.append(estimate_from_arrays(*found, window_s=window_s))
    return out


def _neon_gaze_and_blinks(path):
    """``(subject, source, time_s, yaw, pitch, blinks)`` of a Pupil Labs export with a
    ``blinks.csv`` (None without one), the blinks on the aligned recording's clock."""
    from gazeshare.importers import gaze_in_world, read_recordings

    events = read_pupil_blinks(path)
    if events is None:
        return None
    rec, _, info = read_recordings([path], format="neon", segment=False)
    start_s = info["sources"][0]["alignment"]["start_s"]
    yaw, pitch = gaze_in_world(rec)
    return (str(rec["subject"].iloc[0]), str(path), rec["time_s"].to_numpy(float), yaw, pitch,
            BlinkEvents(events.source, events.start_s - start_s, events.end_s - start_s))


def _xdf_gaze_and_blinks(path):
    """The same of an XDF file with blink markers (None without), read once: its blink
    markers come with the recording."""
    from gazeshare.importers import align_streams, gaze_in_world, read_recording

    rec = read_recording(path, format="xdf")
    if rec.blinks is None:
        return None
    cont, alignment = align_streams(rec)
    yaw, pitch = gaze_in_world(cont)
    start, end = rec.blinks
    return (rec.subject, str(path), cont["time_s"].to_numpy(float), yaw, pitch,
            BlinkEvents(str(path), start - alignment.start_s, end - alignment.start_s))


def _pooled(estimates) -> BlinkEstimate:
    """Several recordings of one unit as one: counts and times add."""
    if len(estimates) == 1:
        return estimates[0]
    minutes = sum(e.minutes for e in estimates)
    spont = sum(e.spontaneous for e in estimates)
    # each recording's time outside the shifts' windows: its spontaneous count over its rate
    free = sum(e.spontaneous / e.rate_per_min if e.rate_per_min > 0 else e.minutes
               for e in estimates)
    windows = {e.window_s for e in estimates}
    if len(windows) != 1:
        raise ValueError(f"blink estimates with different windows ({sorted(windows)} s) "
                         "cannot be pooled")
    window_s = windows.pop()
    chance = 1.0 - math.exp(-(spont / free) / 60.0 * 2.0 * window_s)
    bands = []
    for k, (lo, hi) in enumerate(BANDS_DEG):
        n = sum(e.bands[k]["shifts"] for e in estimates)
        ev = sum(e.bands[k]["with_blink"] for e in estimates)
        c = binomial_ci95(ev, n)
        bands.append({"lo_deg": lo, "hi_deg": hi, "shifts": n, "with_blink": ev,
                      "evoked": _less_chance(ev / n, chance) if n else math.nan,
                      "ci95_low": _less_chance(c[0], chance),
                      "ci95_high": _less_chance(c[1], chance)})
    return BlinkEstimate("+".join(sorted({e.subject for e in estimates})),
                         "; ".join(e.source for e in estimates), minutes,
                         sum(e.blinks for e in estimates), spont, spont / free,
                         poisson_rate_ci95(spont, free), sum(e.shifts for e in estimates),
                         bands, None, chance, window_s)


def write_blink_estimates(out_dir, estimates, *, states=None) -> list:
    """Put ``estimates`` into the ``eyes`` section of the parameter files in ``out_dir``
    (``params.json``: all recordings pooled; ``params/<subject>.json``: that subject's), with
    their intervals in ``uncertainty`` and the counts in ``provenance.extra.blinks``, and
    write ``blinks.csv``. ``states``: the conversation states the recordings' rate is for
    (default all).
    Returns one line per file updated, for the user."""
    import dataclasses

    from gazeshare.model import CONVERSATION_STATES, load_params, save_params

    states = CONVERSATION_STATES if states is None else tuple(states)
    out_dir = Path(out_dir)
    if not estimates:
        return []
    targets = []
    if (out_dir / "params.json").is_file():
        targets.append((out_dir / "params.json", _pooled(estimates)))
    for path in sorted((out_dir / "params").glob("*.json")) if (out_dir / "params").is_dir() \
            else ():
        mine = [e for e in estimates if e.subject == path.stem]
        if mine:
            targets.append((path, _pooled(mine)))
    lines = []
    for path, est in targets:
        pf = load_params(path)
        eyes = pf.params.eyes
        rates = dataclasses.replace(eyes.blink_rate_per_min,
                                    **{s: est.rate_per_min for s in states})
        unc = dict(pf.uncertainty)
        lo, hi = est.rate_ci95
        std = (hi - lo) / (2 * Z95)
        for s in states:
            unc[f"eyes.blink_rate_per_min.{s}"] = {"std": std, "ci95_low": lo, "ci95_high": hi}
        curve = {}
        for name in _CURVE_FIELDS:
            if est.curve is None:
                unc[f"eyes.{name}"] = {"std": None, "ci95_low": None, "ci95_high": None,
                                       "identified": False}
            else:
                v, clo, chi = est.curve[name]
                curve[name] = v
                unc[f"eyes.{name}"] = {"std": (chi - clo) / (2 * Z95), "ci95_low": clo,
                                       "ci95_high": chi}
        params = pf.params.replace(eyes=dataclasses.replace(eyes, blink_rate_per_min=rates,
                                                            **curve))
        prov = dict(pf.provenance)
        extra = dict(prov.get("extra") or {})
        extra["blinks"] = {"recordings": est.source, "minutes": round(est.minutes, 3),
                           "blinks": est.blinks, "spontaneous": est.spontaneous,
                           "gaze_shifts": est.shifts, "window_s": est.window_s,
                           "states": list(states),
                           "bands": [{k: (None if isinstance(v, float) and not math.isfinite(v)
                                          else v) for k, v in b.items()} for b in est.bands]}
        prov["extra"] = extra
        save_params(path, params, uncertainty=unc, provenance=prov, overwrite=True)
        curve_text = ("gaze-evoked curve: " + ", ".join(
            f"{n} {est.curve[n][0]:.3g} [{est.curve[n][1]:.3g}, {est.curve[n][2]:.3g}]"
            for n in _CURVE_FIELDS) if est.curve is not None else
            "gaze-evoked curve not identified by these data (defaults kept)")
        lines.append(f"{path.name}: blink rate {est.rate_per_min:.1f}/min [{lo:.1f}, {hi:.1f}] "
                     f"from {est.spontaneous} spontaneous of {est.blinks} blinks over "
                     f"{est.minutes:.2f} min ({', '.join(states)}); {est.shifts} gaze shifts, "
                     f"{sum(b['with_blink'] for b in est.bands)} with a blink; {curve_text}")
    _write_table(out_dir / "blinks.csv", estimates)
    return lines


def _write_table(path, estimates):
    from gazeshare._io import atomic_write_text

    rows = ["subject,band_deg,gaze_shifts,with_blink,evoked_probability,ci95_low,ci95_high,"
            "spontaneous_blinks,minutes,rate_per_min,rate_ci95_low,rate_ci95_high"]
    for e in estimates:
        for b in e.bands:
            hi = "inf" if math.isinf(b["hi_deg"]) else f"{b['hi_deg']:g}"
            rows.append(",".join([
                e.subject, f"{b['lo_deg']:g}-{hi}", str(b["shifts"]), str(b["with_blink"]),
                _num(b["evoked"]), _num(b["ci95_low"]), _num(b["ci95_high"]),
                str(e.spontaneous), f"{e.minutes:.4f}", f"{e.rate_per_min:.4f}",
                f"{e.rate_ci95[0]:.4f}", f"{e.rate_ci95[1]:.4f}"]))
    atomic_write_text(path, "\n".join(rows) + "\n")


def _num(x):
    return "" if not math.isfinite(x) else f"{x:.4f}"
