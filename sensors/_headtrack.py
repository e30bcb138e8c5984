"""Head trackers -> ``user_gaze`` cues: OpenTrack UDP, Lab Streaming Layer, Hatire serial.

Every adapter turns a head pose (yaw/pitch in degrees, gazeshare's sign conventions
after the adapter's ``yaw_sign``/``pitch_sign``) into the gaze point of
eq. 9-12 (:mod:`._gaze`) and emits ``{"t", "type": "user_gaze", "screen_px": [x, y],
"yaw_deg", "pitch_deg", "source"}``, at most ``max_rate_hz`` per second (the
newest pose wins). A pose whose ray misses the screen emits nothing.

Wire formats:

- OpenTrack "UDP over network": one 48-byte datagram of six little-endian
  doubles ``x, y, z`` (cm), ``yaw, pitch, roll`` (deg). Any other size, or a
  non-finite value, is counted in ``malformed`` and dropped.
- Hatire (Arduino serial, 30 bytes): ``int16 0xAAAA``, ``uint16 counter``,
  ``float32 gyro[3]`` = yaw, pitch, roll (deg), ``float32 acc[3]`` = x, y, z,
  ``int16 0x5555``; little-endian.
- LSL: any stream found by name or type; channels labelled ``yaw``/``pitch``
  (case-insensitive) are used, else 6 channels are read in OpenTrack order and
  3 channels as yaw, pitch, roll.
"""

from __future__ import annotations

import csv
import io
import math
import socket
import struct
import threading

import numpy as np

from ._base import CueQueue, Faults, SessionClock, Worker
from ._gaze import GazeMapper

OPENTRACK_PORT = 4242
_OPENTRACK = struct.Struct("<6d")
_HATIRE = struct.Struct("<HH3f3fH")
HATIRE_FRAME_BYTES = _HATIRE.size  # 30
_HATIRE_BEGIN = b"\xaa\xaa"
_HATIRE_END = 0x5555


def opentrack_datagram(x_cm=0.0, y_cm=0.0, z_cm=0.0, yaw_deg=0.0, pitch_deg=0.0,
                       roll_deg=0.0) -> bytes:
    """Encode one OpenTrack "UDP over network" datagram (48 bytes)."""
    return _OPENTRACK.pack(x_cm, y_cm, z_cm, yaw_deg, pitch_deg, roll_deg)


def decode_opentrack(data: bytes):
    """``(x_cm, y_cm, z_cm, yaw_deg, pitch_deg, roll_deg)``, or None when malformed."""
    if len(data) != _OPENTRACK.size:
        return None
    values = _OPENTRACK.unpack(data)
    if not all(math.isfinite(v) for v in values):
        return None
    return values


def hatire_frame(counter=0, yaw_deg=0.0, pitch_deg=0.0, roll_deg=0.0, x=0.0, y=0.0,
                 z=0.0) -> bytes:
    """Encode one Hatire serial frame (30 bytes)."""
    return _HATIRE.pack(0xAAAA, counter & 0xFFFF, yaw_deg, pitch_deg, roll_deg, x, y, z,
                        _HATIRE_END)


def parse_hatire(buffer: bytes):
    """Split a byte stream into Hatire frames.

    Returns ``(frames, rest, skipped)``: ``frames`` a list of ``(counter, yaw_deg,
    pitch_deg, roll_deg, x, y, z)``, ``rest`` the trailing bytes of an incomplete
    frame (prepend them to the next read), ``skipped`` how many bytes were
    discarded while resynchronising on the header.
    """
    frames = []
    skipped = 0
    i = 0
    n = len(buffer)
    while True:
        j = buffer.find(_HATIRE_BEGIN, i)
        if j < 0:
            keep = 1 if n > i and buffer[-1:] == b"\xaa" else 0
            skipped += n - i - keep
            return frames, bytes(buffer[n - keep:]), skipped
        skipped += j - i
        if n - j < HATIRE_FRAME_BYTES:
            return frames, bytes(buffer[j:]), skipped
        _, counter, yaw, pitch, roll, x, y, z, end = _HATIRE.unpack_from(buffer, j)
        if end != _HATIRE_END or not all(math.isfinite(v) for v in (yaw, pitch, roll)):
            skipped += 1
            i = j + 1
            continue
        frames.append((counter, yaw, pitch, roll, x, y, z))
        i = j + HATIRE_FRAME_BYTES


