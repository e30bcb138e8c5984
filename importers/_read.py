"""``read_recordings``: raw files in, measurement tables (docs/conventions.md) out (what ``gazeshare
import`` and ``gazeshare calibrate`` call)."""

from __future__ import annotations

import dataclasses
import json
import math
import os
from pathlib import Path

import numpy as np
import pandas as pd

from gazeshare.errors import InputError
from gazeshare._io import atomic_path, atomic_write_text, distinct_inputs

from ._align import align_streams
from ._bvh import read_bvh
from ._common import ANGLE_COLUMNS, Recording, Stream, clean_subject, read_csv_checked
from ._detect import FORMATS, detect_format
from ._pupil import read_neon, read_pupil_core
from ._salient360 import read_salient360
from ._segment import SegmentOptions, segment_gaze_shifts
from ._xdf import read_xdf


def _groups(paths, fmt):
    """Recordings to read: (format, primary path, companion path or None).

    A Neon/Invisible or Pupil Core export is one recording whether given as its
    folder or as its CSVs; a folder (or files of one folder) with a ``gaze.csv`` and
    exactly one ``.bvh`` is one eye + body recording (format ``neon+bvh``).
    """
    items = []
    for p in paths:
        p = Path(p)
        if p.is_dir():
            f, _ = detect_format(p) if fmt == "auto" else (fmt, None)
            if f == "neon":
                for c in sorted(p.iterdir()):
                    low = c.name.lower()
                    if low in ("gaze.csv", "imu.csv"):
                        items.append(("neon", low[:-4], c))
                    elif low.endswith(".bvh"):
                        items.append(("bvh", "file", c))
            elif f == "pupil-core":
                for c in sorted(p.iterdir()):
                    low = c.name.lower()
                    if low == "gaze_positions.csv":
                        items.append(("pupil-core", "gaze", c))
                    elif low == "head_pose_tracker_poses.csv":
                        items.append(("pupil-core", "head", c))
            else:
                raise InputError(
                    f"{p}: a folder is read as a Neon/Invisible or Pupil Core export only"
                )
            continue
        if fmt == "auto":
            f, role = detect_format(p)
        else:
            f, role = fmt, "file"
            if f in ("neon", "pupil-core"):
                try:
                    f2, r2 = detect_format(p)
                except InputError:
                    f2, r2 = None, None
                role = r2 if f2 == f else "gaze"
        if f == "table":
            raise InputError(
                f"{p}: already a gazeshare measurement table (subject/trial/target_yaw_deg): "
                "nothing to import; pass it to 'gazeshare calibrate' directly"
            )
        items.append((f, role, p))
    out = []
    folders = {}
    for f, role, p in items:
        if f in ("neon", "pupil-core") or f == "bvh":
            folders.setdefault(p.parent.resolve(), []).append((f, role, p))
        else:
            out.append((f, p, None))
    for folder, entries in folders.items():
        neon = {r: p for f, r, p in entries if f == "neon"}
        core = {r: p for f, r, p in entries if f == "pupil-core"}
        bvhs = [p for f, r, p in entries if f == "bvh"]
        for roles, f, want, head in (
            (neon, "neon", "gaze.csv", "imu"),
            (core, "pupil-core", "gaze_positions.csv", "head"),
        ):
            if roles and "gaze" not in roles:
                raise InputError(
                    f"{next(iter(roles.values()))}: a head file without its {want} (give both, or the folder)"
                )
        if "gaze" in neon and len(bvhs) == 1:
            out.append(("neon+bvh", neon["gaze"], bvhs[0]))
            bvhs = []
        elif "gaze" in neon:
            out.append(("neon", neon["gaze"], neon.get("imu")))
        if "gaze" in core:
            out.append(("pupil-core", core["gaze"], core.get("head")))
        out.extend(("bvh", b, None) for b in bvhs)
    return out


