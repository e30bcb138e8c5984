"""Salient360 raw gaze CSVs (seated 360-degree video viewing in an HMD, Unity).

Two layouts:

- dynamic (``oculoTS, unityTS, currFrame, ..., cam_pitch, cam_yaw, cam_roll, ...,
  meanGazeDir.x/y/z, ..., binPor.x, binPor.y, Lval, Rval``): the head (``cam_*``,
  Unity Euler degrees wrapped to 0..360) updates at the render rate (~89 Hz) and
  repeats between updates; eye samples every ~4 ms. The last two fields are run
  together (``666.5324True``), so data rows have one field fewer than the header.
- static (``OcutimeStamp, UnityTimeStamp, ..., cameraRotation.x/y/z/w, ...,
  left/rightEyeDirection.x/y/z, valL, valR``): head as a Unity quaternion.

Unity is left-handed with x right, y up, z forward. Eye-in-head from a gaze
direction (x, y, z): ``yaw = atan2(-x, z)`` (positive left), ``pitch = atan2(y,
hypot(x, z))``. Head-in-world: Unity's yaw is positive to the right and its pitch
positive downward, so ``head_yaw_deg = -unwrap(cam_yaw)`` and ``head_pitch_deg =
-wrap(cam_pitch)``. No torso is measured: head is head-in-world.
"""

from __future__ import annotations

import csv
import io
import re
from pathlib import Path

import numpy as np
import pandas as pd

from gazeshare.errors import InputError
from gazeshare._io import clip, decode_utf8, one_line, quote, read_input_bytes

from ._common import (
    RECORDING_MAX_BYTES,
    Recording,
    Stream,
    check_degrees,
    check_time,
    clean_subject,
    find_column,
    numeric_column,
)
from ._rotation import direction_yaw_pitch_deg, quaternion_matrix, unwrap_deg, wrap_deg



MAX_VECTOR = 1e6
"""Largest component of a direction or quaternion read (they are unit vectors, written in any
scale: beyond it a value is an overflow or a corrupt field)."""

def _unity_yaw_pitch(x, y, z):
    # Unity: x right, y up, z forward -> (forward, left, up) = (z, -x, y)
    yaw, pitch = direction_yaw_pitch_deg(z, -x, y)
    bad = ~(np.isfinite(x) & np.isfinite(y) & np.isfinite(z)) | (
        np.abs(x) + np.abs(y) + np.abs(z) < 1e-9
    )
    yaw[bad] = np.nan
    pitch[bad] = np.nan
    return yaw, pitch


def read_salient360(path, *, subject=None, check_units=True) -> Recording:
    """Read a Salient360 raw gaze CSV (dynamic or static layout)."""
    path = Path(path)
    raw = read_input_bytes(path, what="a Salient360 CSV", max_bytes=RECORDING_MAX_BYTES)
    if not raw.strip():
        raise InputError(f"{one_line(path)}: file is empty")
    text = decode_utf8(raw, one_line(path))
    _no_quotes(path, text)
    first, _, rest = text.partition("\n")
    header = [h.strip() for h in first.strip().split(",")]
    seen = set()
    for h in header:
        if h in seen:
            raise InputError(f"{one_line(path)}: line 1: column {h[:40]!r} appears twice")
        seen.add(h)
    if len(header) < 10:
        for sep, name in ((";", "semicolons"), ("\t", "tabs")):
            if first.count(sep) >= 9:
                raise InputError(f"{path}: line 1: fields are separated by {name}, expected commas")
        raise InputError(f"{path}: line 1: not a Salient360 header ({first[:60]!r})")
    if not rest.strip():
        raise InputError(f"{path}: no data rows after the header (empty stream)")
    df = _table(path, header, rest)
    folded = [h.lower() for h in header]
    if "cam_yaw" in folded:
        eye, head, notes = _dynamic(path, df, check_units)
    elif "camerarotation.w" in folded:
        eye, head, notes = _static(path, df)
    else:
        raise InputError(
            f"{path}: line 1: neither the dynamic (cam_yaw) nor the static (cameraRotation.w) Salient360 layout"
        )
    return Recording(
        subject=subject or clean_subject(path),
        streams=(eye, head),
        head_reference="world",  # no torso is measured
        source=str(path),
        notes=notes,
        format="salient360",
    )


