"""Measurement tables (docs/conventions.md): reading, checking, and settled poses.

A table with a ``time_s`` column is a *recording* (one row per sample); without
it, an *endpoint table* (one row per trial, the settled angles). Every problem
a user can cause is one :class:`InputError` line naming the file, the line (or
column) and what is wrong. Checks, in order: required columns; units (a
``*_rad`` column, an angle column without a unit suffix, or angles whose range
looks like radians); which joints are measured (eye + head + torso, eye + head,
or head + torso); finite rows; trial ids; importance names; subjects with no
usable trial.

Settled pose of a recorded trial (:func:`settled_endpoints`): the last
``window_s`` seconds of the trial (default 0.3 s). The trial counts as settled
when, in every measured channel, the median of the window's second half
differs from the median of its first half by less than
``velocity_threshold_deg_s * window_s / 2`` (default 10 deg/s): a median-based
slope, so eye-tracker noise, blinks (NaN) and single spikes do not matter.
The settled angles are the per-channel medians over the whole window, minus
the trial's rest pose (the per-channel median before the target onset,
``time_s < 0``, where at least two samples exist), since targets are relative
to the rest pose.
Trials that are still moving at their end are left out and counted.
"""

from __future__ import annotations

import io
import os
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pandas as pd

from gazeshare.errors import InputError
from gazeshare.model import CHANNELS, IMPORTANCE_SCALE, MAX_ANGLE_DEG
from ._starts import START_COLUMNS

JOINTS = ("eye", "head", "torso")
AXES = ("yaw", "pitch")
REQUIRED = ("subject", "trial", "target_yaw_deg", "target_pitch_deg")
OPTIONAL = ("root_yaw_deg", "age_years", "group", "importance", "time_s")
_ANGLE_STEMS = ("target_yaw", "target_pitch", *(f"{j}_{a}" for j in JOINTS for a in AXES),
                "root_yaw")
AGE_BANDS = (("child", 0.0, 18.0), ("adult", 18.0, 60.0), ("older", 60.0, 200.0))
"""Default age bands ``(name, low, high)`` years, ``[low, high)``, when a table has
``age_years`` but no ``group`` (names as in :mod:`gazeshare.data_synthetic`)."""


@dataclass(frozen=True)
class TableInfo:
    """What a table measures, and what the checks found."""

    source: str
    kind: str  # "endpoints" or "recordings"
    joints: tuple  # measured joints, e.g. ("eye", "head")
    axes: dict  # joint -> measured axes
    has_root: bool
    fold_torso: bool  # no torso column: head is head-in-pelvis (head + torso)
    n_rows: int
    n_subjects: int
    n_trials: int
    dropped_rows: int = 0
    unsettled_trials: int = 0
    notes: tuple = field(default_factory=tuple)
    share_table: str = ""  # which table fed the share fit (said in the report)
    timing_table: str = ""  # which table feeds the timing fit, "" when none
    quality: dict = field(default_factory=dict)  # importer quality flags, see quality_filter
    starts: dict = field(default_factory=dict)  # the start-position rule, see _starts.py
    empty: tuple = field(default_factory=tuple)  # tables/blocks with no trial left, see _api
    timing_note: str = ""  # why the timing was not fitted ("" when it was, or not asked)


MAX_ABS_ANGLE_DEG = 720.0
"""Largest angle accepted in a measurement table (two turns: unwrapped yaw may pass 360)."""
MAX_ABS_TIME_S = 3600.0
"""Largest ``time_s`` from a target's onset (a session is at most an hour)."""
TABLE_MAX_BYTES = 8 << 30
"""Measurement tables larger than this are refused before they are read."""


def trial_key(df: pd.DataFrame) -> list:
    """The columns that name a trial: subject, block (where the table has one), trial."""
    return ["subject", "block", "trial"] if "block" in df.columns else ["subject", "trial"]


def unique_trials(df: pd.DataFrame) -> pd.DataFrame:
    """Trial ids unique within each subject: where the blocks of a subject reuse ids
    (each file numbering its own trials), ``trial`` is renumbered per subject in the
    order of (block, trial) and the block's own id is kept as ``block_trial``."""
    if "block" not in df.columns or not len(df) or not (
            df.groupby(["subject", "trial"], sort=False)["block"].nunique() > 1).any():
        return df
    key = df[["subject", "block", "trial"]].astype(str).agg("\x00".join, axis=1)
    out = df.assign(block_trial=df["trial"])
    order = pd.factorize(key)[0]
    first = {}
    numbers = np.empty(len(df), dtype=np.int64)
    for i, (s, k) in enumerate(zip(df["subject"].astype(str), order)):
        per = first.setdefault(s, {})
        numbers[i] = per.setdefault(k, len(per))
    out["trial"] = numbers
    return out


