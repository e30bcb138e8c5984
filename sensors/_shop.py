"""Recorded inputs of the paper's weapon-shop scene (sec. 7.1), generated reproducibly.

The user's side of the conversation as the three files a real session would
record: the microphone (a 16 kHz mono WAV: a quiet room noise floor and the two
lines spoken by espeak-ng), the webcam (an MJPG AVI of a face and a hand that
moves suddenly toward the head) and the head tracker (a CSV of head yaw/pitch at
60 Hz: looking around, at the spear on the wall for over 2 s and while asking
about it, then at the character's face for over 1 s while she answers).
:class:`OpenTrackSender` replays the head track as real OpenTrack UDP datagrams.

The lines are synthesised by ``espeak-ng`` when it is on PATH (voice
``en-us+f3``, 150 words/min, resampled to 16 kHz); otherwise the WAVs shipped in
``assets/`` (made the same way, espeak-ng 1.51) are used.
"""

from __future__ import annotations

import csv
import io
import math
import shutil
import socket
import subprocess
import tempfile
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path

import numpy as np

from gazeshare._io import atomic_path, atomic_write_text

from ._audio import SAMPLE_RATE_HZ, load_wav_mono
from ._base import Worker
from ._headtrack import opentrack_datagram, read_head_track

VOICE = "en-us+f3"
WORDS_PER_MIN = 150
ASSETS = {"Excuse me.": "excuse_me.wav", "How much is that spear?": "how_much_is_that_spear.wav"}


@dataclass(frozen=True)
class ShopTimeline:
    """When things happen on the user's side (session seconds)."""

    duration_s: float = 15.0
    utterances: tuple = ((0.8, "Excuse me."), (7.2, "How much is that spear?"))
    hand_move_s: float = 3.6  # the sudden movement toward the head
    hand_move_duration_s: float = 0.25
    hand_hold_s: float = 1.0
    hand_return_s: float = 4.0
    # > 2 s: joint attention; the user keeps looking at the spear while asking about it
    look_spear: tuple = (4.2, 9.6)
    # > 1 s: mutual gaze, while she answers (the reply starts about 2.2 s after the question's
    # onset: the recogniser, then the reply delay) and after, once the speech-onset rule's
    # hold (1.5 s) has ended: the rule ignores mutual gaze while it holds. Aversion is a draw
    # (P_uo = 0.8 for a character on the user), so the dwell lasts 3 s past the 1 s: many
    # draws, the character looks away in practically every run
    look_face: tuple = (9.6, 13.8)
    noise_floor_dbfs: float = -62.0
    wander_points_m: tuple = field(default=((-0.6, 0.35, -1.2), (0.5, -0.55, -1.2),
                                            (-1.0, -0.4, -1.2), (0.3, 0.45, -1.2)))
    wander_dwell_s: float = 0.9


def speak(text: str, *, use_espeak: bool | None = None) -> tuple:
    """``(samples float32 16 kHz, how)`` for one line: espeak-ng now, or the shipped WAV."""
    exe = shutil.which("espeak-ng")
    if use_espeak is None:
        use_espeak = exe is not None
    if use_espeak:
        if exe is None:
            raise OSError("espeak-ng is not on PATH")
        with tempfile.TemporaryDirectory() as tmp:
            out = Path(tmp) / "line.wav"
            subprocess.run([exe, "-v", VOICE, "-s", str(WORDS_PER_MIN), "-w", str(out), text],
                           check=True, capture_output=True, timeout=60)
            x = load_wav_mono(out)
        how = f"espeak-ng -v {VOICE} -s {WORDS_PER_MIN}"
    else:
        name = ASSETS.get(text)
        if name is None:
            raise OSError(f"no shipped recording of {text!r} and espeak-ng is not on PATH")
        with resources.as_file(resources.files("gazeshare.sensors").joinpath("assets", name)) as p:
            x = load_wav_mono(p)
        how = f"shipped assets/{name}"
    keep = np.flatnonzero(np.abs(x) > 10 ** (-50 / 20))
    if keep.size:
        x = x[keep[0]:keep[-1] + 1]
    return x.astype(np.float32), how


