"""Scene configuration: where things are, and how sensor pixels map into the character frame.

The character frame (docs/runtime.md): origin at the character's eyes at rest, +x to the
character's left, +y up, +z forward toward the user, metres. Everything spatial in a scene
file is given in this frame, except the physical room of the paper's sec. 4.1 (screen, user,
webcam), which is given in the room's own terms and mapped through the virtual camera: the
screen is a window into the scene, and the virtual camera sits at the user's eye looking
along -z (toward the character), so a point ``(right, up, toward_screen)`` metres from the
user's eye lies at ``virtual_camera + (right, up, -toward_screen)`` in the character frame
(the user faces the character, so the user's right is the character's left, +x).

Numpy and stdlib only. See docs/runtime.md for the file format.
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass, field
from importlib import resources

from gazeshare.model import IMPORTANCE_SCALE
from gazeshare._io import (
    Checker,
    Range,
    describe,
    join,
    key_text,
    one_line,
    parse_json,
    read_json,
)

SCENE_FORMAT = "gazeshare.scene"
SCENE_SCHEMA_VERSION = 1
SCENE_MAX_BYTES = 1 << 20
"""Scene files larger than this are refused before they are read (real ones are a few KiB)."""


@dataclass(frozen=True)
class PointOfInterest:
    name: str
    position_m: tuple
    radius_m: float = 0.25
    importance: str = "low"


@dataclass(frozen=True)
class ScreenGeometry:
    """The physical screen and user of the paper's sec. 4.1 (fig. 8).

    ``width_m``/``height_m`` are W_s/H_s, ``window_px`` is (W_w, H_w), ``top_height_m`` is L
    (the screen's top edge above the floor), ``user_distance_m`` D, ``user_eye_height_m`` H_e,
    ``user_offset_m`` P (the user's standing position right of the screen centre, as the user
    faces the screen). The window fills the screen.
    """

    width_m: float = 1.6
    height_m: float = 0.9
    window_px: tuple = (1920, 1080)
    top_height_m: float = 1.9
    user_distance_m: float = 1.5
    user_eye_height_m: float = 1.6
    user_offset_m: float = 0.0

    def px_from_head(self, yaw_deg, pitch_deg):
        """Where on the window the user's head points (paper sec. 4.1, eq. 9-12).

        The exact ray-plane intersection of the head direction with the screen; eq. 9-12 are
        its linearisation in the angles. Yaw positive to the user's left, pitch up. The one
        scalar implementation: ``Scene.screen_px_from_head`` and the sensors'
        ``GazeMapper`` (model ``"ray"``) call it.
        """
        yaw = math.radians(yaw_deg)
        d = self.user_distance_m
        right = self.user_offset_m - d * math.tan(yaw)
        up = self.user_eye_height_m + d * math.tan(math.radians(pitch_deg)) / max(
            math.cos(yaw), 1e-9)
        w_px, h_px = self.window_px
        return ((right / self.width_m + 0.5) * w_px,
                (self.top_height_m - up) / self.height_m * h_px)


@dataclass(frozen=True)
class WebcamGeometry:
    """The user-facing camera: position in the room (right of the screen centre, height above
    the floor, distance in front of the screen plane), image size, horizontal field of view.
    ``mirrored`` images show the user as in a mirror (image right = the user's right)."""

    position_m: tuple = (0.0, 1.95, 0.0)
    image_px: tuple = (640, 480)
    hfov_deg: float = 60.0
    mirrored: bool = False


@dataclass(frozen=True)
class ControllerSettings:
    """Thresholds and durations of the conversation states and reflexive rules (docs/runtime.md)."""

    speech_threshold_dbfs: float = -45.0
    speech_onset_threshold_dbfs: float = -35.0
    speech_onset_window_s: float = 0.3
    speech_offset_hold_s: float = 0.4
    speaking_start_s: float = 1.0
    speaking_end_s: float = 1.0
    motion_threshold: float = 0.05
    motion_high_factor: float = 2.0
    motion_hold_s: float | None = None  # None: the motion rule's L_s
    speech_onset_hold_s: float | None = None  # None: the speech-onset rule's L_s
    mutual_gaze_aversion_probability: float = 0.8
    gaze_dwell_radius_m: float = 0.3
    importance_high_dwell_s: float = 4.0
    cue_timeout_s: float = 0.5
    retarget_threshold_deg: float = 2.0


@dataclass(frozen=True)
class DialogueRule:
    match: tuple  # lower-case phrases; any of them contained in the text fires the rule
    reply: str
    duration_s: float


@dataclass(frozen=True)
class DialogueScript:
    rules: tuple = ()
    reply_delay_s: float = 0.4


@dataclass(frozen=True)
class Scene:
    name: str = "scene"
    character_position_m: tuple = (0.0, 0.0, 0.0)
    character_yaw_deg: float = 0.0
    character_eye_height_m: float = 1.55
    face_radius_m: float = 0.15
    virtual_camera_m: tuple = (0.0, 0.0, 1.6)
    backdrop_z_m: float = -2.0
    screen: ScreenGeometry = field(default_factory=ScreenGeometry)
    webcam: WebcamGeometry = field(default_factory=WebcamGeometry)
    points_of_interest: dict = field(default_factory=dict)
    idle_targets: tuple = ()
    controller: ControllerSettings = field(default_factory=ControllerSettings)
    dialogue: DialogueScript = field(default_factory=DialogueScript)
    source: str = "<scene>"

    # -- pixel -> character frame ---------------------------------------------------------
    def screen_ray(self, x_px, y_px):
        """Origin and unit direction (character frame) of the user's line of sight through
        window pixel ``(x_px, y_px)`` (origin top-left, y down)."""
        s = self.screen
        w_px, h_px = s.window_px
        right = (x_px / w_px - 0.5) * s.width_m - s.user_offset_m
        up = (s.top_height_m - y_px / h_px * s.height_m) - s.user_eye_height_m
        return self.virtual_camera_m, _unit((right, up, -s.user_distance_m))

    def resolve_screen_px(self, x_px, y_px):
        """The scene point the user looks at through window pixel ``(x, y)``: the nearest
        point of interest or the character's face the sight line passes through, else where
        it meets the backdrop plane ``z = backdrop_z_m``."""
        origin, d = self.screen_ray(x_px, y_px)
        best, best_s = None, math.inf
        spheres = [((0.0, 0.0, 0.0), self.face_radius_m)]
        spheres += [(p.position_m, p.radius_m) for p in self.points_of_interest.values()]
        for centre, radius in spheres:
            s = _ray_sphere(origin, d, centre, radius)
            if s is not None and s < best_s:
                best, best_s = centre, s
        if best is not None:
            return tuple(float(c) for c in best)
        if d[2] < -1e-9:
            s = (self.backdrop_z_m - origin[2]) / d[2]
            if s > 0:
                return tuple(o + s * k for o, k in zip(origin, d))
        return tuple(o + 3.0 * k for o, k in zip(origin, d))

    def resolve_camera_px(self, x_px, y_px):
        """A webcam image point on the user (in the plane ``user_distance_m`` from the
        screen), in the character frame."""
        cam, s = self.webcam, self.screen
        w_px, h_px = cam.image_px
        f_px = 0.5 * w_px / math.tan(math.radians(cam.hfov_deg) / 2.0)
        # camera looks at the user; image right is the user's left unless mirrored
        img_x = (x_px - 0.5 * w_px) / f_px
        img_y = (y_px - 0.5 * h_px) / f_px
        depth = s.user_distance_m - cam.position_m[2]
        user_right = (img_x if cam.mirrored else -img_x) * depth  # from the camera axis
        room_right = cam.position_m[0] + user_right
        room_up = cam.position_m[1] - img_y * depth
        right = room_right - s.user_offset_m
        up = room_up - s.user_eye_height_m
        vc = self.virtual_camera_m
        return (vc[0] + right, vc[1] + up, vc[2])

    def screen_px_from_head(self, yaw_deg, pitch_deg):
        """Where on the window the user's head points (paper sec. 4.1, eq. 9-12): the
        exact ray-plane intersection, :meth:`ScreenGeometry.px_from_head` of ``screen``."""
        return self.screen.px_from_head(yaw_deg, pitch_deg)

    def poi_at(self, point_m):
        """The point of interest whose sphere contains ``point_m``, or None."""
        for p in self.points_of_interest.values():
            if _dist(point_m, p.position_m) <= p.radius_m:
                return p
        return None


def _unit(v):
    n = math.sqrt(v[0] * v[0] + v[1] * v[1] + v[2] * v[2])
    return (v[0] / n, v[1] / n, v[2] / n)


def _dist(a, b):
    return math.sqrt(sum((x - y) ** 2 for x, y in zip(a, b)))


def _ray_sphere(origin, d, centre, radius):
    oc = [o - c for o, c in zip(origin, centre)]
    b = sum(k * v for k, v in zip(d, oc))
    c = sum(v * v for v in oc) - radius * radius
    disc = b * b - c
    if disc < 0:
        return None
    s = -b - math.sqrt(disc)
    if s < 0:
        s = -b + math.sqrt(disc)
    return s if s >= 0 else None


# -- loading --------------------------------------------------------------------------------

# Bounds of every scene number: no physical size or time of a scene is below a micro-unit
# (a subnormal window size divides to infinity) or beyond a million.
_ANY = Range(-1e6, 1e6)
_POSITIVE = Range(1e-6, 1e6)
_NON_NEGATIVE = Range(0.0, 1e6)
_PIXELS = Range(1.0, 1e5)
MAX_DURATION_S = 3600.0
"""The longest duration, delay or hold a scene (or a cue) may give, seconds: no longer than
the longest replayed session (``MAX_SESSION_S``)."""


class _Reader(Checker):
    """The shared field checks, with messages ``<file>: field 'a.b': <what is wrong>``."""

    def __init__(self, source):
        super().__init__(source, label=lambda path: f"field '{path}'")

    def obj(self, value, path, allowed):
        if not isinstance(value, dict):
            self.fail(path, f"must be an object, got {describe(value)}")
        unknown = sorted(set(value) - set(allowed))
        if unknown:
            self.fail(join(path, key_text(unknown[0])),
                      f"unknown key (allowed: {', '.join(sorted(allowed))})")
        return value

    def num(self, value, path, *, positive=False, nonneg=False, lo=None, hi=None):
        rule = (_POSITIVE if positive else _NON_NEGATIVE if nonneg
                else Range(lo, hi) if lo is not None or hi is not None else _ANY)
        if rule is not _ANY and path.endswith("_s"):  # a duration, delay or hold
            rule = Range(rule.low, MAX_DURATION_S, rule.low_open)
        return self.number(value, path, rule)

    def vec(self, value, path, n, *, positive=False, rule=None):
        return self.numbers(value, path, n, rule or (_POSITIVE if positive else _ANY))

    def text(self, value, path):
        return self.string(value, path, nonempty=True)

    def flag(self, value, path):
        return self.boolean(value, path)


_TOP = {"format", "schema_version", "name", "character", "virtual_camera", "backdrop_z_m",
        "screen", "webcam", "points_of_interest", "idle_targets", "controller", "dialogue"}


def parse_scene(doc, source="<scene>") -> Scene:
    """Validate a decoded scene document and build a :class:`Scene` (no file access)."""
    r = _Reader(source)
    r.obj(doc, "", _TOP)
    if doc.get("format") != SCENE_FORMAT:
        r.fail("format", f"must be {SCENE_FORMAT!r}, got {describe(doc.get('format'))}")
    version = doc.get("schema_version")
    if isinstance(version, bool) or version != SCENE_SCHEMA_VERSION:
        r.fail("schema_version", f"must be {SCENE_SCHEMA_VERSION}, got {describe(version)}")
    kw = {"source": source}
    if "name" in doc:
        kw["name"] = r.text(doc["name"], "name")
    if "character" in doc:
        c = r.obj(doc["character"], "character",
                  {"position_m", "yaw_deg", "eye_height_m", "face_radius_m"})
        if "position_m" in c:
            kw["character_position_m"] = r.vec(c["position_m"], "character.position_m", 3)
        if "yaw_deg" in c:
            kw["character_yaw_deg"] = r.num(c["yaw_deg"], "character.yaw_deg", lo=-360, hi=360)
        if "eye_height_m" in c:
            kw["character_eye_height_m"] = r.num(c["eye_height_m"], "character.eye_height_m",
                                                 positive=True)
        if "face_radius_m" in c:
            kw["face_radius_m"] = r.num(c["face_radius_m"], "character.face_radius_m",
                                        positive=True)
    if "virtual_camera" in doc:
        v = r.obj(doc["virtual_camera"], "virtual_camera", {"position_m"})
        if "position_m" in v:
            kw["virtual_camera_m"] = r.vec(v["position_m"], "virtual_camera.position_m", 3)
            if kw["virtual_camera_m"][2] <= 0:
                r.fail("virtual_camera.position_m[2]", "the user must be in front of the "
                       f"character (z > 0), got {kw['virtual_camera_m'][2]:g}")
    if "backdrop_z_m" in doc:
        kw["backdrop_z_m"] = r.num(doc["backdrop_z_m"], "backdrop_z_m")
    if "screen" in doc:
        s = r.obj(doc["screen"], "screen", set(ScreenGeometry.__dataclass_fields__))
        sk = {}
        for key in ("width_m", "height_m", "top_height_m", "user_distance_m", "user_eye_height_m"):
            if key in s:
                sk[key] = r.num(s[key], f"screen.{key}", positive=True)
        if "user_offset_m" in s:
            sk["user_offset_m"] = r.num(s["user_offset_m"], "screen.user_offset_m")
        if "window_px" in s:
            sk["window_px"] = r.vec(s["window_px"], "screen.window_px", 2, rule=_PIXELS)
            for k, v in enumerate(sk["window_px"]):
                if v != round(v):
                    r.fail(f"screen.window_px[{k}]", f"must be whole pixels, got {v:g}")
        kw["screen"] = ScreenGeometry(**sk)
        if kw["screen"].height_m > kw["screen"].top_height_m:
            r.fail("screen.height_m", "the screen cannot be taller than its top edge's height "
                   "above the floor (screen.top_height_m)")
    if "webcam" in doc:
        w = r.obj(doc["webcam"], "webcam", set(WebcamGeometry.__dataclass_fields__))
        wk = {}
        if "position_m" in w:
            wk["position_m"] = r.vec(w["position_m"], "webcam.position_m", 3)
        if "image_px" in w:
            wk["image_px"] = r.vec(w["image_px"], "webcam.image_px", 2, rule=_PIXELS)
        if "hfov_deg" in w:
            wk["hfov_deg"] = r.num(w["hfov_deg"], "webcam.hfov_deg", lo=1.0, hi=179.0)
        if "mirrored" in w:
            wk["mirrored"] = r.flag(w["mirrored"], "webcam.mirrored")
        kw["webcam"] = WebcamGeometry(**wk)
    pois = {}
    if "points_of_interest" in doc:
        p = doc["points_of_interest"]
        if not isinstance(p, dict):
            r.fail("points_of_interest",
                   f"must be an object of named points, got {describe(p)}")
        for name, spec in p.items():
            path = join("points_of_interest", key_text(name))
            r.obj(spec, path, {"position_m", "radius_m", "importance"})
            if "position_m" not in spec:
                r.fail(f"{path}.position_m", "missing")
            imp = spec.get("importance", "low")
            if not isinstance(imp, str) or imp not in IMPORTANCE_SCALE:
                r.fail(f"{path}.importance",
                       f"must be one of {sorted(IMPORTANCE_SCALE)}, got {describe(imp)}")
            pois[name] = PointOfInterest(
                name, r.vec(spec["position_m"], f"{path}.position_m", 3),
                r.num(spec.get("radius_m", 0.25), f"{path}.radius_m", positive=True), imp,
            )
        kw["points_of_interest"] = pois
    if "idle_targets" in doc:
        t = doc["idle_targets"]
        if not isinstance(t, list):
            r.fail("idle_targets",
                   f"must be a list of point-of-interest names, got {describe(t)}")
        for i, name in enumerate(t):
            if not isinstance(name, str) or name not in pois:
                r.fail(f"idle_targets[{i}]", f"{describe(name)} is not a point of interest")
            if name in t[:i]:
                r.fail(f"idle_targets[{i}]", f"'{name}' is named twice (also "
                       f"idle_targets[{t.index(name)}])")
        kw["idle_targets"] = tuple(t)
    if "controller" in doc:
        c = r.obj(doc["controller"], "controller", set(ControllerSettings.__dataclass_fields__))
        ck = {}
        for key, value in c.items():
            path = f"controller.{key}"
            if key.endswith("_dbfs"):
                ck[key] = r.num(value, path, lo=-200.0, hi=20.0)
            elif key == "mutual_gaze_aversion_probability":
                ck[key] = r.num(value, path, lo=0.0, hi=1.0)
            elif value is None and key in ("motion_hold_s", "speech_onset_hold_s"):
                ck[key] = None
            else:
                ck[key] = r.num(value, path, nonneg=True)
        kw["controller"] = ControllerSettings(**ck)
    if "dialogue" in doc:
        kw["dialogue"] = _parse_dialogue(r, doc["dialogue"])
    return Scene(**kw)


def _parse_dialogue(r, d):
    r.obj(d, "dialogue", {"rules", "reply_delay_s"})
    rules = []
    seen = {}  # phrase -> the first rule that has it
    raw = d.get("rules", [])
    if not isinstance(raw, list):
        r.fail("dialogue.rules", f"must be a list, got {describe(raw)}")
    for i, rule in enumerate(raw):
        path = f"dialogue.rules[{i}]"
        r.obj(rule, path, {"match", "reply", "duration_s"})
        for key in ("match", "reply", "duration_s"):
            if key not in rule:
                r.fail(f"{path}.{key}", "missing")
        match = rule["match"]
        match = [match] if isinstance(match, str) else match
        if not isinstance(match, list) or not match:
            r.fail(f"{path}.match", "must be a phrase or a non-empty list of phrases")
        phrases = tuple(_normalise_text(r.text(m, f"{path}.match[{j}]"))
                        for j, m in enumerate(match))
        for j, phrase in enumerate(phrases):
            if not phrase:  # "" is in every line: the rule would answer everything
                r.fail(f"{path}.match[{j}]", "holds no word (letters or digits)")
            if phrase in seen:
                r.fail(f"{path}.match[{j}]", f"'{phrase}' is also a phrase of "
                       f"dialogue.rules[{seen[phrase]}], which answers it first")
            seen[phrase] = i
        rules.append(DialogueRule(phrases, r.text(rule["reply"], f"{path}.reply"),
                                  r.num(rule["duration_s"], f"{path}.duration_s", positive=True)))
    delay = r.num(d.get("reply_delay_s", 0.4), "dialogue.reply_delay_s", nonneg=True)
    return DialogueScript(tuple(rules), delay)


def _normalise_text(text):
    kept = "".join(ch if ch.isalnum() or ch == "'" else " " for ch in text.lower())
    return " ".join(kept.split())


def load_scene(path) -> Scene:
    """Read and validate a scene JSON file; bad files raise InputError with one line."""
    return parse_scene(read_json(path, what="a scene file", max_bytes=SCENE_MAX_BYTES),
                       one_line(os.fspath(path)))


DEFAULT_SCENE_FILE = "weapon_shop_scene.json"


def default_scene() -> Scene:
    """The packaged weapon-shop scene (paper sec. 7.1)."""
    text = resources.files("gazeshare.runtime").joinpath(DEFAULT_SCENE_FILE).read_text("utf-8")
    source = f"<packaged {DEFAULT_SCENE_FILE}>"
    return parse_scene(parse_json(text, source), source)
