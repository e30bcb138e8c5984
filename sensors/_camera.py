"""The user's sudden movements and face from a camera (paper sec. 4.2, eq. 13-14; sec. 5.1).

Per frame (:class:`MotionDetector`, OpenCV on a frame downscaled to
``process_width_px``):

1. Grayscale frame differencing, eq. 13: ``S_i = |f_{i+1} - f_i|``, moving where
   ``S_i > diff_threshold`` (8-bit grey levels).
2. A hue-based skin mask, eq. 14: skin hue is nearly constant, so pixels whose hue
   lies in ``hue_range_deg`` (wrapping through 0), with saturation and value in
   range (grey and dark pixels have no meaningful hue), are skin. OpenCV's 8-bit
   HSV stores hue/2 (0..179); we convert the degree limits. Eq. 14 as printed
   (``acos(((G-B)+(G-R)) / sqrt((G-B)^2 + (G-R)(B-R)))``) is the HSI hue formula
   with the channels permuted and the factor 1/2 dropped (its argument leaves
   [-1, 1], e.g. for pure green); :func:`hue_deg` is the HSI formula itself, and
   OpenCV's hexcone hue agrees with it within 2.3 deg on all 8-bit colours, the
   bound checked by the tests.
3. The centroid of the moving skin pixels locates the movement; its amount per
   unit time is ``moving skin area / image area / dt`` (fraction of the image per
   second). At or above ``amount_threshold_per_s`` a ``motion`` cue is emitted
   (``{"t", "type": "motion", "camera_px": [x, y], "amount": a, "area_px": n}``, full
   resolution pixels), then at most once per ``refractory_s`` while it stays above.
4. The topmost skin region of at least ``face_min_area_px`` is the user's face C_u
   (sec. 5.1): ``{"t", "type": "user_face", "camera_px": [x, y]}`` every
   ``face_interval_s``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ._base import Worker


@dataclass(frozen=True)
class MotionConfig:
    process_width_px: int = 320
    diff_threshold: int = 25
    hue_range_deg: tuple = (-20.0, 50.0)
    saturation_range: tuple = (0.15, 0.8)
    value_min: float = 0.25
    amount_threshold_per_s: float = 0.05
    refractory_s: float = 0.5
    face_interval_s: float = 0.5
    face_min_area_px: int = 400


def hue_deg(rgb) -> np.ndarray:
    """HSI hue in degrees [0, 360) of ``[..., (R, G, B)]`` (the formula eq. 14 intends)."""
    rgb = np.asarray(rgb, dtype=float)
    r, g, b = rgb[..., 0], rgb[..., 1], rgb[..., 2]
    num = 0.5 * ((r - g) + (r - b))
    den = np.sqrt((r - g) ** 2 + (r - b) * (g - b))
    with np.errstate(invalid="ignore", divide="ignore"):
        theta = np.degrees(np.arccos(np.clip(num / den, -1.0, 1.0)))
    theta = np.where(den > 0, theta, 0.0)
    return np.where(b <= g, theta, 360.0 - theta) % 360.0


def _cv2():
    import os

    from gazeshare._optional import require

    # OpenCV and its FFmpeg back end print their own lines on stderr (a missing device,
    # a damaged file): silenced, gazeshare says what went wrong in its one line
    os.environ.setdefault("OPENCV_LOG_LEVEL", "OFF")
    os.environ.setdefault("OPENCV_FFMPEG_LOGLEVEL", "-8")
    os.environ.setdefault("OPENCV_VIDEOIO_DEBUG", "0")
    cv2 = require("cv2", "camera (OpenCV)")
    try:
        cv2.utils.logging.setLogLevel(cv2.utils.logging.LOG_LEVEL_SILENT)
    except AttributeError:  # an OpenCV without the logging utilities
        pass
    return cv2


class MotionDetector:
    """Frame-by-frame motion and face detection; ``process(frame_bgr, t) -> list[cue]``."""

    def __init__(self, config: MotionConfig | None = None):
        self.config = config or MotionConfig()
        self._cv2 = _cv2()
        lo, hi = self.config.hue_range_deg
        if not -180 <= lo < hi <= 360 or hi - lo >= 360:
            raise ValueError(f"hue_range_deg must be an increasing pair within one turn, "
                             f"got {self.config.hue_range_deg}")
        s_lo, s_hi = (int(round(v * 255)) for v in self.config.saturation_range)
        v_lo = int(round(self.config.value_min * 255))
        # OpenCV 8-bit HSV: H in 0..179 is degrees / 2.
        ranges = []
        lo_h, hi_h = lo / 2.0, hi / 2.0
        if lo_h < 0:
            ranges.append((math.ceil(180 + lo_h), 179))
            lo_h = 0
        ranges.append((math.ceil(lo_h), min(179, math.floor(hi_h))))
        if hi_h >= 180:
            ranges.append((0, math.floor(hi_h - 180)))
        self._hsv_ranges = [(np.array([a, s_lo, v_lo], np.uint8),
                             np.array([b, s_hi, 255], np.uint8)) for a, b in ranges]
        self._prev_gray = None
        self._prev_t = None
        self._last_motion_t = -math.inf
        self._last_face_t = -math.inf
        self.last_amount = 0.0
        self.last_centroid_px = None
        self.frames = 0

    def skin_mask(self, frame_bgr) -> np.ndarray:
        """uint8 mask (255 = skin) of a BGR frame at its own resolution."""
        cv2 = self._cv2
        hsv = cv2.cvtColor(frame_bgr, cv2.COLOR_BGR2HSV)
        mask = None
        for lo, hi in self._hsv_ranges:
            m = cv2.inRange(hsv, lo, hi)
            mask = m if mask is None else cv2.bitwise_or(mask, m)
        return mask

    def process(self, frame_bgr, t: float) -> list:
        cv2 = self._cv2
        cfg = self.config
        h, w = frame_bgr.shape[:2]
        if w > cfg.process_width_px:
            scale = w / cfg.process_width_px
            small = cv2.resize(frame_bgr, (cfg.process_width_px, int(round(h / scale))),
                               interpolation=cv2.INTER_AREA)
        else:
            scale = 1.0
            small = frame_bgr
        self.frames += 1
        gray = cv2.cvtColor(small, cv2.COLOR_BGR2GRAY)
        skin = self.skin_mask(small)
        cues = []
        prev_gray, prev_t = self._prev_gray, self._prev_t
        self._prev_gray, self._prev_t = gray, t
        if prev_gray is not None and t > prev_t:
            diff = cv2.absdiff(gray, prev_gray)  # eq. 13
            _, moving = cv2.threshold(diff, cfg.diff_threshold, 255, cv2.THRESH_BINARY)
            moving_skin = cv2.bitwise_and(moving, skin)
            m = cv2.moments(moving_skin, binaryImage=True)
            area = m["m00"]
            self.last_amount = area / (gray.shape[0] * gray.shape[1]) / (t - prev_t)
            if area > 0:
                self.last_centroid_px = (float(m["m10"] / area * scale),
                                         float(m["m01"] / area * scale))
            if (self.last_amount >= cfg.amount_threshold_per_s
                    and t - self._last_motion_t >= cfg.refractory_s):
                self._last_motion_t = t
                cx, cy = self.last_centroid_px
                cues.append({"t": t, "type": "motion",
                             "camera_px": [round(cx, 1), round(cy, 1)],
                             "amount": round(self.last_amount, 5),
                             "area_px": int(round(area * scale * scale))})
        if t - self._last_face_t >= cfg.face_interval_s:
            face = self._topmost_region(skin, scale)
            if face is not None:
                self._last_face_t = t
                cues.append({"t": t, "type": "user_face",
                             "camera_px": [round(face[0], 1), round(face[1], 1)]})
        return cues

    def _topmost_region(self, skin, scale):
        cv2 = self._cv2
        n, _, stats, centroids = cv2.connectedComponentsWithStats(skin, connectivity=8)
        min_area = self.config.face_min_area_px / (scale * scale)
        best = None
        for i in range(1, n):
            if stats[i, cv2.CC_STAT_AREA] < min_area:
                continue
            if best is None or stats[i, cv2.CC_STAT_TOP] < stats[best, cv2.CC_STAT_TOP]:
                best = i
        if best is None:
            return None
        return float(centroids[best][0] * scale), float(centroids[best][1] * scale)


class CameraSensor(Worker):
    """OpenCV VideoCapture on a camera index or a video file, feeding a :class:`MotionDetector`.

    A file is paced on the session clock at its own frame rate (frame i at
    ``start_s + i / fps``); its end, like a camera that stops delivering frames,
    is reported once and ends this sensor only.
    """

    def __init__(self, clock, out, faults, *, source, config: MotionConfig | None = None,
                 start_s: float | None = None):
        super().__init__(clock, out, faults)
        cv2 = _cv2()
        self.source = source
        self.is_file = not isinstance(source, int)
        self.name = f"camera {source}"
        self._cap = cv2.VideoCapture(str(source) if self.is_file else int(source))
        if not self._cap.isOpened():
            self._cap.release()
            raise OSError(f"{self.name}: cannot open {'video file' if self.is_file else 'camera'}")
        fps = self._cap.get(cv2.CAP_PROP_FPS)
        self.fps = fps if fps and math.isfinite(fps) and 1 <= fps <= 1000 else 30.0
        self.detector = MotionDetector(config)
        self.start_s = start_s
        self.frames = 0
        self.missed = 0  # reads that delivered no frame (a device), counted in the summary
        # a file: every cue stamped before this is out (LiveSource.poll waits for it)
        self.emitted_until_s = -math.inf if self.is_file else None

    def _run(self):
        from ._audio import NO_DATA_S

        start = self.clock.now() if self.start_s is None else self.start_s
        misses = 0
        last = self.clock.now()
        while not self.stop_event.is_set():
            if not self.is_file and self.clock.now() - last > NO_DATA_S:
                self.faults.report(f"{self.name}:silent",
                                   f"{self.name}: no frame for {NO_DATA_S:g} s; running on "
                                   "the other inputs")
            if self.is_file:
                t = start + self.frames / self.fps
                self.emitted_until_s = t
                if not self.clock.sleep_until(t, self.stop_event):
                    return
            ok, frame = self._cap.read()
            if not ok or frame is None:
                if self.is_file:
                    self.faults.report(f"{self.name}:eof",
                                       f"{self.name}: end of file after {self.frames} frames")
                    return
                misses += 1
                self.missed += 1
                if misses >= 10:
                    self.faults.report(f"{self.name}:stopped",
                                       f"{self.name}: stopped delivering frames (unplugged?); "
                                       "running on the other inputs")
                    return
                self.stop_event.wait(0.05)
                continue
            misses = 0
            last = self.clock.now()
            if not self.is_file:
                t = self.clock.now()
            self.frames += 1
            for cue in self.detector.process(frame, t):
                cue["source"] = "camera"
                self.emit(cue)

    def close(self, timeout: float = 2.0):
        super().close(timeout)
        self._cap.release()
