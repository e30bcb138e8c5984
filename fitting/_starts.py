"""Start position: which trials start near rest (the optional start filter).

By default calibrate fits every trial: the start is an input of the eye-range model
(docs/share-model.md). The filter below is for protocols from rest
(``--rest-starts-only``).

The paper's share model describes a gaze shift from rest: eyes centred in the head,
head straight on the torso, nothing moving. How a shift is shared between eye and head
depends on where the eye starts (Freedman & Sparks 1997, J Neurophysiol 77:2328-2348:
with the eye already deviated toward the target the head contributes more, and the
eye less, than from a centred start) and on whether the head is already moving. On
the Salient360 recording, where 31 of 34 shifts started with the head moving, keeping
only centred starts moved alpha from 0.48 to 0.89.

Importers record each trial's start (``eye_start_yaw_deg``, ``eye_start_pitch_deg``:
eye-in-head; ``head_start_yaw_deg``: head-on-torso, NaN where the head is measured in
the world; see docs/importers.md). A trial *starts near rest* unless

- its eye started more than ``max_start_deg`` from centre (the angle
  ``hypot(eye_start_yaw_deg, eye_start_pitch_deg)``, a missing pitch counting as 0),
- its head started more than ``max_start_deg`` from the torso (``|head_start_yaw_deg|``),
- or it carries the importer's ``moving_start`` flag (the body was already moving).

A start value that is missing (NaN) is not held against the trial (and counted as
unknown). The rule applies only to tables that record the start (any of the three
columns); other tables are used as they are. ``all_starts=True`` (calibrate's default)
keeps every trial and only counts.
"""

from __future__ import annotations

import numpy as np
import pandas as pd

START_COLUMNS = ("eye_start_yaw_deg", "eye_start_pitch_deg", "head_start_yaw_deg")
MAX_START_DEG = 10.0
"""Default threshold (deg) for the eye's start from centre and the head's from the torso:
the importers' ``centred_eye_deg`` (the ``eye_off_centre`` flag)."""
REASONS = ("eye_off_centre", "head_off_torso", "moving_start")


def has_start_columns(table: pd.DataFrame) -> bool:
    return any(c in table.columns for c in START_COLUMNS)


def _num(table, col):
    if col not in table.columns:
        return np.full(len(table), np.nan)
    return pd.to_numeric(table[col], errors="coerce").to_numpy(dtype=float)


def start_filter(table: pd.DataFrame, *, max_start_deg: float = MAX_START_DEG,
                 all_starts: bool = False):
    """Split a table (endpoint rows or recording samples) by the start rule above.

    Returns ``(kept, summary)``. ``summary`` (JSON-ready, empty when the table records no
    start): ``rule``, ``max_start_deg``, ``all_starts``, ``trials``, ``used``,
    ``left_out``, ``left_out_by_reason`` (trials carrying each reason; one trial can
    carry several), ``unknown_start`` (trials with no start value to check),
    ``subjects_without_trials`` and ``per_subject`` (``{"trials", "used"}``).
    """
    if not has_start_columns(table):
        return table, {}
    if not (np.isfinite(max_start_deg) and max_start_deg > 0):
        raise ValueError(f"max_start_deg must be a positive number, got {max_start_deg!r}")
    ey, ep, hy = (_num(table, c) for c in START_COLUMNS)
    eye = np.where(np.isfinite(ey) | np.isfinite(ep), np.hypot(np.nan_to_num(ey),
                                                               np.nan_to_num(ep)), np.nan)
    with np.errstate(invalid="ignore"):
        eye_bad = eye > max_start_deg
        head_bad = np.abs(hy) > max_start_deg
    if "quality" in table.columns:
        q = table["quality"].astype(object).where(table["quality"].notna(), "").astype(str)
        moving = np.array(["moving_start" in x.split(";") for x in q], dtype=bool)
    else:
        moving = np.zeros(len(table), dtype=bool)
    unknown = ~np.isfinite(eye) & ~np.isfinite(hy)
    bad = eye_bad | head_bad | moving
    keep_rows = np.ones(len(table), bool) if all_starts else ~bad
    keys = table["subject"].astype(str) + "\x00" + table["trial"].astype(str)
    # per trial (a recording repeats the trial's start on each of its samples)
    first = ~keys.duplicated().to_numpy()
    subj = table["subject"].astype(str).to_numpy()[first]
    t_bad = bad[first]
    t_keep = keep_rows[first]
    per_subject = {}
    for s in pd.unique(subj):
        m = subj == s
        per_subject[str(s)] = {"trials": int(m.sum()), "used": int((m & t_keep).sum())}
    gone = sorted(s for s, v in per_subject.items() if v["used"] == 0)
    summary = {
        "rule": ("eye within max_start_deg of centre, head within max_start_deg of the torso, "
                 "not moving_start (Freedman & Sparks 1997)"),
        "max_start_deg": float(max_start_deg), "all_starts": bool(all_starts),
        "trials": int(first.sum()), "used": int(t_keep.sum()),
        "left_out": int((~t_keep).sum()),
        "left_out_by_reason": {r: int(v[first][~t_keep].sum()) for r, v in
                               zip(REASONS, (eye_bad, head_bad, moving))},
        "off_rest": int(t_bad.sum()),
        "unknown_start": int(unknown[first].sum()),
        "subjects_without_trials": gone, "per_subject": per_subject}
    kept = table.loc[keep_rows].reset_index(drop=True) if not all_starts else table
    return kept, summary