class _HeadSensor(Worker):
    """Shared pose -> gaze cue logic with rate limiting and silence detection."""

    def __init__(self, clock: SessionClock, out: CueQueue, faults: Faults, *,
                 geometry=None, model: str = "ray",
                 max_rate_hz: float = 60.0, silence_s: float = 2.0, yaw_sign: float = 1.0,
                 pitch_sign: float = 1.0):
        super().__init__(clock, out, faults)
        self.mapper = GazeMapper(geometry, model=model)
        # 10 % slack: poses at exactly the rate (60 Hz stamps rounded in a file, a tracker's
        # jitter) all pass instead of every other one
        self.min_interval_s = 0.9 / max_rate_hz if max_rate_hz else 0.0
        self.silence_s = float(silence_s)
        self.yaw_sign = float(yaw_sign)
        self.pitch_sign = float(pitch_sign)
        self.poses = 0
        self.malformed = 0
        self.absurd = 0  # finite poses no head can take (dropped, counted, reported once)
        self._last_emit_t = -math.inf
        self._last_pose_t = None

    def on_pose(self, t: float, yaw_deg: float, pitch_deg: float) -> None:
        self.poses += 1
        self._last_pose_t = t
        # no rate limit, no drop: a pose stamped a hair before the previous one (an LSL
        # clock-correction jitter) is still a pose, and would read as "too soon" here
        if self.min_interval_s and t - self._last_emit_t < self.min_interval_s:
            return
        yaw = self.yaw_sign * yaw_deg
        pitch = self.pitch_sign * pitch_deg
        if not (abs(yaw) <= 180.0 and abs(pitch) <= 90.0):  # also NaN
            self.absurd += 1
            self.faults.report(f"{self.name}:absurd",
                               f"{self.name}: dropping poses no head can take (first: yaw "
                               f"{yaw:.4g}, pitch {pitch:.4g} deg; yaw must be within +-180, "
                               "pitch +-90); they are counted, not used")
            return
        x, y = self.mapper(yaw, pitch)
        if math.isnan(x):  # looking away from the screen: no gaze point, a real pose
            return
        self._last_emit_t = t
        self.emit({"t": t, "type": "user_gaze", "screen_px": [round(x, 2), round(y, 2)],
                   "yaw_deg": round(yaw, 4), "pitch_deg": round(pitch, 4), "source": self.name})

    def check_silence(self, started_t: float) -> None:
        last = started_t if self._last_pose_t is None else self._last_pose_t
        if self.clock.now() - last > self.silence_s:
            self.faults.report(f"{self.name}:silence",
                               f"{self.name}: no head pose for {self.silence_s:g} s; "
                               "running on the other inputs")
        elif self.absurd and self.clock.now() - self._last_emit_t > self.silence_s \
                and self.poses > 0:
            self.faults.report(f"{self.name}:unusable",
                               f"{self.name}: no usable head pose for {self.silence_s:g} s "
                               f"({self.absurd} dropped as absurd so far); running on the "
                               "other inputs")


HEAD_TRACK_MAX_BYTES = 256 << 20
"""Head-track CSV files larger than this are refused before they are read."""


HEAD_TRACK_MAX_GAP_S = 60.0
"""Longest gap between two rows of a head-track CSV (a replay waits through it)."""


def read_head_track(path):
    """``(times, yaw_deg, pitch_deg)`` of a head track CSV (InputError on a bad file).

    Read by the shared opener (a FIFO or a device is refused at once; UTF-8, a BOM
    dropped) and the shared reading discipline: each column named once, every value an
    ASCII decimal finite number (yaw and pitch within +-360 deg), ``time_s``
    non-decreasing, no more than :data:`HEAD_TRACK_MAX_GAP_S` after the previous row (or
    after 0 for the first) and no later than the session bound ``MAX_SESSION_S``, so a
    replay never waits for ages; a bad row is one line naming its line number, exit 1.
    """
    from gazeshare.errors import InputError
    from gazeshare._io import Range, one_line, parse_number, read_input_text, unique_names
    from gazeshare.runtime._cues import MAX_SESSION_S

    source = one_line(str(path))
    text = read_input_text(path, what="a head-track CSV", max_bytes=HEAD_TRACK_MAX_BYTES)
    times, yaw, pitch = [], [], []
    angle = Range(-360.0, 360.0)
    try:
        reader = csv.reader(io.StringIO(text, newline=""), strict=True)
        header = next(reader, None)
        if header is None:
            raise InputError(f"{source}: file is empty")
        unique_names(header, f"{source}: line 1")
        cols = []
        for key in ("time_s", "yaw_deg", "pitch_deg"):
            if key not in header:
                raise InputError(f"{source}: missing column {key!r}")
            cols.append(header.index(key))
        prev = 0.0
        for row in reader:
            line_no = reader.line_num
            if not row:
                continue
            if len(row) != len(header):
                raise InputError(f"{source}: line {line_no}: row has {len(row)} fields, the "
                                 f"header {len(header)}")
            where = f"{source}: line {line_no}"
            t = parse_number(row[cols[0]], f"{where}: time_s", Range(0.0, MAX_SESSION_S))
            y = parse_number(row[cols[1]], f"{where}: yaw_deg", angle)
            p = parse_number(row[cols[2]], f"{where}: pitch_deg", angle)
            if times and t < times[-1]:
                raise InputError(f"{where}: time_s goes backwards")
            if t > prev + HEAD_TRACK_MAX_GAP_S:
                raise InputError(f"{where}: time_s jumps {t - prev:g} s (more than "
                                 f"{HEAD_TRACK_MAX_GAP_S:g} s) ahead")
            prev = t
            times.append(t)
            yaw.append(y)
            pitch.append(p)
    except csv.Error as exc:
        raise InputError(f"{source}: line {reader.line_num}: not a valid CSV row "
                         f"({one_line(exc)})") from None
    if not times:
        raise InputError(f"{source}: no poses (a header and no rows)")
    return np.array(times), np.array(yaw), np.array(pitch)


