"""Cue parsing (docs/runtime.md): cue dicts -> compact records, bad cues counted and skipped.

A cue is a dict with ``t`` (seconds, non-decreasing) and ``type``. Spatial cues carry one of
``scene_m`` [x, y, z] (character frame), ``screen_px`` [x, y] (window pixels, for gaze) or
``camera_px`` [x, y] (webcam image, for the user's face and motion), resolved through the
:class:`~gazeshare.runtime.Scene`. Keys beyond those named here are ignored, so producers may
add their own (``source``, ``confidence`` ...).

Bad cues never stop a session: :class:`CueParser` counts them by kind and reports each kind
once through a callback. Kinds: ``malformed_json`` (also a line nested too deeply, a number
too long, a duplicate key, a line longer than :data:`MAX_LINE_BYTES` or not UTF-8),
``not_an_object``, ``missing_field``, ``bad_value``, ``unknown_type``, ``time_backwards`` and
``time_jump``: a cue more than :data:`MAX_CUE_GAP_S` after the previous good cue (or after
t = 0 for the first), or later than :data:`MAX_SESSION_S` (the bound of the session as a
whole), which would otherwise make a replay run for ages. A ``duration_s`` is at most
:data:`MAX_DURATION_S`.
"""

from __future__ import annotations

import math
from typing import NamedTuple

from gazeshare.errors import InputError
from gazeshare._io import NonFinite, describe, one_line, parse_json

from ._scene import MAX_DURATION_S

USER_FACE, USER_GAZE, MOTION, SPEECH_LEVEL, CHARACTER_SPEECH, ASR = range(6)
CUE_TYPES = ("user_face", "user_gaze", "motion", "speech_level", "character_speech", "asr")
_CODE = {name: i for i, name in enumerate(CUE_TYPES)}
BAD_CUE_KINDS = ("malformed_json", "not_an_object", "missing_field", "bad_value",
                 "unknown_type", "time_backwards", "time_jump")
MAX_CUE_GAP_S = 3600.0
"""Largest step between consecutive cues (seconds); a later cue is a ``time_jump`` bad cue."""
MAX_SESSION_S = 3600.0
"""Latest cue time (seconds from the session's start) a replay accepts: the session as a whole
is bounded, not only each step; a later cue is a ``time_jump`` bad cue."""
MAX_LINE_BYTES = 1 << 16
"""Longest cue line read; a longer one is a ``malformed_json`` bad cue (real ones: ~100 B)."""
MAX_CUE_DEPTH = 8
"""Deepest nesting in a cue line (real cues nest 2 levels)."""
MAX_SCENE_M = 1e4
"""Largest coordinate of a ``scene_m`` point (metres): beyond it a value is corrupt."""
MAX_PX = 1e6
"""Largest coordinate of a ``screen_px`` or ``camera_px`` point (pixels)."""
MAX_MOTION_AMOUNT = 1e3
"""Largest motion ``amount`` (the image's share that moved, per second: the whole image a
thousand times a second)."""
MAX_DBFS = 6.0
"""Loudest ``speech_level`` (dB re full scale; float audio may pass full scale a little)."""

# which location keys each spatial cue type accepts
_LOCATION_KEYS = {
    USER_FACE: ("scene_m", "camera_px"),
    USER_GAZE: ("scene_m", "screen_px"),
    MOTION: ("scene_m", "camera_px"),
}


class Cue(NamedTuple):
    """A parsed cue: ``point_m`` in the character frame for spatial cues, ``value`` the
    number (amount, dBFS, duration_s or NaN), ``text`` the ``asr`` text, the speech state, or
    a ``speech_level`` cue's ``event`` marker (``"onset"``/``"offset"``, else None)."""

    t: float
    code: int
    point_m: tuple | None
    value: float
    text: str | None


class BadCue(Exception):
    def __init__(self, kind, message):
        super().__init__(message)
        self.kind = kind


def _finite(x):
    return not isinstance(x, bool) and isinstance(x, (int, float)) and math.isfinite(x)


def _point(obj, key, n):
    v = obj[key]
    if not isinstance(v, (list, tuple)) or len(v) != n:
        raise BadCue("bad_value", f"'{key}' must be a list of {n} numbers, got {describe(v)}")
    bound = MAX_SCENE_M if key == "scene_m" else MAX_PX
    for x in v:
        if not _finite(x):
            raise BadCue("bad_value", f"'{key}' must hold finite numbers, got {describe(x)}")
        if abs(x) > bound:
            raise BadCue("bad_value", f"'{key}' must hold numbers within +-{bound:g}, got "
                         f"{describe(x)}")
    return tuple(float(x) for x in v)


