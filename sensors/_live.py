"""Live sessions: open the requested devices, merge their cues, record them, report faults.

:func:`open_live_source` is what ``gazeshare run`` calls for live inputs. The
returned :class:`LiveSource` never blocks: each sensor runs in its own thread and
pushes into one bounded queue; :meth:`LiveSource.poll` drains it.

Clock and replay contract: every cue is stamped on the source's
:class:`~gazeshare.sensors.SessionClock` (seconds since the session started).
``poll(now_s)`` returns the cues with ``t`` in ``(previous now_s, now_s]``, in
time order: a cue stamped later than ``now_s`` waits for a later poll, and a cue
that arrived late (stamped at or before the previous poll) is re-stamped just
after the previous poll, keeping its measured stamp as ``sensor_t``. A
controller that applies at each tick the cues with ``t <= tick time`` therefore
sees exactly the same cues at the same ticks when the recorded log is replayed,
so a recorded live session replays to the same trace.
"""

from __future__ import annotations

import contextlib
import json
import math
import os
import time
import urllib.parse
from pathlib import Path

from gazeshare.errors import InputError

from ._base import CueQueue, Faults, SessionClock

_AUDIO_SUFFIXES = {".wav", ".flac", ".ogg", ".aiff", ".aif", ".au"}


def _cue_order(cue):
    # Equal stamps from different sensors come in thread-timing order; break the tie by
    # source (a stable sort keeps each source's own order), so recorded logs replay alike.
    return cue["t"], str(cue.get("source", ""))


class LiveSource:
    """Merged cue stream of running sensors. ``poll()``, ``close()``, ``faults``."""

    def __init__(self, *, clock: SessionClock | None = None, record_cues=None,
                 queue_size: int = 8192):
        self.clock = clock or SessionClock()
        self.queue = CueQueue(queue_size)
        self._faults = Faults()
        self.workers: list = []
        self._pending: list = []
        self._last_now = -math.inf
        self.polled = 0
        self.file_wait_s = 0.5
        self.restamped = 0  # cues that arrived after their poll window (kept as sensor_t)
        self._record_path = None
        self._record_tmp = None
        self._record_fh = None
        if record_cues is not None:
            path = Path(record_cues)
            from gazeshare._io import new_temp_file

            self._record_path = path
            fd, self._record_tmp = new_temp_file(path)  # .NAME.XXXXXXXX.gz-tmp
            self._record_fh = os.fdopen(fd, "w", encoding="utf-8")

    @property
    def faults(self) -> list:
        """One-line fault reports so far (each kind once)."""
        return list(self._faults.reports)

    def now(self) -> float:
        return self.clock.now()

    def add(self, worker, *, start: bool = True) -> None:
        self.workers.append(worker)
        if start:
            worker.start()

    def report(self, key: str, message: str) -> None:
        self._faults.report(key, message)

    def _wait_for_files(self, now: float) -> None:
        """Wait (boundedly) until every running file replay has emitted its cues up to
        ``now``, so a tick never outruns a replay: at any clock speed the ticks see the
        file cues at the ticks of their stamps (deterministic). Live devices never wait."""
        files = [w for w in self.workers if getattr(w, "emitted_until_s", None) is not None]
        if not files:
            return
        deadline = None
        for w in files:
            while w.emitted_until_s <= now and not w.finished.is_set():
                if deadline is None:
                    deadline = time.monotonic() + self.file_wait_s
                elif time.monotonic() > deadline:
                    self._faults.report(f"{w.name}:behind",
                                        f"{w.name}: replay fell behind the ticks; its cues "
                                        "arrive late (re-stamped, measured stamp kept)")
                    return
                time.sleep(0.0005)

    def poll(self, now_s: float | None = None) -> list:
        """Cues stamped in ``(previous now_s, now_s]``, in time order (now_s: default the clock).

        With ``now_s`` given, running file replays are waited for until they have emitted
        their cues up to ``now_s`` (or the clock's now, if earlier; at most ``file_wait_s``
        wall seconds per poll)."""
        now = self.clock.now() if now_s is None else float(now_s)
        if now_s is not None:  # (a replay cannot be ahead of the clock: wait up to it only)
            self._wait_for_files(min(now, self.clock.now()))
        fresh = self.queue.drain()
        if fresh:
            self._pending.extend(fresh)
        if not self._pending:
            self._last_now = max(self._last_now, now)
            return []
        self._pending.sort(key=_cue_order)
        out = []
        keep = []
        lo = self._last_now
        for cue in self._pending:
            t = cue["t"]
            if t > now:
                keep.append(cue)
                continue
            if t <= lo:
                self.restamped += 1
                cue["sensor_t"] = t
                cue["t"] = min(now, math.nextafter(lo, math.inf) if lo > -math.inf else t)
            out.append(cue)
        out.sort(key=_cue_order)
        self._pending = keep
        self._last_now = max(self._last_now, now)
        self.polled += len(out)
        if self._record_fh is not None:
            for cue in out:
                self._record_fh.write(json.dumps(cue, separators=(",", ":")) + "\n")
        return out

    def finished(self) -> bool:
        """True when every sensor thread has ended (file replays at their end, the
        recogniser once their audio is decoded); their last cues may still await a poll."""
        return all(w.finished.is_set() for w in self.workers)

    def stats(self) -> dict:
        out = {"cues": self.polled, "dropped": self.queue.dropped, "restamped": self.restamped}
        for w in self.workers:
            entry = {}
            for key in ("poses", "malformed", "absurd", "frames", "missed", "blocks",
                        "overflows"):
                if hasattr(w, key):
                    entry[key] = getattr(w, key)
            if hasattr(w, "results"):
                entry["results"] = len(w.results)
            out[w.name] = entry
        return out

    def close(self, *, keep_log: bool = True) -> None:
        """Stop every sensor and finish the cue log (renamed into place atomically;
        ``keep_log=False`` deletes it instead, for a session that failed)."""
        for w in reversed(self.workers):
            with contextlib.suppress(Exception):
                w.close()
        fh, self._record_fh = self._record_fh, None
        if fh is not None:
            fh.flush()
            os.fsync(fh.fileno())
            fh.close()
            if keep_log:
                os.replace(self._record_tmp, self._record_path)
            else:
                with contextlib.suppress(FileNotFoundError):
                    os.unlink(self._record_tmp)

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