def read_table(path) -> pd.DataFrame:
    """Read a CSV or Parquet measurement table (no checks)."""
    from gazeshare._io import check_input

    path = Path(path)
    if not os.path.lexists(path):
        raise InputError(f"{path}: no such file")
    # a FIFO, a device, a folder or a symlink loop: one line at once, nothing read
    check_input(path, what="a measurement table (CSV or Parquet)", max_bytes=TABLE_MAX_BYTES)
    from gazeshare._io import check_row_lengths, header_line, one_line, unique_names

    try:
        if path.suffix.lower() in (".parquet", ".pq"):
            import pyarrow.parquet as pq

            unique_names(pq.read_schema(path).names, one_line(path))
            return pd.read_parquet(path)
        import csv

        data = path.read_bytes()  # read once: the checks below and pandas parse these bytes
        _refuse_nul_bytes(path, data)
        unique_names(next(csv.reader([header_line(data)]), []), f"{one_line(path)}: line 1")
        df = pd.read_csv(io.BytesIO(data), low_memory=False)
        check_row_lengths(data, len(df.columns), one_line(path))
        return df
    except InputError:
        raise
    except UnicodeDecodeError:
        from gazeshare._io import decode_utf8

        decode_utf8(data, one_line(path))  # names the byte offset and the line
        raise InputError(f"{path}: cannot read as a table: not UTF-8 text") from None
    except Exception as exc:  # noqa: BLE001 - any reader failure is bad input here
        msg = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        raise InputError(f"{path}: cannot read as a table: {msg}") from None


def _refuse_nul_bytes(path: Path, data: bytes) -> None:
    """A CSV whose first 64 KB hold NUL bytes is UTF-16 without a byte order mark or a
    binary file: refused by name (pandas would read it as one garbled column)."""
    head = data[:65536]
    if b"\x00" in head:
        line = head[:head.index(b"\x00")].count(b"\n") + 1
        raise InputError(f"{path}: line {line}: holds NUL bytes: not UTF-8 text (UTF-16, or "
                         "a binary file?); gazeshare reads UTF-8 CSV")


def looks_like_table(path) -> bool:
    """True for a .csv/.parquet file whose header looks like a measurement table.

    Two of the table's column names (``subject``, ``trial``, ``time_s``, the
    angle columns, also with a wrong unit suffix) are enough, so that a table
    with a missing or misnamed column gets the table's error message rather
    than the lab-format detector's.
    """
    path = Path(path)
    if path.suffix.lower() not in (".csv", ".parquet", ".pq") or not path.is_file():
        return False
    try:
        if path.suffix.lower() == ".csv":
            cols = pd.read_csv(path, nrows=0).columns
        else:
            import pyarrow.parquet as pq

            cols = pq.read_schema(path).names
    except Exception:  # noqa: BLE001
        return False
    cols = {str(c) for c in cols}
    known = {"subject", "trial", "time_s"}
    hits = len(cols & known) + sum(
        any(c == stem or c.startswith(stem + "_") for c in cols) for stem in _ANGLE_STEMS)
    return hits >= 2


def _line(df, i, csv):
    return f"line {int(i) + 2}" if csv else f"row {int(i)}"


@dataclass(frozen=True)
class _Measured:
    """Which joints and axes a table measures (the joint check's finding)."""

    axes: dict  # joint -> measured axes
    joints: tuple  # measured joints, in JOINTS order
    fold: bool  # no torso column: the torso is folded into the head
    has_root: bool
    columns: tuple  # the measured angle columns, root yaw included where measured
    empty: tuple = ()  # angle columns the table has but that hold no value