def write_user_audio(path, timeline: ShopTimeline = ShopTimeline(), *, seed: int = 0,
                     use_espeak: bool | None = None) -> list:
    """The user's microphone track; returns per line ``{text, onset_s, offset_s, how}``.

    ``onset_s`` is where the line's first sample above -50 dBFS lies in the file.
    """
    from gazeshare._optional import require

    sf = require("soundfile", "the demo's user voice")

    rng = np.random.default_rng(seed)
    n = int(round(timeline.duration_s * SAMPLE_RATE_HZ))
    rms = 10 ** (timeline.noise_floor_dbfs / 20)
    x = (rng.standard_normal(n) * rms).astype(np.float32)
    lines = []
    for onset_s, text in timeline.utterances:
        clip, how = speak(text, use_espeak=use_espeak)
        i = int(round(onset_s * SAMPLE_RATE_HZ))
        j = min(n, i + clip.size)
        x[i:j] += clip[: j - i]
        lines.append({"text": text, "onset_s": i / SAMPLE_RATE_HZ,
                      "offset_s": j / SAMPLE_RATE_HZ, "how": how})
    with atomic_path(path) as tmp:
        sf.write(str(tmp), np.clip(x, -1, 1), SAMPLE_RATE_HZ, subtype="PCM_16", format="WAV")
    return lines


def _hand_offset(t, tl: ShopTimeline):
    """Hand displacement fraction 0..1 from rest toward the head at time t."""
    a = tl.hand_move_s
    b = a + tl.hand_move_duration_s
    c = b + tl.hand_hold_s
    d = c + tl.hand_return_s
    if t < a or t >= d:
        return 0.0
    if t < b:
        u = (t - a) / (b - a)
    elif t < c:
        return 1.0
    else:
        u = 1.0 - (t - c) / (d - c)
    return u * u * (3 - 2 * u)


def write_user_video(path, timeline: ShopTimeline = ShopTimeline(), *, fps: float = 15.0,
                     size_px=(640, 480), seed: int = 0, quality: int = 70) -> dict:
    """The webcam: a face (topmost skin region) and a hand that moves suddenly; MJPG AVI.

    Returns the ground truth: face centre and the hand's rest/raised centres (pixels).
    """
    from gazeshare._optional import require

    cv2 = require("cv2", "the demo's webcam video (OpenCV)")

    w, h = size_px
    rng = np.random.default_rng(seed)
    face = (w * 0.5, h * 0.25)
    hand_rest = (w * 0.74, h * 0.83)
    hand_up = (w * 0.63, h * 0.33)
    skin = (140, 172, 226)  # BGR, hue about 21 deg
    n = int(round(timeline.duration_s * fps))
    base = np.empty((h, w, 3), np.uint8)
    base[:] = (72, 88, 80)  # wall: low saturation, not skin
    cv2.rectangle(base, (int(w * 0.32), int(h * 0.45)), (int(w * 0.68), h), (95, 52, 40), -1)
    with atomic_path(path, suffix=".avi") as tmp:
        writer = cv2.VideoWriter(str(tmp), cv2.VideoWriter_fourcc(*"MJPG"), fps, (w, h))
        if not writer.isOpened():
            raise OSError("OpenCV cannot write MJPG AVI here")
        writer.set(cv2.VIDEOWRITER_PROP_QUALITY, quality)
        for i in range(n):
            t = i / fps
            frame = base.copy()
            sway = 1.5 * math.sin(2 * math.pi * 0.3 * t)
            cv2.ellipse(frame, (int(face[0] + sway), int(face[1])),
                        (int(w * 0.07), int(h * 0.125)), 0, 0, 360, skin, -1)
            u = _hand_offset(t, timeline)
            hx = hand_rest[0] + u * (hand_up[0] - hand_rest[0])
            hy = hand_rest[1] + u * (hand_up[1] - hand_rest[1])
            cv2.ellipse(frame, (int(hx), int(hy)), (int(w * 0.05), int(h * 0.08)), 0, 0, 360,
                        skin, -1)
            noise = rng.integers(-2, 3, size=frame.shape, dtype=np.int16)
            frame = np.clip(frame.astype(np.int16) + noise, 0, 255).astype(np.uint8)
            writer.write(frame)
        writer.release()
    return {"face_px": face, "hand_rest_px": hand_rest, "hand_up_px": hand_up, "fps": fps,
            "frames": n}