def merge_summaries(summaries):
    """One summary for several tables (the counts added)."""
    summaries = [s for s in summaries if s]
    if not summaries:
        return {}
    if len(summaries) == 1:
        return summaries[0]
    out = dict(summaries[0])
    out["left_out_by_reason"] = dict(out["left_out_by_reason"])
    out["per_subject"] = dict(out["per_subject"])
    out["subjects_without_trials"] = list(out["subjects_without_trials"])
    for s in summaries[1:]:
        for k in ("trials", "used", "left_out", "off_rest", "unknown_start"):
            out[k] += s[k]
        for r, n in s["left_out_by_reason"].items():
            out["left_out_by_reason"][r] = out["left_out_by_reason"].get(r, 0) + n
        for subj, v in s["per_subject"].items():
            have = out["per_subject"].get(subj, {"trials": 0, "used": 0})
            out["per_subject"][subj] = {k: have[k] + v[k] for k in ("trials", "used")}
    out["subjects_without_trials"] = sorted(
        k for k, v in out["per_subject"].items() if v["used"] == 0)
    return out


def report_lines(summary) -> list:
    """Report lines for the start rule (empty when the table records no start)."""
    if not summary:
        return []
    d = summary["max_start_deg"]
    by = ", ".join(f"{r.replace('_', ' ')} {n}" for r, n in
                   summary["left_out_by_reason"].items())
    if summary["all_starts"]:
        line = (f"- Start position: all {summary['trials']} trials fitted, the start an input "
                f"of the eye-range model. {summary['off_rest']} of them start away from rest: "
                f"eye beyond {d:g} deg of centre, head beyond {d:g} deg of the torso, or the "
                "body moving. There the paper's model, which has no start, may not describe "
                "the split (Freedman & Sparks 1997). --rest-starts-only fits only the others.")
    else:
        line = (f"- Start position: only trials starting near rest are fitted: eye within "
                f"{d:g} deg of centre, head within {d:g} deg of the torso, body not moving "
                f"(--rest-starts-only). The initial eye position changes the eye/head split "
                f"(Freedman & Sparks 1997). Trials: {summary['trials']}, used: "
                f"{summary['used']}, left out: {summary['left_out']} ({by}). --max-start-deg "
                "sets the threshold.")
    lines = [line]
    if summary["unknown_start"]:
        lines.append(f"- Trials with no recorded start (not checked): "
                     f"{summary['unknown_start']}")
    if summary["subjects_without_trials"] and not summary["all_starts"]:
        lines.append("- Subjects left out (no trial starts near rest): "
                     + ", ".join(summary["subjects_without_trials"]))
    return lines


def unit_starts(endpoints: pd.DataFrame, by: str, ids, n: int) -> np.ndarray:
    """(U, n, 3) each unit's trial starts (eye-in-head yaw, eye-in-head pitch, head-on-torso
    yaw, degrees) in the trial order of :func:`gazeshare.fitting._share_fit.build_units`
    (a stable sort by unit); a start that is not recorded is rest (0)."""
    if by == "pooled":
        keys = np.zeros(len(endpoints), dtype=np.int64)
    else:
        keys = pd.Categorical(endpoints[by].astype(str).to_numpy(),
                              categories=[str(u) for u in ids]).codes.astype(np.int64)
    order = np.argsort(keys, kind="stable")
    counts = np.bincount(keys[order], minlength=len(ids))
    pos = np.arange(len(order)) - np.repeat(np.cumsum(counts) - counts, counts)
    vals = np.nan_to_num(np.stack([_num(endpoints, c) for c in START_COLUMNS], axis=-1))
    out = np.zeros((len(ids), n, 3))
    out[keys[order], pos] = vals[order]
    return out