def load_clocks(path):
    """``clocks.json`` beside a Neon + BVH recording: ``(doc, gaze ns at BVH frame 0, BVH rate
    in Hz or None)``; read by the shared strict reader, every field checked (a boolean is not
    a rate, a rate is finite and positive, the stamp an integer)."""
    from gazeshare._io import Checker, Range, one_line, read_json

    check = Checker(one_line(str(path)))
    doc = read_json(path, what="a clocks.json file", max_bytes=1 << 16)
    if not isinstance(doc, dict):
        check.fail("", "expected a JSON object with an integer 'gaze_timestamp_ns_at_bvh_frame0'")
    check.obj(doc, "", required=("gaze_timestamp_ns_at_bvh_frame0",), closed=False)
    at0 = check.integer(doc["gaze_timestamp_ns_at_bvh_frame0"],
                        "gaze_timestamp_ns_at_bvh_frame0", minimum=-(1 << 63),
                        maximum=(1 << 63) - 1)
    rate = None
    if doc.get("bvh") is not None:
        bvh = check.obj(doc["bvh"], "bvh", closed=False)
        if bvh.get("rate_hz") is not None:
            rate = check.number(bvh["rate_hz"], "bvh.rate_hz",
                                Range(0.0, 100_000.0, low_open=True, meaning="a frame rate"))
        if bvh.get("frames") is not None:
            check.integer(bvh["frames"], "bvh.frames", minimum=1, maximum=(1 << 63) - 1)
        if bvh.get("file") is not None and not isinstance(bvh["file"], str):
            check.fail("bvh.file", "expected the BVH file's name (a string)")
    return doc, at0, rate


RATE_ROUNDING = 0.01
"""How far a sidecar's BVH rate may lie from the file's ``1 / Frame Time``: the Frame Time
is written rounded (``0.0083`` for 120 Hz is 0.4% off); beyond it the two contradict."""


def _check_clocks_against(side, clocks, rate, body_rec, bvh_path):
    """The sidecar describes this BVH: its rate agrees with the Frame Time (within
    :data:`RATE_ROUNDING`), its frame count and file name, where given, with the file."""
    from gazeshare._io import one_line

    src = one_line(str(side))
    bvh = clocks.get("bvh") or {}
    t = np.asarray(body_rec.streams[0].time_s, dtype=float)
    frame_time = float(np.median(np.diff(t))) if len(t) > 1 else None
    if rate is not None and frame_time and abs(rate * frame_time - 1.0) > RATE_ROUNDING:
        raise InputError(f"{src}: bvh.rate_hz {rate:g} Hz contradicts the BVH file's Frame Time "
                         f"({1.0 / frame_time:.6g} Hz): the sidecar is not this recording's")
    if bvh.get("frames") is not None and int(bvh["frames"]) != len(t):
        raise InputError(f"{src}: bvh.frames is {int(bvh['frames'])} but "
                         f"{one_line(str(bvh_path))} has {len(t)} frames: the sidecar is not "
                         "this recording's")
    if bvh.get("file") is not None and Path(bvh["file"]).name != Path(bvh_path).name:
        raise InputError(f"{src}: bvh.file is {bvh['file']!r} but the folder's BVH is "
                         f"{Path(bvh_path).name!r}: the sidecar is not this recording's")


def _combine(eye_rec, body_rec, folder, notes):
    """One eye + body recording: the eye stream of ``eye_rec``, the body stream of
    ``body_rec``; BVH frame 0 put on the eye clock by ``clocks.json`` when present."""
    offset = 0.0
    how = "BVH frame 0 taken at the first gaze sample (no clocks.json); give --offset-s"
    side = Path(folder) / "clocks.json"
    if os.path.lexists(side) and eye_rec.epoch_ns is not None:
        clocks, at0, rate = load_clocks(side)
        _check_clocks_against(side, clocks, rate, body_rec, body_rec.source)
        offset = (at0 - eye_rec.epoch_ns) * 1e-9
        how = f"BVH frame 0 at {offset:+.4f} s on the gaze clock (clocks.json)"
    else:
        rate = None
    eye = [s for s in eye_rec.streams if s.name == "eye"]
    body = body_rec.streams[0]
    t_body = np.asarray(body.time_s, dtype=float)
    if rate is not None:
        # the sidecar's exact rate beats the file's rounded Frame Time over long sessions
        t_body = np.arange(len(t_body)) / float(rate)
        how += f", {rate:g} Hz"
    body = Stream(body.name, t_body + offset, body.angles, body.source)
    return Recording(
        subject=clean_subject(folder),
        streams=(*eye, body),
        head_reference="torso",
        source=eye_rec.source,
        notes=(*eye_rec.notes[:1], *body_rec.notes, how, *notes),
        format="neon+bvh",
        epoch_ns=eye_rec.epoch_ns,
    )