def check_table(df: pd.DataFrame, source: str = "table", *, csv: bool = True):
    """Validate a measurement table; return ``(clean_df, TableInfo)``.

    The clean frame keeps only usable rows, with ``subject`` and ``group`` as
    strings, ``trial`` as int, ``importance_scale`` added, unmeasured channels
    added as NaN columns, and ``group`` filled from age bands when missing.
    """
    cols = [str(c) for c in df.columns]
    df = df.copy()
    df.columns = cols
    _check_units(cols, source)
    _check_required(cols, source)
    kind = "recordings" if "time_s" in cols else "endpoints"
    _numbers(df, cols, source, csv)
    _check_angle_range(df, cols, source, csv)
    _check_ages(df, cols, source, csv)
    measured = _measured_joints(df, cols, source)
    _unmeasured_as_nan(df, cols, measured)
    _check_not_radians(df, source)
    _subjects(df, source, csv)
    _trials(df, source, csv)
    _importance(df, cols, source, csv)
    _check_quality(df, cols, source, csv)
    _groups_and_blocks(df, cols)
    _one_group_per_subject(df, cols, source, csv)
    if kind == "endpoints":
        _check_no_repeated_trial(df, source, csv)
    else:
        _one_target_per_trial(df, source, csv)
    usable = _usable_rows(df, kind, measured, source)
    clean = unique_trials(df.loc[usable].reset_index(drop=True))
    info = TableInfo(
        source=source, kind=kind, joints=measured.joints, axes=measured.axes,
        has_root=measured.has_root, fold_torso=measured.fold, n_rows=len(clean),
        n_subjects=len(pd.unique(df["subject"])),
        n_trials=int(clean.groupby(["subject", "trial"]).ngroups),
        dropped_rows=int((~usable).sum()), notes=_notes(measured))
    return clean, info


def _check_units(cols: list, source: str) -> None:
    """Refuses a ``*_rad`` column, and an angle column whose unit suffix is not ``_deg``
    (or missing) where the ``_deg`` column is absent."""
    for c in cols:
        if c.endswith("_rad"):
            raise InputError(f"{source}: column {c!r} is in radians; gazeshare tables use "
                             f"degrees ({c[:-4]}_deg)")
    for stem in _ANGLE_STEMS:
        other = [c for c in cols if c.startswith(stem + "_") and c != stem + "_deg"] + (
            [stem] if stem in cols else [])
        if other and stem + "_deg" not in cols:
            raise InputError(f"{source}: column {other[0]!r} has no known unit; "
                             f"expected {stem}_deg (degrees)")


def _check_required(cols: list, source: str) -> None:
    """Refuses a table without one of the :data:`REQUIRED` columns (the first named)."""
    missing = [c for c in REQUIRED if c not in cols]
    if missing:
        raise InputError(f"{source}: missing column {missing[0]!r} (a measurement table "
                         f"needs {', '.join(REQUIRED)} and joint angle columns)")


def _numbers(df: pd.DataFrame, cols: list, source: str, csv: bool) -> None:
    """Makes the target, time, age and channel columns float in place; refuses a boolean
    or complex column and a cell that is not a number (blank cells become NaN)."""
    for c in ("target_yaw_deg", "target_pitch_deg", "time_s", "age_years",
              *CHANNELS, *START_COLUMNS):
        if c in cols:
            if df[c].dtype.kind in "bc":  # a Parquet boolean or complex column
                raise InputError(f"{source}: column {c}: holds "
                                 f"{'booleans' if df[c].dtype.kind == 'b' else 'complex values'}"
                                 ", expected numbers")
            vals = pd.to_numeric(df[c], errors="coerce")
            bad = vals.isna() & df[c].notna() & (df[c].astype(str).str.strip() != "")
            if bad.any():
                i = int(np.flatnonzero(bad.to_numpy())[0])
                raise InputError(f"{source}: {_line(df, i, csv)}: column {c}: "
                                 f"{str(df[c].iloc[i])[:30]!r} is not a number")
            vals = vals.astype(float)
            inf = np.isinf(vals.to_numpy())
            if inf.any() and c != "age_years":  # an age has its own message
                i = int(np.flatnonzero(inf)[0])
                raise InputError(f"{source}: {_line(df, i, csv)}: column {c}: "
                                 f"{str(df[c].iloc[i])[:30]!r} is not a measurement (infinite, "
                                 "or beyond any float; a lost sample is an empty cell)")
            df[c] = vals


def _angle_bound(column: str) -> float:
    """The largest magnitude a column's angle may have: a pitch lies within +-90 deg; a
    yaw within :data:`MAX_ABS_ANGLE_DEG` (unwrapped), the whole body's (which may turn many
    times in a session) within any recorded angle's bound
    (:data:`gazeshare.model.MAX_ANGLE_DEG`)."""
    if "pitch" in column:
        return 90.0
    return MAX_ANGLE_DEG if column == "root_yaw_deg" else MAX_ABS_ANGLE_DEG


