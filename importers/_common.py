"""Shared pieces of the readers: the stream container, CSV reading with one-line
errors, case-insensitive column lookup and the radians-where-degrees check."""

from __future__ import annotations

import contextlib
import dataclasses
import io
import os
import re
from pathlib import Path

import numpy as np
import pandas as pd

from gazeshare.errors import InputError
from gazeshare._io import check_row_lengths, decode_utf8, header_line, one_line, quote, \
    read_input_bytes, unique_names
from gazeshare.model import CHANNELS, MAX_ANGLE_DEG

RECORDING_MAX_BYTES = 4 << 30
"""Recordings larger than this are refused before they are read."""

ANGLE_COLUMNS = CHANNELS
"""The angle columns of the measurement tables: the measured channels,
:data:`gazeshare.model.CHANNELS` (root is whole-body yaw)."""
# Per-sample pose context some readers add (not angles of the chain): the body's
# walking speed in leg lengths per second (BVH root translation) and the tilt of the
# body's (BVH pelvis/chest) or head's (IMU) up axis from the vertical, degrees.
AUX_COLUMNS = ("walk_speed_leg_s", "tilt_deg")


@dataclasses.dataclass(frozen=True)
class Stream:
    """One device's samples on its own clock.

    ``time_s`` is seconds on the device clock (any origin, increasing);
    ``angles`` maps table column names (``eye_yaw_deg`` ...) to arrays of the same
    length, degrees in gazeshare's conventions, NaN where a sample was lost (and may hold
    the pose context of ``AUX_COLUMNS``). ``clock`` names the clock the timestamps
    come from: streams with the same clock need no clock alignment (default: each
    stream its own clock).
    """

    name: str
    time_s: np.ndarray
    angles: dict
    source: str = ""
    clock: str = ""

    @property
    def clock_id(self) -> str:
        return self.clock or self.name

    @property
    def rate_hz(self) -> float:
        dt = np.diff(self.time_s)
        dt = dt[dt > 0]
        return float(1.0 / np.median(dt)) if dt.size else float("nan")


@dataclasses.dataclass(frozen=True)
class Recording:
    """What a reader returns: the streams of one recording session and what they mean.

    ``epoch_ns`` is the device timestamp (ns) at ``time_s == 0`` where the device
    has an absolute clock (Pupil's UTC nanoseconds), else None.
    ``head_reference`` is ``"torso"`` when ``head_*`` is head-on-torso (mocap with a
    torso) or ``"world"`` when it is head-in-world (eye+head recordings, no torso
    measured). ``notes`` are plain sentences for the report (sources, assumptions).
    """

    subject: str
    streams: tuple
    head_reference: str
    source: str
    notes: tuple = ()
    format: str = ""
    epoch_ns: int | None = None  # device time of time_s == 0, for clock sidecars
    blinks: tuple | None = None
    """``(start_s, end_s)`` arrays of the blinks the file marks, on its streams' clock;
    None when it marks none (an XDF file's blink markers)."""


@contextlib.contextmanager
def library_read(path, what: str):
    """A third-party parser reading a user's file (pyxdf, scipy.io): what it raises on a
    damaged file comes in many kinds (ValueError, IndexError, UnboundLocalError, zlib and
    struct errors), so any of them is the file's refusal, in one line naming the kind."""
    try:
        yield
    except InputError:
        raise
    except Exception as exc:  # noqa: BLE001 - see the docstring
        raise InputError(f"{path}: cannot read as {what} ({type(exc).__name__}: "
                         f"{quote(exc)})") from None


def clean_subject(path) -> str:
    stem = Path(path).stem if not Path(path).is_dir() else Path(path).name
    return re.sub(r"[^A-Za-z0-9_.-]+", "_", stem) or "subject"


def canon(name: str) -> str:
    """Column name folded for matching: lower case, units and punctuation dropped."""
    name = str(name).strip().lower()
    name = re.sub(r"\[[^\]]*\]|\([^)]*\)", "", name)
    return re.sub(r"[^a-z0-9]+", "", name)


def find_column(columns, *aliases, required=True, path="", what=None):
    """The first column whose folded name equals one of ``aliases`` (folded too). Two
    columns that fold alike (``azimuth [deg]`` and ``AZIMUTH [deg]``) are refused where one
    is looked for, and so is a column whose unit in brackets is not the alias's
    (``azimuth [rad]`` where ``azimuth [deg]`` is read)."""
    folded = {}
    for c in columns:
        folded.setdefault(canon(c), []).append(c)
    for alias in aliases:
        hits = folded.get(canon(alias))
        if hits:
            if len(hits) > 1:
                raise InputError(f"{path}: line 1: columns {hits[0]!r} and {hits[1]!r} are one "
                                 "column (names are matched without case and unit): keep one")
            want, got = _unit(alias), _unit(hits[0])
            if want and got and want != got:
                raise InputError(f"{path}: line 1: column {hits[0]!r} is in {got}, expected "
                                 f"{want} ({alias!r})")
            return hits[0]
    if required:
        raise InputError(
            f"{path}: no column {what or aliases[0]!r} (looked for {', '.join(map(repr, aliases))}; "
            f"header has {', '.join(map(str, list(columns)[:12]))}{' ...' if len(columns) > 12 else ''})"
        )
    return None


def _unit(name) -> str:
    """The unit in a column name's brackets (``"timestamp [ns]"`` -> ``"ns"``), lower case."""
    m = re.search(r"\[([^\]]*)\]\s*$", str(name))
    return m.group(1).strip().lower() if m else ""