_READER_OPTIONS = {
    "bvh": ("up_axis", "forward_axis", "check_units"),
    "neon": ("imu_yaw_sign", "check_units"),
    "pupil-core": ("min_confidence",),
    "salient360": ("check_units",),
    "xdf": ("eye_stream", "head_stream", "body_stream", "channel_map", "check_units"),
}


def _opts(options, fmt):
    return {k: v for k, v in options.items() if k in _READER_OPTIONS[fmt]}


def read_recording(
    path,
    *,
    format="auto",
    companion=None,
    skeleton=None,
    subject=None,
    check_units=True,
    **reader_options,
):
    """Read one raw recording into a :class:`~gazeshare.importers.Recording`.

    ``check_units=False`` skips the radians-where-degrees check (for recordings
    that truly move by only a few degrees). Reader options: BVH ``up_axis``,
    ``forward_axis``; Neon ``imu_yaw_sign``; Pupil Core ``min_confidence``; XDF
    ``eye_stream``, ``head_stream``, ``body_stream``, ``channel_map``.
    """
    known = {k for names in _READER_OPTIONS.values() for k in names}
    unknown = sorted(set(reader_options) - known)
    if unknown:
        raise TypeError(
            f"unknown reader option(s) {', '.join(unknown)} (known: {', '.join(sorted(known))})"
        )
    opts = {**reader_options, "check_units": check_units}
    fmt = format
    if fmt == "auto":
        fmt, _ = detect_format(path)
    if fmt == "neon" and companion is not None and str(companion).lower().endswith(".bvh"):
        fmt = "neon+bvh"
    if fmt == "bvh":
        return read_bvh(path, skeleton=skeleton, subject=subject, **_opts(opts, "bvh"))
    if fmt == "neon":
        return read_neon(path, companion, subject=subject, **_opts(opts, "neon"))
    if fmt == "pupil-core":
        return read_pupil_core(path, companion, subject=subject, **_opts(opts, "pupil-core"))
    if fmt == "salient360":
        return read_salient360(path, subject=subject, **_opts(opts, "salient360"))
    if fmt == "xdf":
        return read_xdf(path, subject=subject, **_opts(opts, "xdf"))
    if fmt == "neon+bvh":
        eye = read_neon(path, None, **_opts(opts, "neon"))
        body = read_bvh(companion, skeleton=skeleton, **_opts(opts, "bvh"))
        rec = _combine(eye, body, Path(path).parent, ())
        return rec if subject is None else dataclasses.replace(rec, subject=subject)
    raise InputError(f"{path}: unknown format {format!r} (known: auto, {', '.join(FORMATS)})")