def _check_angle_range(df: pd.DataFrame, cols: list, source: str, csv: bool) -> None:
    """Refuses a finite target, joint or start angle beyond its :func:`_angle_bound`, and a
    ``time_s`` beyond :data:`MAX_ABS_TIME_S`."""
    # an angle beyond its range is not a measured angle (1e300 would poison the fit)
    for c in ("target_yaw_deg", "target_pitch_deg", *CHANNELS, *START_COLUMNS):
        if c in cols:
            bound = _angle_bound(c)
            v = df[c].to_numpy()
            out = np.isfinite(v) & (np.abs(v) > bound)
            if out.any():
                i = int(np.flatnonzero(out)[0])
                raise InputError(f"{source}: {_line(df, i, csv)}: column {c}: {v[i]:g} is not "
                                 f"an angle in degrees (|angle| <= {bound:g})")
    if "time_s" in cols:
        v = df["time_s"].to_numpy()
        out = np.isfinite(v) & (np.abs(v) > MAX_ABS_TIME_S)
        if out.any():
            i = int(np.flatnonzero(out)[0])
            raise InputError(f"{source}: {_line(df, i, csv)}: column time_s: {v[i]:g} is not a "
                             f"time from the target's onset (|time_s| <= {MAX_ABS_TIME_S:g} s)")


def _check_ages(df: pd.DataFrame, cols: list, source: str, csv: bool) -> None:
    """Refuses an ``age_years`` that is infinite or outside the age bands (blank: unknown)."""
    # an age of -1e300 or inf falls in no band and would silently leave the subject ungrouped
    if "age_years" not in cols:
        return
    lo, hi = AGE_BANDS[0][1], AGE_BANDS[-1][2]
    v = df["age_years"].to_numpy()
    out = ~np.isnan(v) & ~((v >= lo) & (v < hi))
    if out.any():
        i = int(np.flatnonzero(out)[0])
        raise InputError(f"{source}: {_line(df, i, csv)}: column age_years: {v[i]:g} is not an "
                         f"age in years ({lo:g} <= age < {hi:g})")


def _measured_joints(df: pd.DataFrame, cols: list, source: str) -> _Measured:
    """The joints and axes with at least one finite angle; refuses a set of joints the
    calibration cannot use (eye + head, head + torso, or all three are needed)."""
    axes = {}
    for j in JOINTS:
        got = tuple(a for a in AXES if f"{j}_{a}_deg" in cols
                    and np.isfinite(df[f"{j}_{a}_deg"].to_numpy()).any())
        if got:
            axes[j] = got
    joints = tuple(j for j in JOINTS if j in axes)
    if set(joints) not in ({"eye", "head", "torso"}, {"eye", "head"}, {"head", "torso"}):
        found = ", ".join(joints) if joints else "none"
        raise InputError(f"{source}: measured joints: {found}; calibration needs eye + head, "
                         "head + torso, or eye + head + torso angle columns")
    has_root = "root_yaw_deg" in cols and np.isfinite(df["root_yaw_deg"].to_numpy()).any()
    columns = tuple(f"{j}_{a}_deg" for j in joints for a in axes[j]) + (
        ("root_yaw_deg",) if has_root else ())
    empty = tuple(f"{j}_{a}_deg" for j in JOINTS for a in AXES if f"{j}_{a}_deg" in cols
                  and f"{j}_{a}_deg" not in columns)
    return _Measured(axes=axes, joints=joints, fold="torso" not in joints, has_root=has_root,
                     columns=columns, empty=empty)


def _unmeasured_as_nan(df: pd.DataFrame, cols: list, measured: _Measured) -> None:
    """Adds every channel the table lacks, and blanks every channel that was not measured
    (an axis of an unusable joint, a root yaw with no finite value), as NaN in place."""
    for c in CHANNELS:
        if c not in cols:
            df[c] = np.nan
    for j in JOINTS:  # a joint's axis that was not measured stays NaN (weight 0)
        for a in AXES:
            if f"{j}_{a}_deg" not in measured.columns:
                df[f"{j}_{a}_deg"] = np.nan
    if not measured.has_root:
        df["root_yaw_deg"] = np.nan