def read_csv_checked(path, *, min_columns=2, comment=None, dtype=None) -> pd.DataFrame:
    """Read a comma-separated file with one-line errors for the usual breakage.

    Empty file, header-only file, a different delimiter (``;`` or tab), a column named
    twice, and a last line cut short (a truncated copy) are reported with the file and line.
    """
    path = Path(path)
    raw = read_input_bytes(path, what="a CSV file", max_bytes=RECORDING_MAX_BYTES)
    if not raw or raw.isspace():
        raise InputError(f"{one_line(path)}: file is empty")
    decode_utf8(raw, one_line(path))  # refuses what is not UTF-8, naming the line
    # pandas parses the bytes (no second copy as str); the checks below look at the ends only
    body = raw[3:] if raw.startswith(b"\xef\xbb\xbf") else raw
    first = header_line(body)
    if first.count(",") + 1 < min_columns:
        for sep, name in ((";", "semicolons"), ("\t", "tabs"), ("|", "bars")):
            if first.count(sep) + 1 >= min_columns:
                raise InputError(f"{path}: line 1: fields are separated by {name}, expected commas")
        raise InputError(f"{path}: line 1: expected a comma-separated header, got {quote(first)}")
    import csv

    unique_names(next(csv.reader([first])), f"{one_line(path)}: line 1")
    try:
        df = pd.read_csv(io.BytesIO(body), encoding="utf-8", comment=comment, dtype=dtype,
                         low_memory=False)
    except pd.errors.ParserError as exc:
        m = re.search(r"line (\d+)", str(exc))
        where = f"line {m.group(1)}: " if m else ""
        raise InputError(f"{path}: {where}{str(exc).splitlines()[0]}") from None
    if len(df) == 0:
        raise InputError(f"{path}: no data rows after the header (empty stream)")
    check_row_lengths(body, len(df.columns), one_line(path), comment=comment)
    return df


def _overflows(v: int) -> bool:
    try:
        float(v)
    except OverflowError:
        return True
    return False


def numeric_column(df, column, path, *, allow_empty=True, limit=None) -> np.ndarray:
    """A column as float, naming the first row that is not a number (an empty cell or
    ``nan`` is a lost sample; ``inf`` and anything but a plain decimal number are refused);
    ``limit``: the largest magnitude a value may have (an angle's range)."""
    raw = df[column]
    if raw.dtype.kind == "b":
        raise InputError(f"{path}: column {column!r} holds true/false, expected numbers")
    try:
        values = pd.to_numeric(raw, errors="coerce").to_numpy(dtype=float)
    except OverflowError:  # an integer of hundreds of digits: beyond any float
        i = next(k for k, v in enumerate(raw) if isinstance(v, int) and _overflows(v))
        raise InputError(f"{path}: line {i + 2}: column {column!r}: {quote(str(raw.iloc[i]))} "
                         "is not a finite number") from None
    if np.isinf(values).any():
        i = int(np.argmax(np.isinf(values)))
        raise InputError(f"{path}: line {i + 2}: column {column!r}: {quote(raw.iloc[i])} is "
                         "not a finite number")
    bad = np.isnan(values) & raw.notna().to_numpy()
    if raw.dtype == object:
        bad &= raw.astype(str).str.strip().ne("").to_numpy()
    if bad.any():
        i = int(np.argmax(bad))
        raise InputError(
            f"{path}: line {i + 2}: column {column!r}: {quote(raw.iloc[i])} is not a number"
        )
    if not allow_empty and not np.isfinite(values).any():
        raise InputError(f"{path}: column {column!r} has no values (empty stream)")
    if limit is not None:
        out = np.abs(values) > limit  # NaN (lost) is not beyond
        if out.any():
            i = int(np.argmax(out))
            raise InputError(f"{path}: line {i + 2}: column {column!r}: {quote(raw.iloc[i])} is "
                             f"beyond +-{limit:g}, the column's range")
    return values


def check_degrees(values, path, column, *, wrapped=False, enabled=True) -> None:
    """Refuse a column that holds radians where degrees are expected.

    Radians are recognised when every finite value fits in [-pi, pi] (or [0, 2 pi]
    for a wrapped 0..360 column) while the values still move over more than 0.2:
    in degrees that would be a recording that never moves by more than 6 degrees,
    in radians it is a normal range of motion.
    """
    if not enabled:
        return
    v = np.asarray(values, dtype=float)
    v = v[np.isfinite(v)]
    if v.size < 20:
        return
    limit = 2 * np.pi if wrapped else np.pi
    lo, hi = float(v.min()), float(v.max())
    if (-np.pi * 1.001 <= lo) and hi <= limit * 1.001 and (hi - lo) > 0.2:
        raise InputError(
            f"{path}: column {column!r} looks like radians, not degrees (all values within "
            f"{lo:.2f}..{hi:.2f}, a range of {np.degrees(hi - lo):.0f} deg if radians): "
            "convert it to degrees (or pass check_units=False / --no-units-check if it is degrees)"
        )


def check_time(time_s, path, column) -> np.ndarray:
    t = np.asarray(time_s, dtype=float)
    ok = np.isfinite(t)
    if not ok.any():
        raise InputError(f"{path}: column {column!r} has no timestamps (empty stream)")
    if not ok.all():
        i = int(np.argmin(ok))
        raise InputError(f"{path}: line {i + 2}: column {column!r}: timestamp is missing")
    d = np.diff(t)
    if (d < 0).any():
        i = int(np.argmax(d < 0)) + 1
        raise InputError(
            f"{path}: line {i + 2}: column {column!r}: timestamp goes backwards "
            f"({float(t[i - 1])!r} then {float(t[i])!r})"
        )
    return t


def file_size(path) -> int:
    return os.stat(path).st_size
