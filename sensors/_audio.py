"""The user's speech level from a microphone or a WAV file (paper sec. 4, 6.3).

Per block (10 ms by default), :class:`LevelDetector`:

- level: RMS in dBFS, ``20 log10(rms)`` of samples in [-1, 1] (a full-scale
  square wave is 0 dBFS, a full-scale sine -3 dBFS), floored at -120;
- noise floor: the quietest block so far while calibrating, then the median of the
  first ``calibrate_s`` of blocks outside utterances, then tracked while nobody speaks
  (falls fast, rises slowly), never below ``floor_min_dbfs``;
- onset: the first block at or above ``floor + onset_db`` (and, with ``vad``,
  judged speech by WebRTC VAD) starts an utterance at once, so a reaction can
  follow within one block;
- offset (hysteresis): the utterance ends after ``hangover_s`` of blocks below
  ``floor + offset_db``.

Cues: ``{"t", "type": "speech_level", "dbfs"}`` every block (t = the block's
end), with ``"event": "onset"`` (plus ``floor_dbfs``, ``threshold_dbfs``) on the
block that starts an utterance and ``"event": "offset"`` (plus ``onset_t``,
``quiet_since_t``) on the block that ends it; when the input ends inside an utterance, one
more cue closes it (``"event": "offset"``, ``"end_of_input": true``, at the floor level).
Loudness for T_0 is the ``dbfs``.

Adapters: :class:`WavReplay` (soundfile; paced on the session clock; the floor measured
on the whole file up front, :func:`recording_floor_dbfs`) and
:class:`MicSensor` (sounddevice, imported when opened). Both pass 16 kHz int16
blocks and the utterance events to an optional recogniser (:mod:`._asr`).
"""

from __future__ import annotations

import collections
import math
import queue
from dataclasses import dataclass

import numpy as np

from ._base import Worker

SAMPLE_RATE_HZ = 16000


@dataclass(frozen=True)
class LevelConfig:
    block_s: float = 0.01
    onset_db: float = 12.0
    offset_db: float = 6.0
    hangover_s: float = 0.3
    calibrate_s: float = 0.3
    floor_min_dbfs: float = -70.0
    floor_rise_per_s: float = 0.5
    vad: int | None = None  # WebRTC VAD aggressiveness 0..3, or None for no VAD


def block_dbfs(block) -> float:
    """RMS level of one block of float samples in [-1, 1], in dBFS (>= -120)."""
    x = np.asarray(block, dtype=np.float64)
    if x.size == 0:
        return -120.0
    ms = float(np.dot(x.ravel(), x.ravel())) / x.size
    return max(-120.0, 10.0 * math.log10(ms)) if ms > 0 else -120.0