def cue_from_dict(obj, scene) -> Cue:
    """Validate one cue dict and resolve its location; raises :class:`BadCue`."""
    if not isinstance(obj, dict):
        raise BadCue("not_an_object", f"a cue must be a JSON object, got {type(obj).__name__}")
    if "t" not in obj:
        raise BadCue("missing_field", "missing 't'")
    if "type" not in obj:
        raise BadCue("missing_field", "missing 'type'")
    t = obj["t"]
    if not _finite(t):
        raise BadCue("bad_value", f"'t' must be a finite number of seconds, got {describe(t)}")
    code = _CODE.get(obj["type"]) if isinstance(obj["type"], str) else None
    if code is None:
        raise BadCue("unknown_type", f"unknown cue type {describe(obj['type'])} "
                     f"(known: {', '.join(CUE_TYPES)})")
    t = float(t)
    if t < 0:
        raise BadCue("bad_value", f"'t' must be >= 0 (seconds from the session's start), "
                     f"got {describe(obj['t'])}")
    point = None
    value = math.nan
    text = None
    keys = _LOCATION_KEYS.get(code)
    if keys is not None:
        present = [k for k in keys if k in obj]
        if not present:
            raise BadCue("missing_field", f"{obj['type']} cue needs one of {' or '.join(keys)}")
        key = present[0]
        if key == "scene_m":
            point = _point(obj, key, 3)
        elif key == "screen_px":
            point = scene.resolve_screen_px(*_point(obj, key, 2))
        else:
            point = scene.resolve_camera_px(*_point(obj, key, 2))
    if code == MOTION:
        if "amount" not in obj:
            raise BadCue("missing_field", "motion cue needs 'amount'")
        value = obj["amount"]
        if not _finite(value) or not 0 <= value <= MAX_MOTION_AMOUNT:
            raise BadCue("bad_value", f"'amount' must be a finite number from 0 to "
                         f"{MAX_MOTION_AMOUNT:g}, got {describe(value)}")
    elif code == SPEECH_LEVEL:
        if "dbfs" not in obj:
            raise BadCue("missing_field", "speech_level cue needs 'dbfs'")
        value = obj["dbfs"]
        # -inf dBFS (digital silence) is a real level; NaN and +inf are not
        if isinstance(value, NonFinite) and value.text == "-Infinity" or (
                isinstance(value, float) and value == -math.inf):
            value = -200.0
        if not _finite(value) or value > MAX_DBFS:
            raise BadCue("bad_value", f"'dbfs' must be a number up to {MAX_DBFS:g} dBFS, got "
                         f"{describe(value)}")
        # the sensor's utterance markers (relative to its measured noise floor); any other
        # value of the optional 'event' field is an extra field and ignored
        event = obj.get("event")
        if event == "onset" or event == "offset":
            text = event
    elif code == CHARACTER_SPEECH:
        text = obj.get("state")
        if text is None:
            raise BadCue("missing_field", "character_speech cue needs 'state'")
        if text != "start" and text != "end":
            raise BadCue("bad_value", f"'state' must be 'start' or 'end', got {describe(text)}")
        if "duration_s" in obj:
            value = obj["duration_s"]
            if not _finite(value) or not 0 < value <= MAX_DURATION_S:
                raise BadCue("bad_value", f"'duration_s' must be > 0 and <= "
                             f"{MAX_DURATION_S:g} s, got {describe(value)}")
    elif code == ASR:
        text = obj.get("text")
        if text is None:
            raise BadCue("missing_field", "asr cue needs 'text'")
        if not isinstance(text, str):
            raise BadCue("bad_value", f"'text' must be a string, got {describe(text)}")
    return Cue(t, code, point, float(value), text)