class HeadTrackFile(_HeadSensor):
    """Replays a head-track CSV (``time_s,yaw_deg,pitch_deg,...``; see ``read_head_track``)
    paced on the session clock: pose i at ``start_s + time_s[i]``, also its stamp. Its end
    is reported once and ends this sensor only (the session can then finish)."""

    def __init__(self, clock, out, faults, *, path, start_s: float | None = None, **kw):
        super().__init__(clock, out, faults, **kw)
        self.path = path
        self.name = f"head track {path}"
        self.times, self.yaw, self.pitch = read_head_track(path)
        self.start_s = start_s
        self.emitted_until_s = -math.inf  # every cue stamped before this is out

    def _run(self):
        start = self.clock.now() if self.start_s is None else self.start_s
        for t, y, p in zip(self.times.tolist(), self.yaw.tolist(), self.pitch.tolist()):
            self.emitted_until_s = start + t
            if not self.clock.sleep_until(start + t, self.stop_event):
                return
            self.on_pose(start + t, y, p)
        self.faults.report(f"{self.name}:eof",
                           f"{self.name}: end of file after {len(self.times)} poses")


class OpenTrackReceiver(_HeadSensor):
    """OpenTrack "UDP over network" receiver (binds ``host:port``, default 127.0.0.1:4242)."""

    def __init__(self, clock, out, faults, *, host: str = "127.0.0.1",
                 port: int = OPENTRACK_PORT, **kw):
        super().__init__(clock, out, faults, **kw)
        self.name = f"opentrack {host}:{port}"
        self._sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            self._sock.bind((host, int(port)))
        except OSError as exc:
            self._sock.close()
            raise OSError(f"opentrack: cannot bind UDP {host}:{port}: {exc.strerror}") from None
        self._sock.settimeout(0.1)
        self.address = self._sock.getsockname()

    def _run(self):
        started = self.clock.now()
        while not self.stop_event.is_set():
            try:
                data = self._sock.recv(2048)
            except socket.timeout:
                self.check_silence(started)
                continue
            except OSError:
                if self.stop_event.is_set():
                    return
                raise
            t = self.clock.now()
            pose = decode_opentrack(data)
            if pose is None:
                self.malformed += 1
                self.faults.report(f"{self.name}:malformed",
                                   f"{self.name}: dropping malformed datagrams "
                                   f"(first: {len(data)} bytes, expected 48)")
                continue
            self.on_pose(t, pose[3], pose[4])
            self.check_silence(started)

    def _release(self):
        self._sock.close()


class HatireSerial(_HeadSensor):
    """Hatire frames from a serial port (pyserial, imported when opened)."""

    def __init__(self, clock, out, faults, *, port: str, baudrate: int = 115200, **kw):
        super().__init__(clock, out, faults, **kw)
        self.name = f"hatire {port}"
        from gazeshare._optional import require

        serial = require("serial", "hatire (a serial head tracker)")
        try:
            # serial_for_url: device names and pyserial URLs (loop://, socket://HOST:PORT ...)
            self._serial = serial.serial_for_url(port, baudrate=baudrate, timeout=0.1)
        except (serial.SerialException, OSError) as exc:
            raise OSError(f"hatire: cannot open serial port {port}: {exc}") from None

    def _run(self):
        started = self.clock.now()
        rest = b""
        while not self.stop_event.is_set():
            chunk = self._serial.read(256)
            if not chunk:
                self.check_silence(started)
                continue
            t = self.clock.now()
            frames, rest, skipped = parse_hatire(rest + chunk)
            if skipped:
                self.malformed += 1
            for _, yaw, pitch, *_ in frames:
                self.on_pose(t, yaw, pitch)

    def _release(self):
        self._serial.close()