def _check_not_radians(df: pd.DataFrame, source: str) -> None:
    """Refuses target angles (five finite values or more) that all lie within +-pi."""
    # a real calibration spans tens of degrees
    tgt = df[["target_yaw_deg", "target_pitch_deg"]].to_numpy()
    fin = np.isfinite(tgt)
    if fin.sum() >= 5:
        span = np.nanmax(np.abs(np.where(fin, tgt, np.nan)))
        if 0 < span <= np.pi + 1e-6:
            raise InputError(f"{source}: target angles span only +-{span:.3g}: they look like "
                             "radians; gazeshare tables use degrees (docs/conventions.md)")


def _subjects(df: pd.DataFrame, source: str, csv: bool) -> None:
    """Makes ``subject`` text in place (a Parquet binary value decoded as UTF-8); refuses
    an empty subject and bytes that are not UTF-8."""
    subj = df["subject"]
    raw_bytes = (subj.map(lambda v: isinstance(v, (bytes, bytearray))).to_numpy(dtype=bool)
                 if subj.dtype == object else np.zeros(len(subj), bool))
    if raw_bytes.any():  # a Parquet binary column: text only if it is UTF-8
        for i in np.flatnonzero(raw_bytes):
            try:
                subj.iloc[i].decode("utf-8")
            except UnicodeDecodeError:
                raise InputError(f"{source}: {_line(df, i, csv)}: column subject is not UTF-8 "
                                 "text") from None
        subj = subj.map(lambda v: v.decode("utf-8") if isinstance(v, (bytes, bytearray))
                        else v)
    bad = subj.isna() | (subj.astype(str).str.strip() == "")
    if bad.any():
        i = int(np.flatnonzero(bad.to_numpy())[0])
        raise InputError(f"{source}: {_line(df, i, csv)}: column subject is empty")
    df["subject"] = id_text(subj)


def id_text(values: pd.Series) -> pd.Series:
    """Ids as text, one spelling per id: spaces around them dropped (a CSV reader turns
    " 7" into the number 7 but keeps " s7" as it is), and whole numbers without a decimal
    point (a CSV column of numbers reads as floats: subject 7 is "7", not "7.0")."""
    if values.dtype.kind == "f" and np.all(np.isfinite(values)) and np.all(
            values == np.round(values)) and np.all(np.abs(values) < 2.0 ** 53):
        return values.astype(np.int64).astype(str)
    return values.astype(str).str.strip()


def _trials(df: pd.DataFrame, source: str, csv: bool) -> None:
    """Makes ``trial`` int64 in place; refuses a trial id that is not a finite integer
    (below 2**53, where a float still holds every integer)."""
    tr = pd.to_numeric(df["trial"], errors="coerce")
    tr = tr.where(np.isfinite(tr.astype(float)) & (tr.abs() < 2.0 ** 53))  # inf: not a trial
    badt = tr.isna() | ~np.isclose(tr.fillna(0.5), np.round(tr.fillna(0.5)))
    if badt.any():
        i = int(np.flatnonzero(badt.to_numpy())[0])
        raise InputError(f"{source}: {_line(df, i, csv)}: column trial: "
                         f"{str(df['trial'].iloc[i])[:30]!r} is not an integer")
    df["trial"] = tr.astype(np.int64)


def _importance(df: pd.DataFrame, cols: list, source: str, csv: bool) -> None:
    """Sets ``importance`` (blank or missing: low) and ``importance_scale`` in place;
    refuses a name that is not low, medium or high."""
    if "importance" in cols:
        imp = df["importance"].astype(object).where(df["importance"].notna(), "low")
        imp = imp.astype(str).str.strip().replace("", "low")
        badi = ~imp.isin(list(IMPORTANCE_SCALE))
        if badi.any():
            i = int(np.flatnonzero(badi.to_numpy())[0])
            raise InputError(f"{source}: {_line(df, i, csv)}: column importance: "
                             f"{imp.iloc[i][:30]!r} is not one of low, medium, high")
        df["importance"] = imp
    else:
        df["importance"] = "low"
    df["importance_scale"] = df["importance"].map(IMPORTANCE_SCALE).astype(float)


