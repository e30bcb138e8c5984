"""XDF recordings from Lab Streaming Layer, read with pyxdf.

Streams are picked by name or type (case-insensitive, exact match first, then
substring): ``eye_stream`` (default: a stream whose type or name says gaze/eye),
``head_stream`` (default: head/orientation/imu/mocap), optional ``body_stream``.
pyxdf applies the recording's clock-offset chunks, so all streams come on the
recorder's clock; an extra ``--offset-s`` can still be given at alignment.

Channels are found by their ``desc/channels/channel/label``:

- table column names (``eye_yaw_deg``, ``head_pitch_deg``, ``torso_yaw_deg`` ...) are taken
  as they are (degrees, yaw positive left, pitch positive up);
- otherwise ``yaw``/``pitch`` (in gazeshare's conventions) and, for the eye stream,
  Pupil's ``azimuth`` (positive right, negated) and ``elevation``;
- ``channel_map`` overrides: ``{"eye_yaw_deg": "-gaze_az", ...}`` (label in the
  picked stream for that column, a leading ``-`` flips the sign).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from gazeshare.errors import InputError
from gazeshare.model import MAX_ANGLE_DEG
from gazeshare._io import check_declared, folded_warnings, numeric_values, open_input, \
    unique_names

from ._common import (RECORDING_MAX_BYTES, Recording, Stream, check_degrees, clean_subject,
                      library_read)

_DEFAULT_PICK = {
    "eye": ("gaze", "eyetracking", "eye", "eye_tracker", "eyetracker"),
    "head": ("head", "headorientation", "orientation", "imu", "mocap", "hmd"),
    "body": ("body", "torso", "mocap_body"),
}
_ALIASES = {
    "eye": {
        "eye_yaw_deg": ("eye_yaw_deg", "yaw", "-azimuth", "-azimuth_deg"),
        "eye_pitch_deg": ("eye_pitch_deg", "pitch", "elevation", "elevation_deg"),
    },
    "head": {
        "head_yaw_deg": ("head_yaw_deg", "yaw"),
        "head_pitch_deg": ("head_pitch_deg", "pitch"),
    },
    "body": {
        "torso_yaw_deg": ("torso_yaw_deg",),
        "torso_pitch_deg": ("torso_pitch_deg",),
        "root_yaw_deg": ("root_yaw_deg",),
        "head_yaw_deg": ("head_yaw_deg",),
        "head_pitch_deg": ("head_pitch_deg",),
    },
}


def _first(info, key, default=""):
    v = info.get(key, [default])
    return v[0] if isinstance(v, list) and v else (v if v is not None else default)


def _labels(info):
    try:
        chans = info["desc"][0]["channels"][0]["channel"]
        return [str(_first(c, "label")).strip() for c in chans]
    except (KeyError, IndexError, TypeError):
        return []


def _pick(streams, selector, role, path, required):
    def names(s):
        i = s["info"]
        return str(_first(i, "name")).lower(), str(_first(i, "type")).lower()

    wanted = (selector.lower(),) if selector else _DEFAULT_PICK[role]
    for exact in (True, False):
        for w in wanted:
            for s in streams:
                n, t = names(s)
                if (exact and w in (n, t)) or (not exact and (w in n or w in t)):
                    return s
    if required or selector:
        have = ", ".join(
            f"{_first(s['info'], 'name')!r} (type {_first(s['info'], 'type')!r})" for s in streams
        )
        raise InputError(
            f"{path}: no {role} stream {'named/typed ' + repr(selector) if selector else ''} "
            f"(streams: {have or 'none'})"
        )
    return None


_FORMAT_BYTES = {"int8": 1, "int16": 2, "int32": 4, "int64": 8, "float32": 4,
                 "double64": 8, "string": None}  # a string value has its own length


def _varlen(data, i, source, what):
    """An XDF variable-length integer at ``i``: (value, next offset)."""
    if i >= len(data):
        raise InputError(f"{source}: ends inside {what} at byte {i}: the file is cut short")
    width = data[i]
    if width not in (1, 4, 8):
        raise InputError(f"{source}: byte {i}: {what} has a length field of {width} bytes "
                         "(XDF allows 1, 4 or 8): the file is damaged")
    if i + 1 + width > len(data):
        raise InputError(f"{source}: ends inside {what} at byte {i}: the file is cut short")
    return int.from_bytes(data[i + 1:i + 1 + width], "little"), i + 1 + width


def _samples_fit(content, at, count, row_bytes, where):
    """A numeric samples chunk holds exactly its ``count`` samples (flag byte, optional
    timestamp, the channels): fewer declared would make pyxdf read data as a chunk header."""
    for _ in range(count):
        if at >= len(content) or content[at] not in (0, 8):
            break
        at += 1 + content[at] + row_bytes
    if at != len(content):
        raise InputError(f"{where}: the samples chunk holds {len(content)} bytes, not what "
                         f"its {count} samples take: the file is damaged")


FAST_CLOCK = 1.25
"""A stream whose samples come this much faster than its nominal rate is refused (lost
samples make a stream slower than nominal, never faster)."""
MAX_RATE_HZ = 1e5
"""The highest nominal sampling rate read (an eye tracker samples at 2 kHz at most)."""


def _check_rate(xml, where) -> None:
    """A stream's ``nominal_srate``: a number from 0 (irregular, as markers) to
    :data:`MAX_RATE_HZ`."""
    import math
    import re

    m = re.search(r"<nominal_srate>(.*?)</nominal_srate>", xml, flags=re.S)
    text = m.group(1).strip() if m else ""
    try:
        rate = float(text)
    except ValueError:
        rate = math.nan
    if not 0.0 <= rate <= MAX_RATE_HZ:
        raise InputError(f"{where}: nominal_srate {text!r} is not a sampling rate (expected "
                         f"0, irregular, to {MAX_RATE_HZ:g} Hz)")


def scan_xdf(data: bytes, source: str) -> None:
    """Check an XDF file's structure before pyxdf allocates anything: every chunk's declared
    length fits the bytes after it (a file cut mid-chunk is refused, not read as a shorter
    recording), each stream header's channel labels are as many as its channels and named
    once, and each samples chunk declares no more samples than its bytes can hold."""
    import re

    channels = {}
    i = 4
    while i < len(data):
        length, body = _varlen(data, i, source, "a chunk length")
        if length < 2 or body + length > len(data):
            raise InputError(f"{source}: byte {i}: a chunk declares {length} bytes but "
                             f"{len(data) - body} follow: the file is cut short or damaged")
        tag = int.from_bytes(data[body:body + 2], "little")
        content = data[body + 2:body + length]
        if tag == 2 and len(content) >= 4:  # a stream header
            sid = int.from_bytes(content[:4], "little")
            if sid in channels:
                raise InputError(f"{source}: byte {i}: a second header of stream {sid}: the "
                                 "file is damaged")
            # what an XML parser reads: comments are not part of the header
            xml = re.sub(r"<!--.*?-->", "", content[4:].decode("utf-8", "replace"), flags=re.S)
            m = re.search(r"<channel_count>\s*(\d{1,9})\s*</channel_count>", xml)
            fmt = re.search(r"<channel_format>\s*(\w+)\s*</channel_format>", xml)
            n = int(m.group(1)) if m else 0
            fmt = fmt.group(1) if fmt else "string"
            if fmt not in _FORMAT_BYTES:
                raise InputError(f"{source}: stream {sid}: channel_format {fmt!r} is not an XDF "
                                 f"format ({', '.join(_FORMAT_BYTES)})")
            _check_rate(xml, f"{source}: stream {sid}")
            labels = re.findall(r"<label>(.*?)</label>", xml)
            if labels and len(labels) != n:
                raise InputError(f"{source}: stream {sid}: the header declares {n} channels "
                                 f"but names {len(labels)}")
            # channels are matched without regard to case: two that differ only there clash
            unique_names([lb.strip().lower() for lb in labels], f"{source}: stream {sid}",
                         "channel")
            channels[sid] = (n, _FORMAT_BYTES[fmt])
        elif tag == 3 and len(content) >= 4:  # samples
            sid = int.from_bytes(content[:4], "little")
            count, at = _varlen(content, 4, f"{source}: byte {body + 6}", "a sample count")
            if sid not in channels:
                raise InputError(f"{source}: byte {body}: samples of stream {sid}, which has no "
                                 "header before them: the file is damaged")
            n, item = channels[sid]
            where = f"{source}: byte {body}: stream {sid}"
            # each sample: a timestamp flag byte and its channels at least
            check_declared(count, 1 + n * (item or 1), len(content), where, "samples")
            if item is not None:
                _samples_fit(content, at, count, n * item, where)
        i = body + length


def read_xdf(
    path,
    *,
    eye_stream=None,
    head_stream=None,
    body_stream=None,
    channel_map=None,
    subject=None,
    check_units=True,
) -> Recording:
    """Read eye/head(/body) streams of an XDF file into a :class:`Recording`."""
    from gazeshare._optional import MissingDependency, require

    try:
        pyxdf = require("pyxdf", f"{path}: reading XDF")
    except MissingDependency as exc:
        raise InputError(str(exc)) from None

    path = Path(path)
    with open_input(path, what="an XDF file", max_bytes=RECORDING_MAX_BYTES) as fh:
        data = fh.read()
    if data[:4] != b"XDF:":
        raise InputError(f"{path}: not an XDF file (no 'XDF:' magic at byte 0)")
    scan_xdf(data, str(path))
    del data
    with folded_warnings():  # pyxdf's own warnings join our line if the file is refused
        with library_read(path, "XDF"):
            streams, _ = pyxdf.load_xdf(str(path))
        return _recording(streams, path, eye_stream, head_stream, body_stream, channel_map,
                          subject, check_units)


def _recording(streams, path, eye_stream, head_stream, body_stream, channel_map, subject,
               check_units):
    if not streams:
        raise InputError(f"{path}: no streams in the file (empty recording)")
    channel_map = dict(channel_map or {})
    out = []
    notes = []
    picked = {
        "eye": _pick(
            streams, eye_stream, "eye", path, required=head_stream is None and body_stream is None
        ),
        "head": _pick(streams, head_stream, "head", path, required=False),
        "body": _pick(streams, body_stream, "body", path, required=False) if body_stream else None,
    }
    for role, s in picked.items():
        if s is None:
            continue
        name = str(_first(s["info"], "name"))
        ts = np.asarray(s["time_stamps"], dtype=float)
        data = np.asarray(s["time_series"])
        if ts.size == 0 or data.size == 0:
            raise InputError(f"{path}: stream {name!r} has no samples (empty stream)")
        if not np.isfinite(ts).all():
            raise InputError(f"{path}: stream {name!r}: timestamp "
                             f"{int(np.argmax(~np.isfinite(ts))) + 1} is not finite")
        if ts.size > 1 and not np.ptp(ts) > 0:
            raise InputError(f"{path}: stream {name!r}: all {ts.size} timestamps are equal "
                             f"({float(ts[0])!r}): no clock to place the samples on")
        nominal = float(_first(s["info"], "nominal_srate", "0") or 0.0)
        effective = (ts.size - 1) / np.ptp(ts) if ts.size > 1 else 0.0
        if nominal > 0 and effective > FAST_CLOCK * nominal:
            # pyxdf fits one line through each clock segment: a clock that went back gives
            # ordered timestamps packed too tightly, not a backward step
            raise InputError(f"{path}: stream {name!r}: {ts.size} samples in "
                             f"{np.ptp(ts):.3f} s is {effective:.4g} Hz, beyond its nominal "
                             f"{nominal:g} Hz: its clock went back, or the rate is wrong")
        back = np.flatnonzero(np.diff(ts) < 0)
        if len(back):
            k = int(back[0])
            raise InputError(f"{path}: stream {name!r}: the timestamps go backwards at sample "
                             f"{k + 2} ({ts[k]:.6f} -> {ts[k + 1]:.6f} s): samples out of "
                             "order (a clock reset or a damaged file)")
        if data.dtype.kind not in "fiu":
            raise InputError(
                f"{path}: stream {name!r} holds {data.dtype} samples, expected numbers"
            )
        data = data.astype(float).reshape(len(ts), -1)
        labels = _labels(s["info"])
        low = [lb.lower() for lb in labels]
        angles = {}
        for column, aliases in _ALIASES[role].items():
            spec = channel_map.get(column)
            cands = (spec,) if spec else aliases
            for a in cands:
                sign = -1.0 if a.startswith("-") else 1.0
                key = a.lstrip("-+").lower()
                if key in low:
                    where = f"{path}: stream {name!r} channel {labels[low.index(key)]!r}"
                    v = sign * numeric_values(data[:, low.index(key)], where, what="angles")
                    if np.any(np.abs(v) > MAX_ANGLE_DEG):
                        raise InputError(f"{where}: an angle beyond +-{MAX_ANGLE_DEG:g} deg "
                                         "(an overflow, or not degrees)")
                    check_degrees(
                        v, f"{path}: stream {name!r}", labels[low.index(key)], enabled=check_units
                    )
                    angles[column] = v
                    break
            else:
                if spec:
                    raise InputError(
                        f"{path}: stream {name!r} has no channel {spec.lstrip('-+')!r} (labels: {', '.join(labels)})"
                    )
        if not angles:
            raise InputError(
                f"{path}: stream {name!r} ({role}) has no recognised channels (labels: "
                f"{', '.join(labels) or 'none'}); give channel_map / name them eye_yaw_deg ..."
            )
        out.append(Stream(role, ts, angles, f"{path}:{name}"))
        notes.append(
            f"XDF stream {name!r} as {role}: {len(ts)} samples, channels {', '.join(angles)}"
        )
    if len(out) == 0:
        raise InputError(f"{path}: no eye or head stream found")
    has_torso = any("torso_yaw_deg" in s.angles for s in out)
    return Recording(
        subject=subject or clean_subject(path),
        streams=tuple(out),
        head_reference="torso" if has_torso else "world",
        source=str(path),
        notes=tuple(notes),
        format="xdf",
        blinks=blink_markers(streams),
    )


def blink_markers(streams) -> tuple | None:
    """``(start_s, end_s)`` of the blinks that the string samples of the ``Markers`` streams
    name (``blink``, ``blink_start`` / ``blink onset``: a blink starts; ``blink_end`` /
    ``blink offset``: the last one ends), on the file's (LSL) clock; None when none do."""
    starts, ends = [], []
    for st in streams:
        if str((st["info"].get("type") or [""])[0]).lower() != "markers":
            continue
        for t, sample in zip(st["time_stamps"], st["time_series"]):
            text = " ".join(str(v) for v in np.atleast_1d(sample)).lower()
            if "blink" not in text:
                continue
            if "end" in text or "offset" in text:
                ends.append(float(t))
            else:
                starts.append(float(t))
    if not starts:
        return None
    starts = np.sort(np.array(starts))
    ends = np.sort(np.array(ends)) if ends else starts.copy()
    # each start's end: the first end marker after it (its start when it has none)
    idx = np.searchsorted(ends, starts, side="left")
    return starts, np.where(idx < len(ends), ends[np.minimum(idx, len(ends) - 1)], starts)