def read_recordings(
    paths,
    *,
    format="auto",
    skeleton=None,
    offset_s=None,
    rate_hz=None,
    subject=None,
    segment=None,
    onsets=None,
    use_trials_file=True,
    columns=None,
    **reader_options,
):
    """Read raw recordings and segment them into gaze-shift trials.

    ``paths``: files and/or folders (a Neon/Invisible or Pupil Core export folder,
    or its two CSVs). ``format``: ``auto`` or one of ``bvh``, ``neon``,
    ``pupil-core``, ``salient360``, ``xdf``. ``segment=False`` skips the
    segmentation: the first table is then the continuous recording (``subject``,
    ``time_s`` from the common start, the channels and pose context) and the
    endpoint table is empty. ``offset_s``: seconds added to the
    timestamps of every stream but the first (the head stream of an eye+head
    recording), or a dict per stream name. ``segment``: a :class:`SegmentOptions`
    or a dict of its fields. ``subject``: one id for all files (default: the
    file or folder name). ``onsets``: known target onsets (a CSV path or a
    DataFrame, see :func:`load_onsets`) for every recording; without it, a
    ``trials.csv`` beside an eye + BVH recording's ``gaze.csv`` (the synthetic lab
    layout) is used unless ``use_trials_file=False``.

    Returns ``(recording_df, endpoint_df, info)``: the recording
    table (one row per sample, ``time_s`` from shift onset), the endpoint table
    (one row per trial, settled angles and the extra ``start_*``, ``onset_s``,
    ``duration_s``, ``peak_speed_deg_s``, ``quality``, ``source`` columns) and a
    JSON-ready dict describing each source (format, head reference, alignment,
    notes). Torso columns are present only when a torso was measured; without
    them ``head_*`` is head-in-world relative to the shift's start
    (``info["head_reference"] == "world"``).
    """
    if isinstance(paths, (str, Path)):
        paths = [paths]
    paths = list(paths)
    if not paths:
        raise InputError("no input files")
    distinct_inputs(paths)
    if format != "auto" and format not in FORMATS:
        raise InputError(f"unknown --format {format!r} (known: auto, {', '.join(FORMATS)})")
    if segment is False:
        onsets, use_trials_file = None, False
    elif isinstance(segment, dict):
        try:
            segment = SegmentOptions(**segment)
        except (TypeError, ValueError) as exc:
            raise InputError(f"segmentation options: {exc}") from None
    recs, ends, sources = [], [], []
    next_trial = {}
    if columns is not None:
        from ._columns import load_column_map

        cmap = columns if not isinstance(columns, (str, Path)) else load_column_map(columns)
        for path in paths:
            _read_mapped(path, cmap, subject, segment, rate_hz, recs, ends, sources)
        return _finish(recs, ends, sources, segment)
    for fmt, path, companion in _groups(paths, format):
        rec = read_recording(
            path,
            format=fmt,
            companion=companion,
            skeleton=skeleton,
            subject=subject,
            **reader_options,
        )
        offsets = _offsets(rec, offset_s)
        cont, alignment = align_streams(rec, rate_hz=rate_hz, offsets_s=offsets)
        on_src = onsets
        if on_src is None and use_trials_file:
            side = Path(path).parent / "trials.csv"
            if fmt == "neon+bvh" and os.path.lexists(side):
                on_src = side
        known = _load_onsets(on_src, rec, alignment) if on_src is not None else None
        notes = list(rec.notes)
        if known is not None:
            notes.append(
                f"{len(known['time_s'])} known target onsets from {on_src if isinstance(on_src, (str, Path)) else 'onsets'}: "
                "one trial per onset, time_s from the target onset"
            )
        if segment is False:
            r = cont.assign(subject=rec.subject)
            r = r[["subject", *[c for c in cont.columns]]]
            e = pd.DataFrame()
            used = None
        else:
            r, e = segment_gaze_shifts(
                cont,
                subject=rec.subject,
                options=segment,
                first_trial=next_trial.get(rec.subject, 0),
                source=str(path),
                onsets=known,
                head_reference=rec.head_reference,
            )
            used = e.attrs.get("segmentation")
        if len(e):
            next_trial[rec.subject] = int(e["trial"].max()) + 1
        recs.append(r)
        ends.append(e)
        sources.append(
            {
                "path": str(path),
                "companion": str(companion) if companion else None,
                "format": rec.format,
                "subject": rec.subject,
                "head_reference": rec.head_reference,
                "channels": [c for c in cont.columns if c != "time_s"],
                "duration_s": float(cont["time_s"].iloc[-1]),
                "n_trials": int(len(e)),
                "n_ok": int((e["quality"] == "ok").sum()) if len(e) else 0,
                "segmentation_used": _jsonable(used),
                "alignment": _jsonable(alignment.as_dict()),
                "notes": notes,
            }
        )
    return _finish(recs, ends, sources, segment)


def _as_blocks(recs, ends, sources):
    """One block per file: a ``block`` column (the file's name, made unique) and trial ids
    unique within each subject across the files (a file whose ids would repeat an
    earlier file's of the same subject is renumbered after them, in file order)."""
    names, next_trial = set(), {}
    out_r, out_e = [], []
    for r, e, src in zip(recs, ends, sources):
        name = Path(src["path"]).stem or "block"
        k, base = 2, name
        while name in names:
            name, k = f"{base}-{k}", k + 1
        names.add(name)
        parts = [x.copy() for x in (r, e)]
        with_trials = [x for x in parts if len(x) and "trial" in x.columns]
        subjects = {str(v) for x in with_trials for v in x["subject"].astype(str).unique()}
        for subj in sorted(subjects):
            masks = [(x, (x["subject"].astype(str) == subj).to_numpy()) for x in with_trials]
            lo = min(int(x.loc[m, "trial"].min()) for x, m in masks if m.any())
            hi = max(int(x.loc[m, "trial"].max()) for x, m in masks if m.any())
            shift = max(next_trial.get(subj, 0) - lo, 0)
            for x, m in masks:
                x.loc[m, "trial"] = x.loc[m, "trial"].astype(int) + shift
            next_trial[subj] = hi + shift + 1
        for x in parts:
            if len(x.columns):
                x["block"] = name
        src["block"] = name
        out_r.append(parts[0])
        out_e.append(parts[1])
    return out_r, out_e