def _groups_and_blocks(df: pd.DataFrame, cols: list) -> None:
    """Sets ``group`` in place (the table's, stripped text; else the age band; else
    ``"all"``), adds ``age_years`` as NaN where missing, and makes ``block`` stripped text."""
    if "group" in cols:
        g = df["group"].astype(object)
        df["group"] = g.where(g.notna(), "").astype(str).str.strip()
    elif "age_years" in cols:
        df["group"] = age_band(df["age_years"].to_numpy())
    else:
        df["group"] = "all"
    if "age_years" not in cols:
        df["age_years"] = np.nan
    if "block" in cols:
        b = df["block"]
        f = b.dropna().to_numpy() if b.dtype.kind == "f" else None
        if f is not None and (np.abs(f) < 2.0 ** 53).all() and (f == np.round(f)).all():
            # integer block numbers read as floats (a blank cell makes pandas read the
            # column as float): "1", as in a file without blanks, not "1.0"
            b = b.astype("Int64")
        b = b.astype(object)
        df["block"] = b.where(b.notna(), "").astype(str).str.strip()


def _one_group_per_subject(df: pd.DataFrame, cols: list, source: str, csv: bool) -> None:
    """Refuses a subject in two groups (a per-subject fit pools it toward one of them, a
    per-group fit would split its trials between the two)."""
    first = df.groupby("subject", sort=False)["group"].transform("first")
    other = (df["group"] != first).to_numpy()
    if other.any():
        i = int(np.flatnonzero(other)[0])
        s = df["subject"].iloc[i]
        j = int(np.flatnonzero((df["subject"] == s).to_numpy())[0])
        how = "" if "group" in cols else " (groups from the age_years bands)"
        raise InputError(f"{source}: {_line(df, i, csv)}: subject {s!r} is in group "
                         f"{df['group'].iloc[i]!r} but in {df['group'].iloc[j]!r} on "
                         f"{_line(df, j, csv)}{how}: a subject belongs to one group")
    if "group" in cols and "age_years" in cols:
        # the groups are the table's, but a subject's ages are still in one age band
        band = pd.Series(age_band(df["age_years"].to_numpy()), index=df.index)
        known = df["age_years"].notna()
        first = band.where(known).groupby(df["subject"], sort=False).transform("first")
        other = (known & first.notna() & (band != first)).to_numpy()
        if other.any():
            i = int(np.flatnonzero(other)[0])
            s = df["subject"].iloc[i]
            j = int(np.flatnonzero(((df["subject"] == s) & known).to_numpy())[0])
            raise InputError(f"{source}: {_line(df, i, csv)}: subject {s!r} is "
                             f"{df['age_years'].iloc[i]:g} years old, in age band {band.iloc[i]!r}"
                             f", but {df['age_years'].iloc[j]:g} ({band.iloc[j]!r}) on "
                             f"{_line(df, j, csv)}: a subject's ages lie in one age band")


def _one_target_per_trial(df: pd.DataFrame, source: str, csv: bool) -> None:
    """Refuses a recorded trial whose rows give two target directions (the settled pose is
    compared with one target; two trials numbered alike look like this too)."""
    key = trial_key(df)
    for c in ("target_yaw_deg", "target_pitch_deg"):
        first = df.groupby(key, sort=False)[c].transform("first")  # first finite value
        v = df[c].to_numpy()
        other = np.isfinite(v) & (v != first.to_numpy())
        if other.any():
            i = int(np.flatnonzero(other)[0])
            raise InputError(f"{source}: {_line(df, i, csv)}: column {c}: {v[i]:g}, but "
                             f"{first.iloc[i]:g} earlier in trial {df['trial'].iloc[i]} of "
                             f"subject {df['subject'].iloc[i]!r}: a trial has one target")


def _check_no_repeated_trial(df: pd.DataFrame, source: str, csv: bool) -> None:
    """Refuses an endpoint table in which a trial (of a subject and block) has two rows."""
    dup = df.duplicated(trial_key(df))
    if dup.any():
        i = int(np.flatnonzero(dup.to_numpy())[0])
        blk = f" of block {df['block'].iloc[i]!r}" if "block" in df.columns else ""
        raise InputError(f"{source}: {_line(df, i, csv)}: trial {df['trial'].iloc[i]}"
                         f"{blk} of subject {df['subject'].iloc[i]!r} appears twice")