def _no_quotes(path, text: str) -> None:
    """Salient360 files hold plain numbers and True/False: a double quote means another
    kind of CSV, whose quoted commas would not split as the fields are counted here."""
    at = text.find('"')
    if at < 0:
        return
    line = text.count("\n", 0, at) + 1
    start = text.rfind("\n", 0, at) + 1
    end = text.find("\n", at)
    row = text[start:end if end >= 0 else len(text)].rstrip("\r")
    shown = repr(clip(row[max(0, at - start - 20):], 40))
    raise InputError(f"{one_line(path)}: line {line}: a quoted field ({shown}); Salient360 "
                     "rows are plain numbers and True/False separated by commas")


def _table(path, header, body):
    """Rows as a DataFrame with the header's columns; repairs the run-together fields.

    Each data row must have either all the header's fields or one fewer with the
    last two run together (``666.5324True,True``); anything else is refused with its
    line number (a truncated copy, a wrong delimiter further down).
    """
    n = len(header)
    lines = body.splitlines()
    while lines and not lines[-1].strip():
        lines.pop()
    counts = np.fromiter((ln.count(",") + 1 for ln in lines), dtype=int, count=len(lines))
    bad = (counts != n) & (counts != n - 1)
    if bad.any():
        i = int(np.argmax(bad))
        trunc = " (the file looks truncated)" if i == len(lines) - 1 else ""
        raise InputError(f"{path}: line {i + 2}: row has {counts[i]} fields, header has {n}{trunc}")
    short = counts == n - 1
    if short.any():
        # split 'numberTrue' / 'numberFalse' in the second-to-last field
        s = pd.Series(lines)
        glued = s[short].str.replace(r",([^,]*?)(True|False),([^,]*)$", r",\1,\2,\3", regex=True)
        still = glued.str.count(",") + 1 != n
        if still.any():
            i = int(np.flatnonzero(short)[np.argmax(still.to_numpy())])
            raise InputError(
                f"{path}: line {i + 2}: row has {n - 1} fields and no run-together "
                "'numberTrue/False' field to split (the file looks truncated or damaged)"
            )
        s[short] = glued
        lines = s.tolist()
    # A last line cut in the middle of a number still has n-1 fields but fails above;
    # one cut inside the bools is caught by the bool check below.
    try:
        df = pd.read_csv(
            io.StringIO("\n".join(lines)), header=None, names=header, engine="c", dtype=str,
            quoting=csv.QUOTE_NONE,  # as the fields were counted
        )
    except (ValueError, pd.errors.ParserError) as exc:  # e.g. a quote never closed
        where = re.search(r"row (\d+)", str(exc))
        line = f"line {int(where.group(1)) + 2}: " if where else ""
        raise InputError(f"{one_line(path)}: {line}not a valid CSV row "
                         f"({one_line(str(exc).split('. ', 1)[-1])[:80]})") from None
    return df


def _bools(df, column, path):
    v = df[column].fillna("").astype(str).str.strip()  # a missing field: NaN
    ok = v.isin(["True", "False", "true", "false"])
    if not ok.all():
        i = int(np.argmin(ok.to_numpy()))
        trunc = " (the file looks truncated)" if i == len(df) - 1 else ""
        raise InputError(
            f"{one_line(path)}: line {i + 2}: column {quote(column, 40)}: "
            f"{quote(v.iloc[i], 20)} is not True/False{trunc}"
        )
    return v.isin(["True", "true"]).to_numpy()


def _ocular_time_s(ocular, unity_ms, path, column):
    """The eye clock in seconds; its unit (ns or us) is read off the Unity clock (ms)."""
    t = check_time(ocular, path, column)
    span_o = t[-1] - t[0]
    span_u = float(np.nanmax(unity_ms) - np.nanmin(unity_ms))
    if span_u > 0 and span_o > 0:
        ratio = span_o / (span_u * 1e-3)
        scale = min((1e9, 1e6, 1e3, 1.0), key=lambda s: abs(np.log10(ratio / s)))
    else:
        scale = 1e9 if np.median(np.diff(t)) > 1e5 else 1e6
    return (t - t[0]) / scale, scale