LSL_CONFIG = "[log]\nlevel = -1\n"
"""liblsl's own log (printed by the C++ library on stderr): warnings and errors only."""


def quiet_pylsl():
    """``pylsl``, with liblsl's log at warning level (its INFO lines stay off the terminal).

    The configuration must reach liblsl before its first call, so every import of pylsl in
    gazeshare goes through here.
    """
    from gazeshare._optional import require

    pylsl = require("pylsl", "lsl (Lab Streaming Layer)")
    try:
        pylsl.set_config_content(LSL_CONFIG)
    except Exception:  # an older liblsl without lsl_set_config_content: its default log
        pass
    return pylsl


def _lsl_channel_indices(info, n_channels: int):
    labels = []
    try:
        ch = info.desc().child("channels").child("channel")
        while not ch.empty() and len(labels) < n_channels:
            labels.append(ch.child_value("label").strip().lower())
            ch = ch.next_sibling()
    except Exception:  # an outlet without a description
        labels = []
    if "yaw" in labels and "pitch" in labels:
        return labels.index("yaw"), labels.index("pitch")
    for i, label in enumerate(labels):  # labels such as "head_yaw_deg"
        if "yaw" in label:
            j = next((k for k, lab in enumerate(labels) if "pitch" in lab), None)
            if j is not None:
                return i, j
    if n_channels == 6:
        return 3, 4
    if n_channels == 3:
        return 0, 1
    return None


class LslHeadPose(_HeadSensor):
    """A Lab Streaming Layer inlet on a head-pose stream, found by ``name`` or ``type``."""

    def __init__(self, clock, out, faults, *, name: str | None = None,
                 stream_type: str | None = None, resolve_s: float = 5.0, **kw):
        super().__init__(clock, out, faults, **kw)
        if (name is None) == (stream_type is None):
            raise ValueError("give exactly one of name or stream_type")
        self.prop, self.value = ("name", name) if name is not None else ("type", stream_type)
        self.name = f"lsl {self.prop}={self.value}"
        self.resolve_s = float(resolve_s)
        self.connected = threading.Event()
        self._pylsl = quiet_pylsl()
        self._inlet = None

    def _run(self):
        pylsl = self._pylsl
        found = []
        deadline = self.clock.now() + self.resolve_s * self.clock.speed
        while not found and not self.stop_event.is_set():
            found = pylsl.resolve_byprop(self.prop, self.value, timeout=0.5)
            if not found and self.clock.now() > deadline:
                self.faults.report(f"{self.name}:resolve",
                                   f"{self.name}: no such stream after {self.resolve_s:g} s; "
                                   "still looking")
        if self.stop_event.is_set():
            return
        inlet = pylsl.StreamInlet(found[0], max_buflen=2, recover=True)
        self._inlet = inlet
        info = inlet.info(timeout=5.0)  # the full description, with channel labels
        idx = _lsl_channel_indices(info, info.channel_count())
        if idx is None:
            self.faults.report(f"{self.name}:channels",
                               f"{self.name}: cannot tell yaw/pitch among "
                               f"{info.channel_count()} unlabelled channels; ignoring it")
            return
        inlet.open_stream(timeout=5.0)
        correction = inlet.time_correction(timeout=2.0)
        self.connected.set()
        started = self.clock.now()
        i_yaw, i_pitch = idx
        while not self.stop_event.is_set():
            samples, stamps = inlet.pull_chunk(timeout=0.1, max_samples=256)
            if not samples:
                self.check_silence(started)
                continue
            now = self.clock.now()
            local = pylsl.local_clock()
            for sample, stamp in zip(samples, stamps):
                age_s = max(0.0, local - (stamp + correction)) * self.clock.speed
                yaw, pitch = float(sample[i_yaw]), float(sample[i_pitch])
                if not (math.isfinite(yaw) and math.isfinite(pitch)):
                    self.malformed += 1
                    continue
                self.on_pose(now - age_s, yaw, pitch)

    def _release(self):
        inlet = self._inlet
        if inlet is not None:
            try:
                inlet.close_stream()
            except Exception:
                pass