def _usable_rows(df: pd.DataFrame, kind: str, measured: _Measured, source: str) -> np.ndarray:
    """The rows with finite targets, at least one finite measured angle and (in a
    recording) a finite time; refuses a table, or a subject, with no such row."""
    tgt = df[["target_yaw_deg", "target_pitch_deg"]].to_numpy()
    usable = (np.isfinite(tgt).all(axis=1)
              & np.isfinite(df[list(measured.columns)].to_numpy()).any(axis=1))
    if kind == "recordings":
        usable &= np.isfinite(df["time_s"].to_numpy())
    if not usable.any():
        raise InputError(f"{source}: no row has finite target angles and at least one "
                         "finite measured angle")
    ok_subjects = set(pd.unique(df.loc[usable, "subject"]))
    for s in pd.unique(df["subject"]):
        if s not in ok_subjects:
            raise InputError(f"{source}: subject {s!r} has no trial with finite target and "
                             "measured angles")
    return usable


EMPTY_COLUMNS_NOTE = "columns without a value, fitted as not measured: "
"""How the table's notes begin the line on its empty angle columns (the CLI warns with it)."""


def _notes(measured: _Measured) -> tuple:
    """The report's notes on the table: empty angle columns, the joints not measured."""
    notes = []
    if measured.empty:
        notes.append(EMPTY_COLUMNS_NOTE + ", ".join(measured.empty))
    if measured.fold:
        notes.append("no torso columns: the torso is folded into the head (the measured head "
                     "is head-in-world = head + torso); beta and b3, b4 cannot be separated")
    if "eye" not in measured.joints:
        notes.append("no eye columns (no eye tracker): the eye share is what head + torso "
                     "leave of the target")
    return tuple(notes)


QUALITY_FLAGS = ("lost_samples", "blink", "head_unsettled", "eye_off_centre", "moving_start",
                 "cut_short", "locomotion", "non_upright")
"""The importer's per-trial quality flags (docs/importers.md, ``quality`` column)."""
EXCLUDE_FLAGS = ("lost_samples", "blink", "locomotion", "non_upright")
"""Flags that leave a trial out of the calibration by default: the settled or the
start pose was averaged over gaps in the gaze signal, or the eye was lost during
the movement itself, so the measured eye/head split is not trustworthy; or the
shift was made while walking (the pelvis turns with the gaze, which the model's
"root turns only beyond b4" does not describe) or not upright. The other
flags describe how far a trial is from the paper's protocol (head not settled,
eye off centre, body already moving, recording ending early); such trials are
kept and counted in the report."""


def parse_flags(text) -> tuple:
    """``"lost_samples,blink"`` (or ``"none"``/``""``) -> a tuple of known flags."""
    if text is None:
        return EXCLUDE_FLAGS
    if isinstance(text, str):
        items = [t.strip() for t in text.split(",") if t.strip()]
    else:
        items = [str(t).strip() for t in text]
    if items in ([], ["none"]):
        return ()
    for t in items:
        if t not in QUALITY_FLAGS:
            raise InputError(f"--exclude-flags: unknown quality flag {t!r} (known: "
                             f"{', '.join(QUALITY_FLAGS)}, or none)")
    return tuple(dict.fromkeys(items))


def _check_quality(df: pd.DataFrame, cols: list, source: str, csv: bool) -> None:
    """Refuses a ``quality`` flag that is not one of :data:`QUALITY_FLAGS` (a misspelt
    ``locomotion`` would keep a trial the flag should leave out)."""
    if "quality" not in cols:
        return
    for i, flags in enumerate(_flag_sets(df["quality"])):
        unknown = sorted(flags - set(QUALITY_FLAGS))
        if unknown:
            raise InputError(f"{source}: {_line(df, i, csv)}: column quality: unknown flag "
                             f"{unknown[0]!r} (known: {', '.join(QUALITY_FLAGS)}, or ok)")


def _flag_sets(quality: pd.Series):
    q = quality.astype(object).where(quality.notna(), "ok").astype(str)
    return [set(f for f in x.split(";") if f and f != "ok") for x in q]


