"""Pupil Labs exports.

Neon / Invisible (Pupil Cloud or Neon Player "raw data" export):

- ``gaze.csv``: ``timestamp [ns]``, ``azimuth [deg]``, ``elevation [deg]`` (gaze in
  the head-fixed scene camera = eye-in-head), ``worn``, ``blink id``. Pupil's
  azimuth is positive to the RIGHT: ``eye_yaw_deg = -azimuth``; elevation is
  positive up: ``eye_pitch_deg = elevation``. Samples inside a blink (``blink id``
  set) or not worn (``worn == 0``) are lost (NaN).
- ``imu.csv``: ``timestamp [ns]``, ``gyro x/y/z [deg/s]``, ``pitch [deg]``, ``roll
  [deg]``, ``yaw [deg]``, ``quaternion w/x/y/z``; head orientation in the world.
  ``head_pitch_deg = pitch``. ``head_yaw_deg = yaw`` where the file has yaw (Neon,
  magnetometer-fused; assumed counter-clockwise seen from above, i.e. positive
  LEFT: flip with ``imu_yaw_sign=-1``). Pupil Invisible has no yaw (the columns are
  empty): head yaw is then integrated from the gyro about the world vertical,
  tilt-compensated by the pitch, in the IMU frame x right, y down, z forward
  (``yaw rate = w . up``, ``up = (0, -cos pitch, sin pitch)``); it drifts, which is
  harmless for the short per-shift changes the segmentation uses, and the
  recording's notes say so.
- Column names are matched case-insensitively and without their units, so
  ``Timestamp [ns]`` and ``timestamp [ns]`` are the same column.

Pupil Core (Pupil Player export):

- ``gaze_positions.csv``: ``gaze_timestamp`` (seconds, Pupil time), ``confidence``,
  ``gaze_normal0_x/y/z`` and ``gaze_normal1_x/y/z`` (binocular: averaged) or
  ``gaze_point_3d_x/y/z``, in the world-camera frame (x right, y down, z forward):
  ``eye_yaw_deg = atan2(-x, z)``, ``eye_pitch_deg = atan2(-y, hypot(x, z))``.
  Confidence below ``min_confidence`` (0.6) is lost.
- ``head_pose_tracker_poses.csv``: ``timestamp``, ``rotation_x/y/z`` (Rodrigues
  vector, radians, the camera's pose in the marker frame). Head-in-world is the
  camera's forward axis relative to the first valid pose (the marker frame has no
  known up), so it is head-in-world relative to the recording start.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from gazeshare.errors import InputError

from ._common import (
    Recording,
    Stream,
    check_degrees,
    check_time,
    clean_subject,
    find_column,
    numeric_column,
    read_csv_checked,
)
from ._rotation import direction_yaw_pitch_deg, rotvec_matrix, unwrap_deg


MAX_RATE_DEG_S = 1e4
"""Largest gyro rate read (deg/s): a head turns at some hundreds."""


def _ns_column(df, column, path):
    """Nanosecond timestamps as int64 (float64 would round UTC nanoseconds to 256 ns)."""
    raw = df[column]
    if raw.dtype.kind in "iu":
        t = raw.to_numpy(dtype=np.int64)
        d = np.diff(t)
        if (d < 0).any():
            i = int(np.argmax(d < 0)) + 1
            raise InputError(
                f"{path}: line {i + 2}: column {column!r}: timestamp goes backwards ({t[i - 1]} then {t[i]})"
            )
        return t
    return check_time(numeric_column(df, column, path), path, column).astype(np.int64)


def read_neon_blinks(folder):
    """``(start_s, end_s)`` of the blinks in a Neon/Invisible export's ``blinks.csv``
    (``start timestamp [ns]``, ``end timestamp [ns]``), in seconds from the first sample of
    its ``gaze.csv``; None when the folder has no blinks.csv. Read as the gaze is: the same
    strict CSV, integer nanoseconds, units checked; blinks in order, each ending after it
    starts, none before the recording."""
    folder = Path(folder)
    if folder.is_file():
        folder = folder.parent
    path, gaze = folder / "blinks.csv", folder / "gaze.csv"
    if not (path.is_file() and gaze.is_file()):
        return None
    import pandas as pd

    # the clock's start only: the gaze file itself is read (and checked) with the recording
    g = pd.read_csv(gaze, nrows=1)
    t0 = _ns_column(g, find_column(g.columns, "timestamp [ns]", "timestamp", path=gaze), gaze)[0]
    b = read_csv_checked(path, min_columns=2)
    col = lambda *a: find_column(b.columns, *a, path=path)  # noqa: E731
    c_s, c_e = col("start timestamp [ns]"), col("end timestamp [ns]")
    start, end = _ns_column(b, c_s, path), _ns_column(b, c_e, path)
    bad = np.flatnonzero(end < start)
    if len(bad):
        raise InputError(f"{path}: line {int(bad[0]) + 2}: the blink ends before it starts")
    early = np.flatnonzero(start < t0 - 1_000_000_000)
    if len(early):
        raise InputError(f"{path}: line {int(early[0]) + 2}: the blink starts "
                         f"{(t0 - int(start[early[0]])) * 1e-9:.4g} s before the first gaze "
                         f"sample of {gaze.name}: it is not this recording's")
    return (start - t0) * 1e-9, (end - t0) * 1e-9


def _locate(gaze_path, other_path, gaze_name, other_name):
    """``(gaze file, companion file or None)`` of an export given as its folder or its
    gaze CSV; the companion defaults to the file ``other_name`` beside the gaze CSV."""
    gaze_path = Path(gaze_path)
    if gaze_path.is_dir():
        folder = gaze_path
        found = {}
        for c in folder.iterdir():
            low = c.name.lower()
            for key, pat in (("gaze", gaze_name), ("other", other_name)):
                if (low == pat or low.endswith(pat)) and key not in found:
                    found[key] = c
        if "gaze" not in found:
            raise InputError(f"{folder}: no {gaze_name} in this folder")
        gaze_path = found["gaze"]
        other_path = other_path or found.get("other")
    if other_path is None and (gaze_path.parent / other_name).exists():
        other_path = gaze_path.parent / other_name
    return gaze_path, other_path


def read_neon(
    gaze_path, imu_path=None, *, subject=None, imu_yaw_sign=1.0, check_units=True
) -> Recording:
    """Read a Neon / Invisible ``gaze.csv`` (and ``imu.csv``; found beside gaze.csv when not given)."""
    gaze_path, imu_path = _locate(gaze_path, imu_path, "gaze.csv", "imu.csv")
    g = read_csv_checked(gaze_path, min_columns=3)
    col = lambda df, p, *a, **k: find_column(df.columns, *a, path=p, **k)  # noqa: E731
    c_t = col(g, gaze_path, "timestamp [ns]", "timestamp")
    t = _ns_column(g, c_t, gaze_path)
    c_az = col(g, gaze_path, "azimuth [deg]", "azimuth")
    c_el = col(g, gaze_path, "elevation [deg]", "elevation")
    az = numeric_column(g, c_az, gaze_path, allow_empty=False, limit=180.0)
    el = numeric_column(g, c_el, gaze_path, allow_empty=False, limit=90.0)
    check_degrees(az, gaze_path, c_az, enabled=check_units)
    check_degrees(el, gaze_path, c_el, enabled=check_units)
    lost = np.zeros(len(g), dtype=bool)
    c_blink = col(g, gaze_path, "blink id", required=False)
    if c_blink is not None:
        lost |= g[c_blink].notna().to_numpy()
    c_worn = col(g, gaze_path, "worn", required=False)
    if c_worn is not None:
        worn = numeric_column(g, c_worn, gaze_path)
        lost |= worn == 0
    eye_yaw, eye_pitch = -az, el.copy()
    eye_yaw[lost] = np.nan
    eye_pitch[lost] = np.nan
    t0 = t[0]
    streams = [
        Stream(
            "eye",
            (t - t0).astype(float) * 1e-9,
            {"eye_yaw_deg": eye_yaw, "eye_pitch_deg": eye_pitch},
            str(gaze_path),
        )
    ]
    notes = [
        f"Pupil Neon/Invisible {gaze_path.name}: {len(t)} gaze samples ({streams[0].rate_hz:.0f} Hz), "
        f"{int(lost.sum())} in blinks or not worn; eye yaw = -azimuth, pitch = elevation",
    ]
    if imu_path is not None:
        head, note = _neon_imu(Path(imu_path), t0, imu_yaw_sign, check_units)
        streams.append(head)
        notes.append(note)
    else:
        notes.append("no imu.csv: head not measured (eye-in-head only)")
    return Recording(
        subject=subject
        or clean_subject(gaze_path.parent if gaze_path.name.lower() == "gaze.csv" else gaze_path),
        streams=tuple(streams),
        head_reference="world",
        source=str(gaze_path),
        notes=tuple(notes),
        format="neon",
        epoch_ns=int(t0),
    )


def _neon_imu(path, t0_ns, yaw_sign, check_units=True):
    d = read_csv_checked(path, min_columns=3)
    col = lambda *a, **k: find_column(d.columns, *a, path=path, **k)  # noqa: E731
    c_t = col("timestamp [ns]", "timestamp")
    t = _ns_column(d, c_t, path)
    c_p = col("pitch [deg]", "pitch")
    pitch = numeric_column(d, c_p, path, allow_empty=False, limit=180.0)
    check_degrees(pitch, path, c_p, enabled=check_units)
    c_y = col("yaw [deg]", "yaw", required=False)
    yaw = numeric_column(d, c_y, path, limit=360.0) if c_y is not None else np.full(len(d), np.nan)
    if np.isfinite(yaw).mean() > 0.5:
        check_degrees(yaw, path, c_y, enabled=check_units)
        head_yaw = yaw_sign * unwrap_deg(yaw)
        how = f"head yaw from the '{c_y}' column (sign {yaw_sign:+.0f})"
    else:
        c_g = [col(f"gyro {a} [deg/s]", f"gyro {a}", f"gyro_{a}") for a in "xyz"]
        w = np.stack([numeric_column(d, c, path, allow_empty=False, limit=MAX_RATE_DEG_S)
                      for c in c_g], axis=1)
        p = np.radians(pitch)
        up = np.stack([np.zeros_like(p), -np.cos(p), np.sin(p)], axis=1)
        rate = np.einsum("ij,ij->i", w, up)
        ts = (t - t[0]).astype(float) * 1e-9
        dt = np.diff(ts, prepend=ts[0])
        rate = np.where(np.isfinite(rate), rate, 0.0)
        head_yaw = np.cumsum(0.5 * (rate + np.r_[rate[0], rate[:-1]]) * dt)
        how = (
            "head yaw integrated from the gyro (the file has no yaw, as Pupil Invisible "
            "exports): it drifts over the recording; per-shift changes are usable"
        )
    # The IMU's pitch runs over the whole circle (+-180: past 90 the head is upside
    # down) and roll over +-90. The head's forward axis rises by atan2(sin p, |cos p|),
    # always within +-90; its up axis leans from the vertical by acos(cos p cos r).
    c_r = col("roll [deg]", "roll", required=False)
    roll = numeric_column(d, c_r, path, limit=180.0) if c_r is not None else np.zeros(len(d))
    p_rad, r_rad = np.radians(pitch), np.radians(np.nan_to_num(roll))
    head_pitch = np.degrees(np.arctan2(np.sin(p_rad), np.abs(np.cos(p_rad))))
    tilt = np.degrees(np.arccos(np.clip(np.cos(p_rad) * np.cos(r_rad), -1, 1)))
    head = Stream(
        "head",
        (t - t0_ns).astype(float) * 1e-9,
        {"head_yaw_deg": head_yaw, "head_pitch_deg": head_pitch, "tilt_deg": tilt},
        str(path),
    )
    inverted = float(np.mean(tilt > 90))
    note = (f"{path.name}: {len(t)} IMU samples ({head.rate_hz:.0f} Hz), head-in-world (no torso); "
            "head pitch = elevation of the head's forward axis from the IMU pitch (+-180) "
            f"and roll, within +-90; head upside down in {100 * inverted:.0f}% of the samples; {how}")
    return head, note


def read_pupil_core(
    gaze_path, head_pose_path=None, *, subject=None, min_confidence=0.6
) -> Recording:
    """Read Pupil Core ``gaze_positions.csv`` (and ``head_pose_tracker_poses.csv``)."""
    gaze_path, head_pose_path = _locate(
        gaze_path, head_pose_path, "gaze_positions.csv", "head_pose_tracker_poses.csv"
    )
    g = read_csv_checked(gaze_path, min_columns=3)
    col = lambda *a, **k: find_column(g.columns, *a, path=gaze_path, **k)  # noqa: E731
    c_t = col("gaze_timestamp", "timestamp")
    t = check_time(numeric_column(g, c_t, gaze_path), gaze_path, c_t)
    vecs = []
    for eye in ("0", "1"):
        cs = [col(f"gaze_normal{eye}_{a}", required=False) for a in "xyz"]
        if all(cs):
            vecs.append(np.stack([numeric_column(g, c, gaze_path) for c in cs], axis=1))
    if vecs:
        with np.errstate(invalid="ignore"):
            v = np.nanmean(np.stack(vecs), axis=0) if len(vecs) > 1 else vecs[0]
        how = f"mean of {len(vecs)} gaze_normal vector(s)"
    else:
        cs = [col(f"gaze_point_3d_{a}", what="gaze_normal0_x or gaze_point_3d_x") for a in "xyz"]
        v = np.stack([numeric_column(g, c, gaze_path) for c in cs], axis=1)
        how = "gaze_point_3d"
    if not np.isfinite(v).any():
        raise InputError(f"{gaze_path}: gaze vectors are all empty (empty stream)")
    # camera frame x right, y down, z forward -> (forward, left, up) = (z, -x, -y)
    eye_yaw, eye_pitch = direction_yaw_pitch_deg(v[:, 2], -v[:, 0], -v[:, 1])
    lost = ~np.isfinite(v).all(axis=1)
    c_conf = col("confidence", required=False)
    if c_conf is not None:
        conf = numeric_column(g, c_conf, gaze_path)
        lost |= ~(conf >= min_confidence)
    eye_yaw[lost] = np.nan
    eye_pitch[lost] = np.nan
    t0 = t[0]
    streams = [
        Stream("eye", t - t0, {"eye_yaw_deg": eye_yaw, "eye_pitch_deg": eye_pitch}, str(gaze_path),
               clock="pupil")
    ]
    notes = [
        f"Pupil Core {gaze_path.name}: {len(t)} gaze samples ({streams[0].rate_hz:.0f} Hz) from {how}; "
        f"{int(lost.sum())} below confidence {min_confidence} or empty",
    ]
    if head_pose_path is not None:
        head_pose_path = Path(head_pose_path)
        h = read_csv_checked(head_pose_path, min_columns=3)
        hcol = lambda *a, **k: find_column(h.columns, *a, path=head_pose_path, **k)  # noqa: E731
        c_ht = hcol("timestamp", "world_timestamp", "pose_timestamp")
        ht = check_time(numeric_column(h, c_ht, head_pose_path), head_pose_path, c_ht)
        rv = np.stack(
            [numeric_column(h, hcol(f"rotation_{a}"), head_pose_path) for a in "xyz"], axis=1
        )
        ok = np.isfinite(rv).all(axis=1)
        if not ok.any():
            raise InputError(f"{head_pose_path}: rotation columns are all empty (empty stream)")
        if np.nanmax(np.abs(rv)) > 2 * np.pi + 1e-6:
            raise InputError(
                f"{head_pose_path}: rotation_x/y/z exceed 2 pi: expected a Rodrigues vector in radians"
            )
        r = rotvec_matrix(np.where(ok[:, None], rv, 0.0))
        r0 = r[int(np.argmax(ok))]
        fwd = np.einsum("ji,njk->nik", r0, r)[:, :, 2]  # camera forward in the first pose's frame
        hy, hp = direction_yaw_pitch_deg(fwd[:, 2], -fwd[:, 0], -fwd[:, 1])
        hy[~ok] = np.nan
        hp[~ok] = np.nan
        head = Stream(
            "head",
            ht - t0,
            {"head_yaw_deg": unwrap_deg(hy), "head_pitch_deg": hp},
            str(head_pose_path),
            clock="pupil",
        )
        streams.append(head)
        notes.append(
            f"{head_pose_path.name}: {len(ht)} head poses ({head.rate_hz:.0f} Hz), head-in-world relative "
            "to the first pose (camera forward axis), no torso"
        )
    else:
        notes.append("no head_pose_tracker_poses.csv: head not measured (eye-in-head only)")
    return Recording(
        subject=subject or clean_subject(gaze_path.parent),
        streams=tuple(streams),
        head_reference="world",
        source=str(gaze_path),
        notes=tuple(notes),
        format="pupil-core",
    )