class LevelDetector:
    """Per-block level, noise floor and onset/offset with hysteresis (see module doc)."""

    def __init__(self, config: LevelConfig | None = None, sample_rate_hz: int = SAMPLE_RATE_HZ,
                 *, floor_dbfs: float | None = None):
        self.config = cfg = config or LevelConfig()
        self.sample_rate_hz = sample_rate_hz
        # a known floor (a recording's, measured beforehand) skips the calibration
        self.floor_dbfs = None if floor_dbfs is None else max(cfg.floor_min_dbfs,
                                                              float(floor_dbfs))
        self._calib: list | None = [] if floor_dbfs is None else None
        self._calib_n = max(1, int(round(cfg.calibrate_s / cfg.block_s)))
        self._hang_n = max(1, int(round(cfg.hangover_s / cfg.block_s)))
        self._rise = cfg.floor_rise_per_s * cfg.block_s  # dB per block
        self.active = False
        self.onset_t = None
        self._quiet = 0
        self._quiet_since = None
        self._vad = None
        if cfg.vad is not None:
            from gazeshare._optional import require

            webrtcvad = require("webrtcvad", "voice activity detection (vad)")

            if sample_rate_hz not in (8000, 16000, 32000, 48000) or \
                    round(cfg.block_s * 1000) not in (10, 20, 30):
                raise ValueError("VAD needs 8/16/32/48 kHz audio in 10, 20 or 30 ms blocks")
            self._vad = webrtcvad.Vad(int(cfg.vad))

    def threshold_dbfs(self) -> float:
        floor = self.config.floor_min_dbfs if self.floor_dbfs is None else self.floor_dbfs
        return floor + self.config.onset_db

    def process(self, block, t: float, pcm16: bytes | None = None) -> dict:
        """The ``speech_level`` cue of one block ending at session time ``t``."""
        cfg = self.config
        level = block_dbfs(block)
        cue = {"t": t, "type": "speech_level", "dbfs": round(level, 2)}
        if self.floor_dbfs is None or self._calib is not None:
            # calibrating: the floor is the quietest block so far (so speech at the very start
            # of a file still starts an utterance); after calibrate_s of blocks outside any
            # utterance it is their median, and tracked from then on
            if not self.active:
                self._calib.append(level)
                lowest = min(self._calib)
                self.floor_dbfs = max(cfg.floor_min_dbfs, lowest)
                if len(self._calib) >= self._calib_n:
                    self.floor_dbfs = max(cfg.floor_min_dbfs, float(np.median(self._calib)))
                    self._calib = None
                if len(self._calib or ()) == 1:
                    return cue  # the first block only sets the floor
        if not self.active:
            if level >= self.floor_dbfs + cfg.onset_db and self._is_speech(block, pcm16):
                if self._calib:
                    self._calib.pop()  # an utterance's first block is not noise
                self.active = True
                self.onset_t = t
                self._quiet = 0
                cue.update(event="onset", floor_dbfs=round(self.floor_dbfs, 2),
                           threshold_dbfs=round(self.floor_dbfs + cfg.onset_db, 2))
            elif level < self.floor_dbfs:
                self.floor_dbfs = max(cfg.floor_min_dbfs, 0.8 * self.floor_dbfs + 0.2 * level)
            else:
                self.floor_dbfs = min(level, self.floor_dbfs + self._rise)
            return cue
        if level < self.floor_dbfs + cfg.offset_db:
            if self._quiet == 0:
                self._quiet_since = t - cfg.block_s
            self._quiet += 1
            if self._quiet >= self._hang_n:
                self.active = False
                cue.update(event="offset", onset_t=round(self.onset_t, 4),
                           quiet_since_t=round(self._quiet_since, 4))
                self.onset_t = None
        else:
            self._quiet = 0
        return cue

    def finish(self, t: float) -> dict | None:
        """End of input at session time ``t``: the ``offset`` marker of an utterance still
        open (as a ``speech_level`` cue at the floor), else None."""
        if not self.active:
            return None
        self.active = False
        quiet = self._quiet_since if self._quiet else t
        cue = {"t": t, "type": "speech_level", "dbfs": round(self.floor_dbfs, 2),
               "event": "offset", "onset_t": round(self.onset_t, 4),
               "quiet_since_t": round(quiet, 4), "end_of_input": True}
        self.onset_t = None
        self._quiet = 0
        return cue

    def _is_speech(self, block, pcm16):
        if self._vad is None:
            return True
        if pcm16 is None:
            pcm16 = to_pcm16(block)
        return self._vad.is_speech(pcm16, self.sample_rate_hz)


def recording_floor_dbfs(samples, config: LevelConfig | None = None,
                         sample_rate_hz: int = SAMPLE_RATE_HZ, percentile: float = 10.0) -> float:
    """The noise floor of a whole recording: the ``percentile`` of its block levels (dBFS),
    at least ``floor_min_dbfs``. A file replay knows it up front, so speech at the very
    start of a file is an onset (a microphone calibrates on its first blocks instead)."""
    cfg = config or LevelConfig()
    n = max(1, int(round(cfg.block_s * sample_rate_hz)))
    x = np.asarray(samples, dtype=np.float64)
    nb = len(x) // n
    if nb == 0:
        return cfg.floor_min_dbfs
    ms = np.einsum("ij,ij->i", x[:nb * n].reshape(nb, n), x[:nb * n].reshape(nb, n)) / n
    db = np.where(ms > 0, 10.0 * np.log10(np.maximum(ms, 1e-300)), -120.0)
    return max(cfg.floor_min_dbfs, float(np.percentile(np.maximum(db, -120.0), percentile)))