def _finish(recs, ends, sources, segment):
    recs, ends = _as_blocks(recs, ends, sources)
    rec_df = _concat(recs)
    end_df = _concat(ends)
    refs = {s["head_reference"] for s in sources}
    info = {
        "format": "gazeshare.import",
        "schema_version": 1,
        "head_reference": refs.pop() if len(refs) == 1 else "mixed",
        "torso_measured": "torso_yaw_deg" in rec_df.columns,
        "segmentation": (None if segment is False
                         else _jsonable(dataclasses.asdict(segment or SegmentOptions()))),
        "sources": sources,
    }
    rec_df.attrs["gazeshare"] = info
    end_df.attrs["gazeshare"] = info
    return rec_df, end_df, info


def _read_mapped(path, cmap, subject, segment, rate_hz, recs, ends, sources):
    """One file through a column map: its trials (or its continuous recording)
    aligned, segmented and appended to ``recs``/``ends``/``sources``."""
    from ._columns import read_mapped

    items, end_table, notes = read_mapped(path, cmap, subject=subject)
    if end_table is not None:
        recs.append(pd.DataFrame())  # one entry per file in recs, ends and sources
        ends.append(end_table)
        sources.append({"path": str(path), "companion": None, "format": "columns",
                        "column_map": cmap.path, "subject": str(end_table["subject"].iloc[0]),
                        "head_reference": "torso" if "torso_yaw_deg" in end_table else "world",
                        "channels": [c for c in end_table.columns if c.endswith("_deg")],
                        "duration_s": None, "n_trials": int(len(end_table)),
                        "n_ok": int(len(end_table)), "segmentation_used": None,
                        "alignment": None, "notes": notes})
        return
    r_parts, e_parts, used_all, aligns = [], [], [], []
    duration = 0.0
    if len(items) == 1 and items[0][1] is None and segment is not False:
        rec = items.pop()[0]
        t = rec.streams[0].time_s
        if t[-1] - t[0] > 2 * _PIECE_S:
            _segment_in_pieces(rec, path, segment, rate_hz, r_parts, e_parts, used_all, aligns)
            duration = float(t[-1] - t[0])
            items = [(rec, None, {})]
        else:
            items = [(rec, None, {})]
    for rec, onset, info in (items if not aligns else []):
        cont, alignment = align_streams(rec, rate_hz=rate_hz)
        aligns.append(alignment)
        duration += float(cont["time_s"].iloc[-1])
        if segment is False:
            c = cont.assign(subject=rec.subject)
            if onset is not None:
                c = c.assign(trial=info["trial"], time_s=cont["time_s"] + alignment.start_s)
            r_parts.append(c[["subject", *(["trial"] if onset is not None else []),
                              *[x for x in cont.columns]]])
            continue
        known = None
        if onset is not None:
            known = {"time_s": np.array([onset - alignment.start_s]),
                     "trial": np.array([info["trial"]])}
            if np.isfinite(info.get("target_yaw_deg", np.nan)):
                known["target_yaw_deg"] = np.array([info["target_yaw_deg"]])
                known["target_pitch_deg"] = np.array([info.get("target_pitch_deg", 0.0)])
        r, e = segment_gaze_shifts(cont, subject=rec.subject, options=segment,
                                   source=str(path), onsets=known,
                                   head_reference=rec.head_reference)
        used_all.append({**(e.attrs.get("segmentation") or {}), "per_trial": onset is not None})
        r_parts.append(r)
        e_parts.append(e)
    r = _concat(r_parts)
    e = _concat(e_parts) if e_parts else pd.DataFrame()
    recs.append(r)
    ends.append(e)
    used = _merge_used(used_all) if used_all else None
    first = items[0][0]
    sources.append({
        "path": str(path), "companion": None, "format": first.format + (
            "" if len(items) == 1 else f" ({len(items)} trials)"),
        "column_map": cmap.path, "subject": first.subject,
        "head_reference": first.head_reference,
        "channels": sorted({c for rec, _, _ in items for c in rec.streams[0].angles}),
        "duration_s": duration, "n_trials": int(len(e)),
        "n_ok": int((e["quality"] == "ok").sum()) if len(e) else 0,
        "segmentation_used": _jsonable(used),
        "alignment": _jsonable(aligns[0].as_dict()) if len(aligns) == 1 else {
            "rate_hz": float(np.median([a.rate_hz for a in aligns])),
            "residual_lag_s": 0.0, "residual_correlation": None,
            "residual_method": "single clock (one file, one clock)"},
        "notes": list(notes) + (list(first.notes) if len(items) == 1 else []),
    })