def _scene_object(scene):
    if scene is None:
        from gazeshare.runtime import default_scene

        return default_scene()
    if isinstance(scene, (str, os.PathLike)):
        from gazeshare.runtime import load_scene

        return load_scene(scene)
    return scene


def scene_lines(scene) -> tuple:
    """The user lines a scene's dialogue script reacts to (the recogniser's grammar)."""
    from ._asr import SHOP_LINES

    rules = getattr(getattr(scene, "dialogue", None), "rules", ()) or ()
    lines = []
    for rule in rules:
        for phrase in rule.match:
            if phrase not in lines:
                lines.append(phrase)
    return tuple(lines) or SHOP_LINES


def _options(query: str, flag: str, allowed: dict) -> dict:
    out = {}
    for key, values in urllib.parse.parse_qs(query, keep_blank_values=True).items():
        if key not in allowed:
            raise InputError(f"{flag}: unknown option {key!r} "
                             f"(allowed: {', '.join(sorted(allowed))})")
        try:
            out[allowed[key][0]] = allowed[key][1](values[-1])
        except ValueError as exc:
            from gazeshare._io import quote

            why = f" ({exc})" if str(exc).startswith("must") else ""
            raise InputError(f"{flag}: option {key}={quote(values[-1])} is not valid"
                             f"{why}") from None
    return out


def _sign(text):
    if text not in ("1", "-1", "+1", "1.0", "-1.0"):
        raise ValueError(text)
    return float(text)


def _number(low, high, low_open=False):
    """An option's number: ASCII decimal, finite, in the documented range."""
    from gazeshare._io import Range, parse_number

    rule = Range(low, high, low_open)

    def parse(text):
        try:
            return parse_number(text, "option", rule)
        except InputError as exc:
            raise ValueError(f"must be {rule.describe()}") from exc
    return parse


def _integer(low, high):
    from gazeshare._io import parse_integer

    def parse(text):
        try:
            return parse_integer(text, "option", low, high)
        except InputError as exc:
            raise ValueError(f"must be an integer in [{low}, {high}]") from exc
    return parse


def _model(text):
    if text not in ("ray", "eq9"):
        raise ValueError(text)
    return text


_HEAD_OPTIONS = {"yaw_sign": ("yaw_sign", _sign), "pitch_sign": ("pitch_sign", _sign),
                 "model": ("model", _model), "rate": ("max_rate_hz", _number(0.0, 1000.0, True)),
                 "silence_s": ("silence_s", _number(0.1, 600.0))}