def to_pcm16(block) -> bytes:
    return (np.clip(np.asarray(block, dtype=np.float32), -1.0, 1.0) * 32767.0) \
        .astype("<i2").tobytes()


SOUND_FILE_MAX_BYTES = 2 << 30
"""Sound files larger than this are refused before they are decoded."""
MIN_SOUND_RATE_HZ, MAX_SOUND_RATE_HZ = 4000, 384_000
"""Sample rates accepted from a sound file (a 1 Hz file is not a recording)."""


def _check_rate(rate, source) -> None:
    from gazeshare.errors import InputError

    if not MIN_SOUND_RATE_HZ <= rate <= MAX_SOUND_RATE_HZ:
        raise InputError(f"{source}: sample rate {rate} Hz is not a recording's "
                         f"(expected {MIN_SOUND_RATE_HZ}..{MAX_SOUND_RATE_HZ} Hz)")


def load_wav_mono(path, sample_rate_hz: int = SAMPLE_RATE_HZ) -> np.ndarray:
    """A sound file as float32 mono at ``sample_rate_hz`` (resampled if needed)."""
    from gazeshare._optional import require

    sf = require("soundfile", "reading sound files")

    from gazeshare.errors import InputError
    from gazeshare._io import check_input, one_line

    source = one_line(str(path))
    check_input(path, what="a sound file", max_bytes=SOUND_FILE_MAX_BYTES)
    check_wav_header(path, source)
    try:
        info = sf.info(str(path))
        _check_rate(info.samplerate, source)
        if info.frames <= 0:
            raise InputError(f"{source}: holds no audio (a header and no samples)")
        data, rate = sf.read(str(path), dtype="float32", always_2d=True)
    except InputError:
        raise
    except Exception as exc:  # soundfile's LibsndfileError, or a malformed header
        raise InputError(f"{source}: not a readable sound file ({one_line(exc)})") from None
    if len(data) < int(rate * 0.01):
        raise InputError(f"{source}: holds {len(data)} samples, less than one 10 ms block")
    bad = int(np.count_nonzero(~np.isfinite(data)))
    if bad:
        raise InputError(f"{source}: holds {bad} non-finite samples (NaN or infinity)")
    x = data.mean(axis=1)
    if rate != sample_rate_hz:
        from fractions import Fraction

        from scipy.signal import resample_poly

        # the ratio in small terms: 16000/383987 in lowest terms would build a filter of
        # millions of taps; within 1e-4 of it the sound is the same to the level detector
        # and the recogniser
        ratio = Fraction(int(sample_rate_hz), int(rate)).limit_denominator(MAX_RESAMPLE_TERM)
        x = resample_poly(x, ratio.numerator, ratio.denominator).astype(np.float32)
    return x


MAX_RESAMPLE_TERM = 1000
"""The largest up or down factor of a resampling (its filter has some 20 taps per unit)."""

_UNKNOWN_SIZE = (0, 0xFFFFFFFF)  # what a writer that streams puts before it knows the length