_PIECE_S = 600.0  # a long continuous recording is segmented in pieces of this length


def _segment_in_pieces(rec, path, segment, rate_hz, r_parts, e_parts, used_all, aligns):
    """Align and segment a long single-stream recording piece by piece (each with a
    margin on both sides, keeping the trials whose onset falls in its own span), so the
    working memory stays that of one piece."""
    opt = segment or SegmentOptions()
    s0 = rec.streams[0]
    t = s0.time_s
    rate = float(rate_hz) if rate_hz else s0.rate_hz
    margin = opt.max_trial_s + opt.pre_s + opt.post_s + 2 * opt.local_window_s + 2.0
    next_trial = 0
    for c0 in np.arange(t[0], t[-1], _PIECE_S):
        c1 = c0 + _PIECE_S
        i0 = int(np.searchsorted(t, c0 - margin))
        i1 = int(np.searchsorted(t, c1 + margin))
        piece = Stream(s0.name, t[i0:i1], {k: v[i0:i1] for k, v in s0.angles.items()},
                       s0.source, s0.clock)
        sub = dataclasses.replace(rec, streams=(piece,))
        if i1 - i0 < 10:
            continue
        cont, alignment = align_streams(sub, rate_hz=rate)
        r, e = segment_gaze_shifts(cont, subject=rec.subject, options=segment,
                                   first_trial=next_trial, source=str(path),
                                   head_reference=rec.head_reference)
        on = e["onset_s"].to_numpy() + alignment.start_s
        mine = (on >= c0) & (on < c1)
        keep = e.loc[mine].copy()
        ids = dict(zip(keep["trial"], range(next_trial, next_trial + len(keep))))
        keep["trial"] = keep["trial"].map(ids)
        keep["onset_s"] = on[mine] - t[0]
        rr = r[r["trial"].isin(ids)].copy()
        rr["trial"] = rr["trial"].map(ids)
        next_trial += len(keep)
        r_parts.append(rr)
        e_parts.append(keep)
        u = dict(e.attrs.get("segmentation") or {})
        if u:
            u["trials"] = int(len(keep))
            u["shifts_detected"] = int(mine.sum())  # counted once: in their own piece
            used_all.append(u)
        if not aligns:
            aligns.append(alignment)


def _merge_used(used):
    """Per-trial segmentation summaries of one file folded into one."""
    used = [u for u in used if u]
    if not used:
        return None
    out = dict(used[0])
    out.pop("per_trial", None)
    for k in ("onset_speed_deg_s", "offset_speed_deg_s", "noise_speed_deg_s"):
        out[k] = float(np.median([u[k] for u in used]))
    out["shifts_detected"] = int(sum(u["shifts_detected"] for u in used))
    out["trials"] = int(sum(u["trials"] for u in used))
    gone = {}
    for u in used:
        for k, v in u["left_out"].items():
            gone[k] = gone.get(k, 0) + v
    # a file's trial whose onset no usable shift followed (per-trial files only)
    if all(u.get("per_trial") for u in used):
        gone["no_trial_for_onset"] = sum(1 for u in used if u["trials"] == 0)
    out["left_out"] = {k: v for k, v in gone.items() if v}
    lat = [u["head_latency_s"]["median"] for u in used
           if u["head_latency_s"]["median"] is not None]
    out["head_latency_s"] = {"median": float(np.median(lat)) if lat else None,
                             "iqr": ([float(np.percentile(lat, 25)), float(np.percentile(lat, 75))]
                                     if lat else None), "n": len(lat)}
    return out


