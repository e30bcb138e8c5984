"""Identification: which parameters a unit's data can inform, and which they constrain.

:func:`design_free` reads the design before any solve (which channels are measured);
:func:`judge_identified` reads a fit (its trials on each side of a breakpoint, in the
region a weight acts on, and its interval). Both read the parameters' axes, partners and
limits from :mod:`._layout`; what is particular to one parameter's formula is named here
(:func:`_informed`, :data:`WEIGHT_REGIONS`).
"""

from __future__ import annotations

import numpy as np

from gazeshare.model import CHANNELS, PITCH_CHANNELS, YAW_CHANNELS

from . import _layout as L
from ._layout import N_PARAMS, PARAM_LABELS, PARAMETERS, UNIDENTIFIED_STD, Z95
from ._units import UnitData

MIN_TRIALS_SIDE = 3


def _measured(units: UnitData, *channels) -> np.ndarray:
    """(U,) bool: every one of ``channels`` (names) has a measured sample in the unit."""
    valid = units.valid
    return np.logical_and.reduce([valid[..., CHANNELS.index(c)].any(-1) for c in channels])


def _any_measured(units: UnitData, channels) -> np.ndarray:
    """(U,) bool: at least one of ``channels`` (names) has a measured sample in the unit."""
    return np.logical_or.reduce([_measured(units, c) for c in channels])


_NO_TORSO = "no torso measured: head and torso shares cannot be told apart"


YAW_SHARE_CHANNELS = tuple(c for c in YAW_CHANNELS if c != "root_yaw_deg")


def _informed(units: UnitData, fold_torso: bool):
    """Per parameter label, ``(informed (U,) bool, reason where not)``: which measured
    channels the parameter's formula needs (b3 splits head from torso, beta weighs the
    head against the torso; the other breakpoints need their axis, alpha either)."""
    yaw = _any_measured(units, YAW_SHARE_CHANNELS)
    pitch = _any_measured(units, PITCH_CHANNELS)
    head_torso = _measured(units, "head_yaw_deg", "torso_yaw_deg")
    head_torso_p = _measured(units, "head_pitch_deg", "torso_pitch_deg")
    none = np.zeros_like(yaw)
    on_yaw, on_pitch = (yaw, "no yaw channel measured"), (pitch, "no pitch channel measured")
    return {"b1_deg": on_yaw, "b2_deg": on_yaw, "b4_deg": on_yaw,
            "b3_deg": (none, _NO_TORSO) if fold_torso else (yaw & head_torso,
                                                            "head or torso yaw not measured"),
            "c1_deg": on_pitch, "c2_deg": on_pitch, "alpha": (yaw | pitch, ""),
            "beta": (none, _NO_TORSO) if fold_torso else (head_torso | head_torso_p,
                                                          "head or torso not measured")}


MIN_SHIFT_DEG = 1.0
"""A trial shifts on an axis when its target angle there is at least this large."""


def _axis_shifts(units: UnitData) -> dict:
    """Per axis, (U,) the measured trials that shift on it: its breakpoints need
    :data:`MIN_TRIALS_SIDE` of them on each side, so with fewer than twice that they are
    held before any solve (a yaw-only protocol's pitch breakpoints)."""
    out = {}
    for name in ("yaw", "pitch"):
        a, ok = units.axis(name)
        out[name] = ((a >= MIN_SHIFT_DEG) & ok).sum(axis=1)
    return out


def design_free(units: UnitData, fold_torso: bool, reasons=None) -> np.ndarray:
    """(U, P) bool: which parameters the measured channels of each unit can inform.

    Only the design is judged here (whether the data can inform a parameter at all: its
    channels measured, and for a breakpoint trials that shift on its axis); whether this
    unit's trials constrain it is judged after the fit
    (:func:`judge_identified`). ``reasons``: an optional (U, P) object array that
    receives the reason of every parameter that is not free.
    """
    informed = _informed(units, fold_torso)
    free = np.zeros((len(units.ids), N_PARAMS), dtype=bool)
    why = np.full(free.shape, "", dtype=object)
    shifts = _axis_shifts(units)
    for k, p in enumerate(PARAMETERS):
        ok, reason = informed[p.label]
        free[:, k] = ok
        why[~ok, k] = reason
        if L.IS_BREAKPOINT[k]:
            few = ok & (shifts[L.AXIS[k]] < 2 * MIN_TRIALS_SIDE)
            free[few, k] = False
            why[few, k] = (f"fewer than {2 * MIN_TRIALS_SIDE} measured trials shift in "
                           f"{L.AXIS[k]} (|{L.AXIS[k]}| >= {MIN_SHIFT_DEG:g} deg)")
    if reasons is not None:
        reasons[...] = np.where(free, reasons, why)
    return free