def check_wav_header(path, source) -> None:
    """Refuse a WAV file (RIFF/RIFX ``WAVE``) whose header contradicts itself or its bytes:
    a format chunk whose byte rate or block size disagree with its rate, channels and
    sample size, a sample size no decoder reads, a RIFF or data chunk longer than the file
    (a copy cut short), a second data chunk, or an RF64 file without its ``ds64`` chunk.
    Other sound files go to the decoder as they are."""
    import struct

    from gazeshare.errors import InputError

    with open(path, "rb") as fh:
        head = fh.read(12)
        if len(head) < 12 or head[8:12] != b"WAVE" or head[:4] not in (b"RIFF", b"RIFX", b"RF64"):
            return
        end = "<" if head[:4] != b"RIFX" else ">"
        size = fh.seek(0, 2)
        riff = struct.unpack(end + "I", head[4:8])[0]
        if head[:4] != b"RF64" and riff not in _UNKNOWN_SIZE and riff + 8 > size:
            raise InputError(f"{source}: the RIFF header declares {riff + 8} bytes but the file "
                             f"has {size}: the file is cut short")
        at, fmt, data = 12, None, 0
        while at + 8 <= size:
            fh.seek(at)
            tag, n = struct.unpack(end + "4sI", fh.read(8))
            if tag == b"fmt " and n >= 16:
                fmt = struct.unpack(end + "HHIIHH", fh.read(16))
            elif tag == b"data":
                data += 1
                if data > 1:
                    raise InputError(f"{source}: byte {at}: a second data chunk (a WAV file holds "
                                     "one)")
                if head[:4] != b"RF64" and n not in _UNKNOWN_SIZE and at + 8 + n > size:
                    raise InputError(f"{source}: the data chunk declares {n} bytes of audio but "
                                     f"{size - at - 8} follow: the file is cut short")
                if n in _UNKNOWN_SIZE or head[:4] == b"RF64":
                    break  # the audio runs to the end of the file
            at += 8 + n + (n & 1)
        if head[:4] == b"RF64" and not _has_ds64(fh, end):
            raise InputError(f"{source}: an RF64 file without its ds64 chunk")
    if fmt is None:
        return  # the decoder names what is missing
    code, channels, rate, byte_rate, align, bits = fmt
    _check_rate(rate, source)
    if code in (1, 3) and bits not in (8, 16, 24, 32, 64):
        raise InputError(f"{source}: {bits} bits per sample is not a PCM or float sample size")
    if code in (1, 3, 0xFFFE) and channels and bits and (
            align != channels * ((bits + 7) // 8) or byte_rate != rate * align):
        raise InputError(f"{source}: the format chunk contradicts itself: {channels} channel(s) "
                         f"of {bits} bits at {rate} Hz take {channels * ((bits + 7) // 8)} "
                         f"bytes a frame and {rate * channels * ((bits + 7) // 8)} a second, "
                         f"it says {align} and {byte_rate}")


def _has_ds64(fh, end) -> bool:
    import struct

    fh.seek(12)
    tag = fh.read(8)
    return len(tag) == 8 and struct.unpack(end + "4sI", tag)[0] == b"ds64"


class _AudioFrontEnd(Worker):
    """Level detection on blocks, forwarding utterances to an optional recogniser."""

    def __init__(self, clock, out, faults, *, config: LevelConfig | None = None,
                 recogniser=None, preroll_s: float = 0.2, floor_dbfs: float | None = None):
        super().__init__(clock, out, faults)
        self.config = config or LevelConfig()
        self.detector = LevelDetector(self.config, floor_dbfs=floor_dbfs)
        self.block_n = int(round(self.config.block_s * SAMPLE_RATE_HZ))
        self.recogniser = recogniser
        self._preroll = collections.deque(maxlen=max(1, int(round(preroll_s
                                                                  / self.config.block_s))))
        self.blocks = 0

    def handle_block(self, block: np.ndarray, t: float) -> dict:
        pcm = to_pcm16(block)
        cue = self.detector.process(block, t, pcm)
        cue["source"] = "mic"
        self.blocks += 1
        rec = self.recogniser
        event = cue.get("event")
        if rec is not None:
            if event == "onset":
                rec.submit(("onset", t, list(self._preroll) + [pcm]))
            elif self.detector.active:
                rec.submit(("audio", t, pcm))
            elif event == "offset":
                rec.submit(("offset", t, cue["onset_t"]))
        self._preroll.append(pcm)
        self.emit(cue)
        return cue

    def end_of_input(self, t: float) -> None:
        """The input ended at ``t``: close an open utterance (so the recogniser decodes it)
        and tell the recogniser that no more audio comes (its thread then finishes)."""
        cue = self.detector.finish(t)
        if cue is not None:
            cue["source"] = "mic"
            if self.recogniser is not None:
                self.recogniser.submit(("offset", t, cue["onset_t"]))
            self.emit(cue)
        if self.recogniser is not None:
            self.recogniser.submit(("end", t, None))


class WavReplay(_AudioFrontEnd):
    """Replays a sound file as if it were the microphone, paced on the session clock."""

    def __init__(self, clock, out, faults, *, path, start_s: float | None = None, **kw):
        samples = load_wav_mono(path)
        if kw.get("floor_dbfs") is None:
            kw["floor_dbfs"] = recording_floor_dbfs(samples, kw.get("config"))
        super().__init__(clock, out, faults, **kw)
        self.path = path
        self.name = f"mic {path}"
        self.samples = samples
        self.start_s = start_s
        self.emitted_until_s = -math.inf  # every cue stamped before this is out (a file)

    def _run(self):
        start = self.clock.now() if self.start_s is None else self.start_s
        n = self.block_n
        x = self.samples
        for i in range(len(x) // n):
            t = start + (i + 1) * self.config.block_s
            self.emitted_until_s = t
            if not self.clock.sleep_until(t, self.stop_event):
                return
            self.handle_block(x[i * n:(i + 1) * n], t)
        self.end_of_input(start + (len(x) // n) * self.config.block_s)
        self.faults.report(f"{self.name}:eof",
                           f"{self.name}: end of file after {len(x) / SAMPLE_RATE_HZ:.2f} s")


NO_DATA_S = 2.0
"""A live device that delivers nothing for this long is reported (once, one line)."""


def _sounddevice():
    from gazeshare._optional import require

    return require("sounddevice", "mic (a live microphone)")


class MicSensor(_AudioFrontEnd):
    """A live microphone through sounddevice (PortAudio): mono, 16 kHz, 10 ms blocks."""

    def __init__(self, clock, out, faults, *, device=None, **kw):
        super().__init__(clock, out, faults, **kw)
        sd = _sounddevice()
        self.name = f"mic {device if device is not None else 'default'}"
        try:
            devices = sd.query_devices()
        except Exception as exc:  # PortAudioError
            raise OSError(f"{self.name}: cannot list audio devices ({exc})") from None
        if not any(d.get("max_input_channels", 0) > 0 for d in devices):
            raise OSError(f"{self.name}: no audio input device found (PortAudio sees "
                          f"{len(devices)} devices)")
        try:
            sd.check_input_settings(device=device, channels=1, samplerate=SAMPLE_RATE_HZ,
                                    dtype="float32")
        except Exception as exc:  # PortAudioError, ValueError: no such device
            raise OSError(f"{self.name}: no usable audio input device ({exc})") from None
        self._blocks: queue.Queue = queue.Queue(maxsize=256)
        self.overflows = 0
        self._stream = sd.InputStream(device=device, channels=1, samplerate=SAMPLE_RATE_HZ,
                                      blocksize=self.block_n, dtype="float32",
                                      callback=self._callback)

    def _callback(self, indata, frames, time_info, status):
        if status.input_overflow:
            self.overflows += 1
            self.faults.report(f"{self.name}:overflow",
                               f"{self.name}: audio input overflow (blocks lost); continuing")
        try:
            self._blocks.put_nowait((self.clock.now(), indata[:, 0].copy()))
        except queue.Full:
            self.overflows += 1
            self.faults.report(f"{self.name}:backlog",
                               f"{self.name}: level detection fell behind; dropping blocks")

    def _run(self):
        self._stream.start()
        last = self.clock.now()
        while not self.stop_event.is_set():
            try:
                t, block = self._blocks.get(timeout=0.1)
                last = t
            except queue.Empty:
                if self.clock.now() - last > NO_DATA_S:
                    self.faults.report(f"{self.name}:silent",
                                       f"{self.name}: no audio for {NO_DATA_S:g} s; "
                                       "running on the other inputs")
                if not self._stream.active:
                    self.faults.report(f"{self.name}:stopped",
                                       f"{self.name}: audio stream stopped; "
                                       "running on the other inputs")
                    self.end_of_input(self.clock.now())
                    return
                continue
            self.handle_block(block, t)

    def _release(self):
        try:
            self._stream.stop()
            self._stream.close()
        except Exception:
            pass