def _load_onsets(src, rec, alignment):
    """Known target onsets on the aligned time base (see docs/importers.md)."""
    where = str(src) if isinstance(src, (str, Path)) else "onsets"
    if isinstance(src, (str, Path)):
        df = read_csv_checked(src, min_columns=1)
    else:
        df = pd.DataFrame(src)
    cols = {c.lower(): c for c in df.columns}
    ns_col = next(
        (cols[c] for c in ("onset_gaze_timestamp_ns", "onset_timestamp_ns") if c in cols), None
    )
    if ns_col is not None:
        if rec.epoch_ns is None:
            raise InputError(
                f"{where}: column {ns_col!r} needs a recording with nanosecond timestamps"
            )
        ns = _ns_integers(where, df[ns_col], ns_col)
        _unique_onsets(where, np.array(ns, dtype=object), "onset time")  # exact, before floats
        t = np.array([(v - rec.epoch_ns) * 1e-9 for v in ns], dtype=float)
    elif "onset_s" in cols:
        t = pd.to_numeric(df[cols["onset_s"]], errors="coerce").to_numpy(dtype=float)
        if np.isnan(t).any():
            i = int(np.argmax(np.isnan(t)))
            raise InputError(f"{where}: line {i + 2}: column 'onset_s' is not a number")
        _unique_onsets(where, t, "onset time")
    else:
        raise InputError(
            f"{where}: no onset column (onset_s, onset_timestamp_ns or onset_gaze_timestamp_ns)"
        )
    lo = min(float(st.time_s[0]) for st in rec.streams if len(st.time_s))
    hi = max(float(st.time_s[-1]) for st in rec.streams if len(st.time_s))
    far = np.flatnonzero(~((t >= lo - ONSET_SLACK_S) & (t <= hi + ONSET_SLACK_S)))
    if len(far):
        i = int(far[0])
        raise InputError(f"{where}: line {i + 2}: the onset lies at {t[i]:.6g} s, outside the "
                         f"recording ({lo:.6g} to {hi:.6g} s on its clock): it is not this "
                         "recording's")
    out = {"time_s": t - alignment.start_s}
    if "trial" in cols:
        out["trial"] = _onset_trials(where, df[cols["trial"]])
    given = [c for c in ("target_yaw_deg", "target_pitch_deg") if c in cols]
    if len(given) == 1:  # half a direction: refused rather than left out unread
        other = ({"target_yaw_deg", "target_pitch_deg"} - set(given)).pop()
        raise InputError(f"{where}: column {given[0]!r} without {other!r}: a target "
                         "direction needs both")
    if given:
        for c, limit in (("target_yaw_deg", 180.0), ("target_pitch_deg", 90.0)):
            out[c] = _onset_numbers(where, df[cols[c]], c, limit)
    order = np.argsort(out["time_s"], kind="stable")
    return {k: np.asarray(v)[order] for k, v in out.items()}


ONSET_SLACK_S = 60.0
"""How far outside the recording an onset may lie (a trial that starts before the tracker
does is left out and counted); beyond it the onset file is another recording's."""


def _ns_integers(where, col, name) -> list:
    """An onset file's nanosecond column as Python integers (exact: a float would round
    them to 256 ns), each within int64; refuses text, infinities and fractions."""
    out = []
    for i, v in enumerate(col.tolist()):
        if isinstance(v, float) and math.isfinite(v) and v == int(v):
            v = int(v)  # a column with a blank cell reads as floats
        if not isinstance(v, int) or isinstance(v, bool) or not -(1 << 63) <= v < (1 << 63):
            raise InputError(f"{where}: line {i + 2}: column {name!r}: {str(v)[:30]!r} is not "
                             "a nanosecond timestamp (an integer)")
        out.append(v)
    return out


def _onset_numbers(where, col, name, limit):
    """An onset file's column as finite floats within +-``limit``; refuses any other cell."""
    v = pd.to_numeric(col, errors="coerce").to_numpy(dtype=float)
    bad = ~(np.abs(v) <= limit)  # NaN, text and infinities too
    if bad.any():
        i = int(np.argmax(bad))
        raise InputError(f"{where}: line {i + 2}: column {name!r}: {str(col.iloc[i])[:30]!r} "
                         f"is not a number within +-{limit:g}")
    return v