def parse_head_tracker(spec: str):
    """``opentrack://HOST:PORT``, ``lsl://NAME``, ``lsl://?type=TYPE``, ``hatire://PORT``,
    or a head-track CSV file (``FILE.csv`` or ``file://FILE.csv``), with options
    ``?yaw_sign=-1&pitch_sign=-1&model=eq9&rate=60&silence_s=2`` -> ``(kind, kwargs)``."""
    flag = f"--head-tracker {spec}"
    if spec in ("opentrack", "lsl", "hatire"):
        spec += "://"
    if spec.startswith("file://") or "://" not in spec:
        path, _, query = spec[7:].partition("?") if spec.startswith("file://") \
            else spec.partition("?")
        path = urllib.parse.unquote(path)
        if not Path(path).is_file():
            raise InputError(f"{flag}: no such head-track file (or give opentrack://HOST:PORT, "
                             "lsl://NAME, lsl://?type=TYPE or hatire://PORT)")
        return "file", dict(_options(query, flag, _HEAD_OPTIONS), path=path)
    url = urllib.parse.urlsplit(spec)
    if url.scheme == "opentrack":
        allowed = dict(_HEAD_OPTIONS)
        kw = _options(url.query, flag, allowed)
        try:
            host = url.hostname or "127.0.0.1"
            port = 4242 if url.port is None else url.port  # 0: any free port
        except ValueError:
            raise InputError(f"{flag}: bad port (give opentrack://HOST:PORT, a port in "
                             "0-65535)") from None
        if url.netloc.endswith(":") or (url.netloc and not url.hostname):
            raise InputError(f"{flag}: a host or port is missing (give opentrack://HOST:PORT, "
                             "e.g. opentrack://127.0.0.1:4242)")
        import socket

        try:
            socket.getaddrinfo(host, port, socket.AF_INET, socket.SOCK_DGRAM)
        except (socket.gaierror, UnicodeError) as exc:
            raise InputError(f"{flag}: cannot use host {host!r} "
                             f"({getattr(exc, 'strerror', None) or exc})") from None
        return "opentrack", dict(kw, host=host, port=port)
    if url.scheme == "lsl":
        allowed = dict(_HEAD_OPTIONS, type=("stream_type", str), resolve_s=("resolve_s", _number(0.0, 600.0, True)))
        kw = _options(url.query, flag, allowed)
        name = urllib.parse.unquote(url.netloc + url.path).strip("/") or None
        if name is None and "stream_type" not in kw:
            raise InputError(f"{flag}: give a stream name (lsl://NAME) or type "
                             "(lsl://?type=HeadPose)")
        if name is not None and "stream_type" in kw:
            raise InputError(f"{flag}: give a stream name or a type, not both")
        if name is not None:
            kw["name"] = name
        return "lsl", kw
    if url.scheme == "hatire":
        allowed = dict(_HEAD_OPTIONS, baud=("baudrate", _integer(50, 4_000_000)))
        kw = _options(url.query, flag, allowed)
        port = urllib.parse.unquote(url.netloc + url.path)
        if not port:
            raise InputError(f"{flag}: give a serial port (hatire:///dev/ttyUSB0)")
        return "hatire", dict(kw, port=port)
    raise InputError(f"{flag}: expected opentrack://HOST:PORT, lsl://NAME, lsl://?type=TYPE "
                     "or hatire://PORT")


def _camera_source(camera):
    if isinstance(camera, int):
        return camera
    text = str(camera)
    if text.isdigit():
        return int(text)
    if not Path(text).is_file():
        raise InputError(f"--camera {text}: no such video file (or give a camera index: 0, 1 ...)")
    return text