def quality_filter(endpoints: pd.DataFrame, exclude=EXCLUDE_FLAGS):
    """Split an endpoint table with a ``quality`` column by its flags.

    Returns ``(kept, summary)``: the trials with none of the ``exclude`` flags, and a
    JSON-ready dict: ``trials`` (all), ``used``, ``excluded``, ``exclude_flags``,
    ``excluded_by_flag`` (trials left out carrying each excluding flag; a trial can
    carry several), ``kept_flags`` (flag -> used trials carrying it) and
    ``subjects_without_trials`` (subjects all of whose trials were left out: they
    are dropped). A table without ``quality`` is returned whole with an empty
    summary.
    """
    if "quality" not in endpoints.columns:
        return endpoints, {}
    flags = _flag_sets(endpoints["quality"])
    exclude = tuple(exclude)
    bad = np.array([bool(f & set(exclude)) for f in flags], dtype=bool)
    kept = endpoints.loc[~bad].reset_index(drop=True)
    by_flag = {f: int(sum(f in s for s, b in zip(flags, bad) if b)) for f in exclude}
    kept_flags = {}
    for s, b in zip(flags, bad):
        if not b:
            for f in sorted(s):
                kept_flags[f] = kept_flags.get(f, 0) + 1
    subj = endpoints["subject"].astype(str)
    gone = sorted(set(subj) - set(subj[~bad]))
    per_subject = {}
    for s_id in pd.unique(subj):
        m = (subj == s_id).to_numpy()
        per_subject[str(s_id)] = {"trials": int(m.sum()), "used": int((m & ~bad).sum())}
    summary = {"trials": int(len(endpoints)), "used": int((~bad).sum()),
               "excluded": int(bad.sum()), "exclude_flags": list(exclude),
               "excluded_by_flag": by_flag, "kept_flags": kept_flags,
               "subjects_without_trials": gone, "per_subject": per_subject}
    return kept, summary


def age_band(age_years, bands=AGE_BANDS) -> np.ndarray:
    """Group names for ages (``""`` where the age is missing or outside every band)."""
    age = np.asarray(age_years, dtype=float)
    out = np.full(age.shape, "", dtype=object)
    for name, lo, hi in bands:
        out[(age >= lo) & (age < hi)] = name
    return out


def settled_endpoints(recordings: pd.DataFrame, *, window_s: float = 0.3,
                      velocity_threshold_deg_s: float = 10.0):
    """Endpoint rows (one per settled trial) from a checked recording table.

    Returns ``(endpoints, n_unsettled)``; see the module docstring for the rule.
    """
    rec = recordings.sort_values(["subject", "trial", "time_s"], kind="stable")
    keys = ["subject", "trial"]
    t_end = rec.groupby(keys, sort=False)["time_s"].transform("max").to_numpy()
    t = rec["time_s"].to_numpy()
    win = rec.loc[t >= t_end - window_s].copy()
    t_end_w = t_end[t >= t_end - window_s]
    win["_half"] = (win["time_s"].to_numpy() >= t_end_w - window_s / 2).astype(np.int8)
    chans = list(CHANNELS)
    med = win.groupby(keys + ["_half"], sort=False)[chans].median()
    trials = win.groupby(keys, sort=False).size().index
    # a trial with samples in only one half of its window (one time stamp repeated, or a
    # trial shorter than half the window) cannot show that it settled: counted as moving
    rows = win.groupby(keys + ["_half"], sort=False).size()
    first, second = (med.xs(h, level="_half").reindex(trials)
                     if h in rows.index.get_level_values("_half")
                     else pd.DataFrame(np.nan, index=trials, columns=chans) for h in (0, 1))
    one_half = (rows.unstack("_half").reindex(index=trials, columns=[0, 1]).isna()
                .any(axis=1).to_numpy())
    tol = velocity_threshold_deg_s * window_s / 2
    moving = (np.abs(second.to_numpy() - first.to_numpy()) > tol).any(axis=1) | one_half
    pose = win.groupby(keys, sort=False)[chans].median().reindex(first.index)
    # Referenced to the rest pose: the median before the target onset, where recorded.
    pre = rec.loc[t < 0]
    if len(pre):
        base = pre.groupby(keys, sort=False)[chans].median()
        n_pre = pre.groupby(keys, sort=False)[chans].count()
        base = base.where(n_pre >= 2).reindex(first.index).fillna(0.0)
        pose = pose - base
    settled_idx = first.index[~moving]
    # the start pose repeats on every sample of a trial (the importer's layout): the
    # eye-range model's input travels with the endpoint
    meta_cols = [c for c in ("target_yaw_deg", "target_pitch_deg", "age_years", "group",
                             "importance", "importance_scale", "block", *START_COLUMNS)
                 if c in rec.columns]
    meta = rec.groupby(keys, sort=False)[meta_cols].first()
    out = pd.concat([meta.loc[settled_idx], pose.loc[settled_idx]], axis=1).reset_index()
    return out, int(moving.sum())