def _onset_trials(where, col):
    """An onset file's trial ids: integers, each once (a trial has one onset)."""
    v = _onset_numbers(where, col, "trial", 2.0 ** 53)
    frac = v != np.round(v)
    if frac.any():
        i = int(np.argmax(frac))
        raise InputError(f"{where}: line {i + 2}: column 'trial': {str(col.iloc[i])[:30]!r} "
                         "is not an integer")
    if (v < 0).any():
        i = int(np.argmax(v < 0))
        raise InputError(f"{where}: line {i + 2}: column 'trial': {str(col.iloc[i])[:30]!r} "
                         "is not a trial id (ids are 0, 1, 2 ...)")
    _unique_onsets(where, v, "trial")
    return v.astype(np.int64)


def _unique_onsets(where, v, what):
    """Refuses an onset file that gives one onset time (or trial id) twice, or a time
    that is infinite: each would cut the same trial twice."""
    if what == "onset time" and v.dtype != object and np.isinf(v).any():
        i = int(np.argmax(np.isinf(v)))
        raise InputError(f"{where}: line {i + 2}: column 'onset_s': {v[i]:g} is not a time")
    _, first, counts = np.unique(v, return_index=True, return_counts=True)
    if (counts > 1).any():
        dup = v[first[counts > 1][0]]
        lines = np.flatnonzero(v == dup)[:2] + 2
        raise InputError(f"{where}: lines {lines[0]} and {lines[1]}: the same {what} "
                         f"({dup:g}) twice; each trial has one onset")


def _offsets(rec, offset_s):
    if offset_s is None:
        return {}
    if isinstance(offset_s, dict):
        return dict(offset_s)
    return {s.name: float(offset_s) for s in rec.streams[1:]}


_LEADING_COLUMNS = ("subject", "trial", "time_s", "target_yaw_deg", "target_pitch_deg")


def _concat(frames):
    frames = [f for f in frames if len(f.columns)]
    if not frames:
        return pd.DataFrame()
    out = pd.concat(frames, ignore_index=True, sort=False)
    # channels absent from some sources stay NaN; table columns first, in table order
    spec = [c for c in (*_LEADING_COLUMNS, *ANGLE_COLUMNS) if c in out.columns]
    return out[spec + [c for c in out.columns if c not in spec]]


def _jsonable(obj):
    if isinstance(obj, dict):
        return {str(k): _jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_jsonable(v) for v in obj]
    if isinstance(obj, (np.floating, float)):
        return None if not np.isfinite(obj) else float(obj)
    if isinstance(obj, np.integer):
        return int(obj)
    return obj


def table_paths(output) -> dict:
    """Where :func:`write_tables` puts things for ``-o OUTPUT``: the recording table,
    the endpoint table (``<stem>.endpoints<suffix>``) and the sidecar (``<stem>.import.json``)."""
    out = Path(output)
    return {
        "recording": out,
        "endpoints": out.with_name(f"{out.stem}.endpoints{out.suffix}"),
        "sidecar": out.with_name(f"{out.stem}.import.json"),
    }


def write_table(df: pd.DataFrame, path) -> None:
    """CSV or Parquet by suffix, atomically."""
    path = Path(path)
    suffix = path.suffix.lower()
    if suffix not in (".csv", ".parquet"):
        raise InputError(f"{path}: output must end in .csv or .parquet")
    plain = df.copy()
    plain.attrs = {}
    with atomic_path(path) as tmp:
        if suffix == ".csv":
            plain.to_csv(tmp, index=False, float_format="%.6g")
        else:
            plain.to_parquet(tmp, index=False)


def write_tables(rec_df, end_df, info, output, *, endpoints_only=False) -> list[Path]:
    """Write the tables for ``-o OUTPUT`` (see :func:`table_paths`); returns the files."""
    where = table_paths(output)
    written = []
    if info.get("segmentation", True) is None:  # read with segment=False: the continuous table
        write_table(rec_df, where["recording"])
        written.append(where["recording"])
    elif endpoints_only:
        write_table(end_df, where["recording"])
        written.append(where["recording"])
    else:
        write_table(rec_df, where["recording"])
        write_table(end_df, where["endpoints"])
        written += [where["recording"], where["endpoints"]]
    atomic_write_text(where["sidecar"], json.dumps(info, indent=2, allow_nan=False) + "\n")
    written.append(where["sidecar"])
    return written