def head_angles_deg(point_m, scene) -> tuple:
    """Head yaw (left +) and pitch (up +) that point the user's head at a scene point."""
    vc = scene.virtual_camera_m
    right = point_m[0] - vc[0]
    up = point_m[1] - vc[1]
    fwd = vc[2] - point_m[2]
    return (-math.degrees(math.atan2(right, fwd)),
            math.degrees(math.atan2(up, math.hypot(right, fwd))))


def head_track(scene, timeline: ShopTimeline = ShopTimeline(), *, rate_hz: float = 60.0,
               seed: int = 0, move_s: float = 0.25):
    """``(times, yaw_deg, pitch_deg, labels)`` of the user's head over the session."""
    rng = np.random.default_rng(seed)
    spear = scene.points_of_interest["spear"].position_m
    face = (0.0, 0.0, 0.0)
    segs = []  # (start_s, label, point)
    t = 0.0
    k = 0
    wander = timeline.wander_points_m
    while t < timeline.look_spear[0]:
        segs.append((t, "around", wander[k % len(wander)]))
        t += timeline.wander_dwell_s
        k += 1
    segs.append((timeline.look_spear[0], "spear", spear))
    t = timeline.look_spear[1]
    while t < timeline.look_face[0] - 1e-9:
        segs.append((t, "around", wander[k % len(wander)]))
        t += timeline.wander_dwell_s
        k += 1
    segs.append((timeline.look_face[0], "face", face))
    t = timeline.look_face[1]
    while t < timeline.duration_s:
        segs.append((t, "around", wander[k % len(wander)]))
        t += timeline.wander_dwell_s
        k += 1
    times = np.arange(0.0, timeline.duration_s, 1.0 / rate_hz)
    yaw = np.empty_like(times)
    pitch = np.empty_like(times)
    labels = []
    starts = [s[0] for s in segs]
    angles = [head_angles_deg(s[2], scene) for s in segs]
    for i, ti in enumerate(times):
        j = int(np.searchsorted(starts, ti, side="right")) - 1
        y1, p1 = angles[j]
        y0, p0 = angles[j - 1] if j > 0 else angles[j]
        u = min(1.0, (ti - starts[j]) / move_s)
        u = u * u * u * (10 - 15 * u + 6 * u * u)  # minimum jerk
        yaw[i] = y0 + u * (y1 - y0)
        pitch[i] = p0 + u * (p1 - p0)
        labels.append(segs[j][1])
    yaw += rng.normal(0.0, 0.15, yaw.shape)
    pitch += rng.normal(0.0, 0.15, pitch.shape)
    return times, yaw, pitch, labels


def write_head_track(path, scene, timeline: ShopTimeline = ShopTimeline(), **kw) -> None:
    """Head track CSV: ``time_s,yaw_deg,pitch_deg,roll_deg,x_cm,y_cm,z_cm,looking_at``."""
    times, yaw, pitch, labels = head_track(scene, timeline, **kw)
    buf = io.StringIO()
    wr = csv.writer(buf, lineterminator="\n")
    wr.writerow(["time_s", "yaw_deg", "pitch_deg", "roll_deg", "x_cm", "y_cm", "z_cm",
                 "looking_at"])
    for t, y, p, lab in zip(times, yaw, pitch, labels):
        wr.writerow([f"{t:.4f}", f"{y:.3f}", f"{p:.3f}", "0", "0", "0", "0", lab])
    atomic_write_text(path, buf.getvalue())


class OpenTrackSender(Worker):
    """Sends a head track as OpenTrack UDP datagrams, paced on the session clock."""

    name = "opentrack sender"

    def __init__(self, clock, out, faults, *, track, address, start_s: float = 0.0):
        super().__init__(clock, out, faults)
        self.times, self.yaw, self.pitch = track
        self.address = address
        self.start_s = start_s
        self.sent = 0
        self._sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)

    def _run(self):
        for t, y, p in zip(self.times, self.yaw, self.pitch):
            if not self.clock.sleep_until(self.start_s + t, self.stop_event):
                return
            try:
                self._sock.sendto(opentrack_datagram(0.0, 0.0, 0.0, float(y), float(p), 0.0),
                                  self.address)
            except OSError:
                if self.stop_event.is_set():
                    return
                raise
            self.sent += 1

    def _release(self):
        self._sock.close()