def _dynamic(path, df, check_units=True):
    """Eye and head streams and the notes of the dynamic layout."""
    col = lambda *a, **k: find_column(df.columns, *a, path=path, **k)  # noqa: E731
    c_o, c_u = col("oculoTS"), col("unityTS")
    unity = numeric_column(df, c_u, path)
    t, scale = _ocular_time_s(numeric_column(df, c_o, path), unity, path, c_o)
    c_yaw, c_pitch = col("cam_yaw"), col("cam_pitch")
    cam_yaw = numeric_column(df, c_yaw, path, allow_empty=False, limit=360.0)
    cam_pitch = numeric_column(df, c_pitch, path, allow_empty=False, limit=360.0)
    check_degrees(cam_yaw, path, c_yaw, wrapped=True, enabled=check_units)
    gx, gy, gz = (numeric_column(df, col(f"meanGazeDir.{a}"), path, limit=MAX_VECTOR)
                  for a in "xyz")
    lval = _bools(df, col("Lval"), path)
    rval = _bools(df, col("Rval"), path)
    eye_yaw, eye_pitch = _unity_yaw_pitch(gx, gy, gz)
    lost = ~(lval | rval)
    eye_yaw[lost] = np.nan
    eye_pitch[lost] = np.nan
    # The head repeats between render updates: keep the first row of each update.
    new = np.r_[True, (np.diff(cam_yaw) != 0) | (np.diff(cam_pitch) != 0)]
    head_t = t[new]
    head_yaw = -unwrap_deg(cam_yaw[new])
    head_pitch = -wrap_deg(cam_pitch[new])
    eye = Stream("eye", t, {"eye_yaw_deg": eye_yaw, "eye_pitch_deg": eye_pitch}, str(path),
                 clock="ocular")
    head = Stream(
        "head", head_t, {"head_yaw_deg": head_yaw, "head_pitch_deg": head_pitch}, str(path),
        clock="ocular",
    )
    notes = (
        f"Salient360 dynamic layout {path.name}: eye {len(t)} samples ({eye.rate_hz:.0f} Hz), "
        f"head {len(head_t)} render updates ({head.rate_hz:.0f} Hz) on the eye clock "
        f"(oculoTS in {'ns' if scale == 1e9 else 'us' if scale == 1e6 else 'ms'}); head-in-world "
        "(no torso); eye-in-head from meanGazeDir; sphere_yaw (video rotation) not used",
    )
    return eye, head, notes


def _static(path, df):
    """Eye and head streams and the notes of the static layout."""
    col = lambda *a, **k: find_column(df.columns, *a, path=path, **k)  # noqa: E731
    c_o, c_u = col("OcutimeStamp"), col("UnityTimeStamp")
    unity = numeric_column(df, c_u, path)
    t, scale = _ocular_time_s(numeric_column(df, c_o, path), unity, path, c_o)
    q = [numeric_column(df, col(f"cameraRotation.{a}"), path, allow_empty=False, limit=MAX_VECTOR)
         for a in "wxyz"]
    r = quaternion_matrix(*q)
    fwd = r[:, :, 2]  # the camera's forward (+z) in the world
    head_yaw, head_pitch = _unity_yaw_pitch(fwd[:, 0], fwd[:, 1], fwd[:, 2])
    head_yaw = unwrap_deg(head_yaw)
    dirs = []
    for side in ("left", "right"):
        dirs.append([numeric_column(df, col(f"{side}EyeDirection.{a}"), path, limit=MAX_VECTOR)
                     for a in "xyz"])
    vl = _bools(df, col("valL"), path)
    vr = _bools(df, col("valR"), path)
    dl, dr = np.array(dirs[0]), np.array(dirs[1])
    # an invalid eye's direction may be empty: never let it into the mean
    mean = np.where(vl & vr, 0.5 * (dl + dr), np.where(vl, dl, np.where(vr, dr, np.nan)))
    eye_yaw, eye_pitch = _unity_yaw_pitch(*mean)
    eye = Stream("eye", t, {"eye_yaw_deg": eye_yaw, "eye_pitch_deg": eye_pitch}, str(path),
                 clock="ocular")
    new = np.r_[True, np.any(np.diff(np.stack(q), axis=1) != 0, axis=0)]
    head = Stream(
        "head",
        t[new],
        {"head_yaw_deg": head_yaw[new], "head_pitch_deg": head_pitch[new]},
        str(path),
        clock="ocular",
    )
    notes = (
        f"Salient360 static layout {path.name}: {len(t)} eye samples ({eye.rate_hz:.0f} Hz), "
        f"{int(new.sum())} head updates; head from "
        "cameraRotation (Unity quaternion), eye-in-head from the mean of the valid eyes' "
        "directions; torsoRotation is constant in these files and is not used",
    )
    return eye, head, notes