WEIGHT_REGIONS = {
    "alpha": ("<", "b2_deg", "c2_deg", "where the eye takes a share (|yaw| < b2 or |pitch| < c2)"),
    "beta": (">", "b1_deg", "c1_deg", "where the head takes a share (|yaw| > b1 or |pitch| > c1)"),
}
"""Where each weight acts (its formula, eq. 3-8): below (``<``) or above (``>``) a yaw and a
pitch breakpoint, and the region's description."""


def _side_rule(axes, i, k, theta, n_below, n_above):
    """Why breakpoint ``k`` of unit ``i`` is not constrained by the trials ("" if it is):
    :data:`MIN_TRIALS_SIDE` measured trials on each side, and one inside its ramp.
    ``axes``: axis name -> ``(|angle|, measured)`` (:meth:`UnitData.axis`)."""
    a, ok = axes[L.AXIS[k]]
    a, ok = a[i], ok[i]
    v = float(theta[i, k])
    below, above = int(n_below[i, k]), int(n_above[i, k])
    amax = float(a[ok].max()) if ok.any() else 0.0
    if above == 0:
        return f"no trial beyond {amax:.0f} deg"
    if above < MIN_TRIALS_SIDE:
        return f"only {above} trial(s) beyond the fitted {v:.1f} deg"
    if below < MIN_TRIALS_SIDE:
        return f"only {below} trial(s) with |{L.AXIS[k]}| below the fitted {v:.1f} deg"
    # the ramp this breakpoint bounds must hold a trial: with none between the pair, only
    # the gap between two trials is known, not where in it each lies
    pair = L.partner(k)
    lo_v, hi_v = sorted((v, float(theta[i, pair])))
    if not ((a > lo_v) & (a < hi_v) & ok).any():
        return (f"no trial between {PARAM_LABELS[min(k, pair)]} and "
                f"{PARAM_LABELS[max(k, pair)]} ({lo_v:.1f}-{hi_v:.1f} deg, the ramp they bound)")
    return ""


def _region_rule(axes, i, k, theta):
    """Why weight ``k`` of unit ``i`` is not constrained ("" if it is): fewer than
    :data:`MIN_TRIALS_SIDE` measured trials where it acts (:data:`WEIGHT_REGIONS`)."""
    side, by_yaw, by_pitch, region = WEIGHT_REGIONS[PARAM_LABELS[k]]
    n = 0
    for axis, label in (("yaw", by_yaw), ("pitch", by_pitch)):
        a, ok = axes[axis]
        edge = theta[i, L.INDEX[label]]
        n += int((((a[i] < edge) if side == "<" else (a[i] > edge)) & ok[i]).sum())
    return f"fewer than {MIN_TRIALS_SIDE} trials {region}" if n < MIN_TRIALS_SIDE else ""


def _interval_rule(k, v, sd):
    """Why parameter ``k`` at ``v`` with standard error ``sd`` is not identified by its
    interval ("" if it is): finite, narrower than :data:`UNIDENTIFIED_STD` x 1.96, and for a
    breakpoint inside its axis."""
    p = PARAMETERS[k]
    if not np.isfinite(sd) or sd <= 1e-9:
        return "the data do not bound it (no curvature of the fit along it)"
    if sd > UNIDENTIFIED_STD[k]:
        return f"95% interval wider than +-{Z95 * UNIDENTIFIED_STD[k]:.3g}{p.suffix}"
    if L.IS_BREAKPOINT[k] and (v - Z95 * sd <= 0.0 or v + Z95 * sd >= L.SIDE_LIMIT[k]):
        return f"95% interval reaches outside 0-{L.SIDE_LIMIT[k]:.0f} deg"
    return ""


def judge_identified(units: UnitData, theta, std, free, reasons):
    """Identified = this unit's data constrain the parameter (docs/calibration.md):
    the 95% interval is finite, narrower than :data:`UNIDENTIFIED_STD` x 1.96 and
    inside 0-180 deg (0-90 for pitch), and at least :data:`MIN_TRIALS_SIDE` measured
    trials lie on each side of a fitted breakpoint (in the region a weight acts on).
    Returns the (U, P) bool array and writes the reason of every failure into
    ``reasons`` (U, P) object array (kept where already set)."""
    ident = np.array(free, dtype=bool, copy=True)
    n_below, n_above = units.trials_beside(theta)
    axes = {name: units.axis(name) for name in ("yaw", "pitch")}
    for i, k in zip(*np.nonzero(free)):
        why = (_side_rule(axes, i, k, theta, n_below, n_above) if L.IS_BREAKPOINT[k]
               else _region_rule(axes, i, k, theta))
        why = why or _interval_rule(k, float(theta[i, k]), float(std[i, k]))
        if why:
            ident[i, k] = False
            if not reasons[i, k]:
                reasons[i, k] = why
    return ident