def open_live_source(head_tracker=None, camera=None, mic=None, scene=None, record_cues=None,
                     asr=True, *, clock: SessionClock | None = None, lines=None,
                     strict: bool = False, start_s: float | None = None,
                     motion_config=None, level_config=None,
                     speed: float = 1.0) -> LiveSource:
    """Start the requested sensors and return their merged :class:`LiveSource`.

    ``head_tracker``: a URL or a head-track file (:func:`parse_head_tracker`);
    ``camera``: a camera index or a video file; ``mic``: ``"default"``, a device index or name, or a sound
    file to replay; ``scene``: a runtime Scene, a scene file, or None for the
    packaged weapon shop (its screen geometry maps head angles to pixels, its
    dialogue phrases are the recogniser's grammar unless ``lines`` is given);
    ``record_cues``: a JSON Lines path receiving every polled cue; ``asr``: run
    pocketsphinx on the microphone's utterances. File replays start together at
    ``start_s`` (default: now) on ``clock`` (default: a clock running ``speed`` times the
    wall clock, started when the sensors start; ``speed`` != 1 makes sense for files only).

    A device that cannot be opened becomes a fault line and the others still run;
    with ``strict`` it raises InputError instead. Bad specs always raise InputError.
    """
    from ._audio import MicSensor, WavReplay
    from ._camera import CameraSensor
    from ._headtrack import HatireSerial, HeadTrackFile, LslHeadPose, OpenTrackReceiver

    scene_obj = _scene_object(scene)
    head = parse_head_tracker(head_tracker) if head_tracker is not None else None
    cam = _camera_source(camera) if camera is not None else None
    mic_kind = mic_arg = None
    if mic is not None:
        text = str(mic)
        if isinstance(mic, int) or text.isdigit():
            mic_kind, mic_arg = "device", int(text)
        elif text == "default":
            mic_kind, mic_arg = "device", None
        elif os.path.isdir(text):
            raise InputError(f"--mic {text}: is a folder, not a sound file or a device name")
        elif Path(text).suffix.lower() in _AUDIO_SUFFIXES or Path(text).is_file():
            if not Path(text).is_file():
                raise InputError(f"--mic {text}: no such sound file")
            mic_kind, mic_arg = "file", text
        else:
            mic_kind, mic_arg = "device", text
    if clock is None and speed != 1.0:
        clock = SessionClock(speed=speed)
        own_clock = True
    else:
        own_clock = clock is None
    source = LiveSource(clock=clock, record_cues=record_cues)
    q, faults = source.queue, source._faults

    def attempt(what, make):
        try:
            worker = make()
        except InputError:  # a bad file named by the user, not a device fault
            source.close(keep_log=False)
            raise
        except (OSError, ValueError) as exc:
            # adapters name themselves ("camera 0: ..."); other errors get the input's name
            text = str(exc)
            same = text.split(" ", 1)[0].rstrip(":") == what.split(" ", 1)[0].rstrip(":")
            message = text if same else f"{what}: {text}"
            if strict:
                source.close(keep_log=False)
                raise InputError(message) from None
            source.report(f"{what}:open", message)
            return None
        source.add(worker, start=False)  # all start together below
        return worker

    if head is not None:
        kind, kw = head
        if kind == "file":
            attempt(f"head track {kw['path']}",
                    lambda: HeadTrackFile(source.clock, q, faults, geometry=scene_obj.screen,
                                          start_s=start_s, **kw))
        else:
            cls = {"opentrack": OpenTrackReceiver, "lsl": LslHeadPose,
                   "hatire": HatireSerial}[kind]
            attempt(f"{kind} {head_tracker}",
                    lambda: cls(source.clock, q, faults, geometry=scene_obj.screen, **kw))
    if cam is not None:
        attempt(f"camera {cam}", lambda: CameraSensor(source.clock, q, faults, source=cam,
                                                      config=motion_config, start_s=start_s))
    if mic_kind is not None:
        recogniser = None
        if asr:
            from ._asr import Recogniser

            recogniser = attempt("asr", lambda: Recogniser(
                source.clock, q, faults, lines=tuple(lines) if lines else scene_lines(scene_obj)))
        if mic_kind == "file":
            audio = attempt(f"mic {mic_arg}", lambda: WavReplay(
                source.clock, q, faults, path=mic_arg, start_s=start_s, config=level_config,
                recogniser=recogniser))
        else:
            audio = attempt(f"mic {mic_arg if mic_arg is not None else 'default'}",
                            lambda: MicSensor(source.clock, q, faults, device=mic_arg,
                                              config=level_config, recogniser=recogniser))
        if audio is None and recogniser is not None:  # no audio: no recogniser either
            source.workers.remove(recogniser)
            recogniser.close()
    # opening devices and loading the recogniser take time: a clock of our own starts now,
    # so the session's t = 0 is when the sensors start; file replays start together
    if own_clock:
        source.clock.restart()
    start = (0.0 if own_clock else source.clock.now()) if start_s is None else start_s
    for worker in source.workers:
        if getattr(worker, "start_s", False) is None:
            worker.start_s = start
        worker.start()
    return source