class CueParser:
    """Turns a stream of cue dicts (or JSON lines) into :class:`Cue` records.

    Enforces non-decreasing ``t``, counts bad cues by kind in :attr:`bad`, counts good cues by
    type in :attr:`counts`, and calls ``warn(message)`` once per bad kind.
    """

    def __init__(self, scene, *, warn=None, source="cues"):
        self.scene = scene
        self.source = one_line(source)
        self.warn = warn
        self.bad = dict.fromkeys(BAD_CUE_KINDS, 0)
        self.counts = dict.fromkeys(CUE_TYPES, 0)
        self.last_t = -math.inf
        self.first_bad = None  # (where, kind, message) of the first bad cue

    def _reject(self, kind, message, where):
        self.bad[kind] += 1
        if self.first_bad is None:
            self.first_bad = (where, kind, message)
        if self.bad[kind] == 1 and self.warn is not None:
            self.warn(f"{self.source}{where}: skipped bad cue ({kind}): {message}; "
                      f"further '{kind}' cues are counted silently")

    def parse(self, obj, where=""):
        """One cue dict -> :class:`Cue`, or None (counted) when bad."""
        try:
            cue = cue_from_dict(obj, self.scene)
        except BadCue as exc:
            self._reject(exc.kind, str(exc), where)
            return None
        if cue.t < self.last_t:
            self._reject("time_backwards",
                         f"t={cue.t:g} s is before the previous cue's t={self.last_t:g} s", where)
            return None
        ref = self.last_t if self.last_t > -math.inf else 0.0
        if cue.t > MAX_SESSION_S:
            self._reject("time_jump", f"t={cue.t:g} s is later than {MAX_SESSION_S:g} s, the "
                         "longest session a replay runs", where)
            return None
        if cue.t > ref + MAX_CUE_GAP_S:
            self._reject("time_jump", f"t={cue.t:g} s is more than {MAX_CUE_GAP_S:g} s after "
                         f"{'the previous cue' if self.last_t > -math.inf else 'the start'} "
                         f"(t={ref:g} s)", where)
            return None
        self.last_t = cue.t
        self.counts[CUE_TYPES[cue.code]] += 1
        return cue

    def parse_line(self, line, line_no):
        """One JSON line (``str`` or UTF-8 ``bytes``) -> :class:`Cue`, or None (counted)."""
        where = f":{line_no}"
        if isinstance(line, bytes):
            if len(line) > MAX_LINE_BYTES:
                self._reject("malformed_json", f"line longer than {MAX_LINE_BYTES} bytes", where)
                return None
            try:
                line = line.decode("utf-8")
            except UnicodeDecodeError as exc:
                self._reject("malformed_json", f"not UTF-8 (byte 0x{line[exc.start]:02x} at "
                             f"column {exc.start + 1})", where)
                return None
        line = line.strip()
        if not line:
            return None
        try:
            # the shared strict reader: NaN/Infinity parse as markers, then fail as bad_value
            obj = parse_json(line, "line", max_depth=MAX_CUE_DEPTH)
        except InputError as exc:
            self._reject("malformed_json", str(exc).removeprefix("line: "), where)
            return None
        return self.parse(obj, where)

    @property
    def bad_total(self):
        return sum(self.bad.values())


def iter_cue_file(path, parser: CueParser):
    """Parsed cues of a JSON Lines file, streamed (flat memory); bad lines are skipped.

    The file is opened at once by the shared opener (a FIFO, a device or a folder is one
    :class:`InputError` line before anything runs); lines are read at most
    :data:`MAX_LINE_BYTES` + 1 bytes at a time, so a file without line breaks cannot fill
    the memory. A UTF-8 byte-order mark is dropped.
    """
    from gazeshare._io import open_input

    fh = open_input(path, what="a cue log")
    head = fh.peek(4)[:4]
    if head[:2] in (b"\xff\xfe", b"\xfe\xff"):
        fh.close()
        raise InputError(f"{one_line(path)}: a cue log is UTF-8 JSON Lines; this file looks "
                         "like UTF-16 (save it as UTF-8)")
    return _iter_lines(fh, parser)


def _iter_lines(fh, parser):
    with fh:
        line_no = 0
        limit = MAX_LINE_BYTES + 1
        while True:
            line = fh.readline(limit)
            if not line:
                return
            line_no += 1
            if line_no == 1 and line.startswith(b"\xef\xbb\xbf"):
                line = line[3:]
            if len(line) == limit and not line.endswith(b"\n"):
                while (more := fh.readline(limit)) and not more.endswith(b"\n"):
                    pass  # the rest of an over-long line
                parser._reject("malformed_json", f"line longer than {MAX_LINE_BYTES} bytes",
                               f":{line_no}")
                continue
            cue = parser.parse_line(line, line_no)
            if cue is not None:
                yield cue
