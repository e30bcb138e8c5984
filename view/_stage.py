"""One character on a viser scene: the articulated figure and the runtime scene around it.

A :class:`Stage` owns the scene nodes under one prefix (``/run0`` ...): the figure's joints
as a kinematic tree of frames (``root > pelvis > spine > chest > neck > head > eyes``) whose
local transforms are :func:`gazeshare.view._figure.local_rotations` of the shown pose, and
the scene's things: the user's face, the screen, the points of interest, the attention
target, the motion location and the joint-attention region. :meth:`Stage.show` puts one
:class:`Frame` on it (the values of one trace row).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ._figure import CHAIN, FigureGeometry, local_rotations

# the look of things (RGB)
_BODY = (110, 135, 185)
_LIMB = (85, 105, 150)
_SKIN = (236, 198, 164)
_EYE_WHITE = (250, 250, 250)
_PUPIL = (20, 20, 30)
_GAZE = (220, 40, 40)
_USER = (240, 200, 120)
_SCREEN = (60, 60, 60)
_POI = (150, 150, 150)
_KIND_COLOURS = {"user": (40, 170, 60), "idle": (120, 120, 120), "motion": (240, 130, 20),
                 "joint": (150, 60, 200), "aversion": (60, 120, 200)}
GAZE_RAY_M = 1.4
_LID_H = 0.045  # the lid's height: it covers the eye ball (radius 0.021) when shut


@dataclass
class Frame:
    """What one trace row shows (character frame, degrees, seconds)."""

    t: float
    pose: np.ndarray  # (7,) eye, head, torso yaw/pitch, root yaw (POSE_FIELDS)
    conversation_state: str = ""
    attention_state: str = ""
    target_kind: str = ""
    target_m: tuple | None = None
    R: float = math.nan
    L_s: float = math.nan
    user_face_m: tuple | None = None
    motion_m: tuple | None = None  # the motion location while the motion rule holds
    joint_m: tuple | None = None  # the joint-attention region while it holds
    eyes: np.ndarray | None = None  # (4,) per-eye yaw/pitch (EYE_FIELDS); None: both = pose's
    lid_closed: float = 0.0  # 0 open .. 1 shut


class Stage:
    """The figure and the scene of ``scene`` (a :class:`gazeshare.runtime.Scene`) under
    ``prefix`` on ``api`` (a viser ``SceneApi``), shifted by ``origin_m``."""

    def __init__(self, api, scene, *, prefix="/run0", origin_m=(0.0, 0.0, 0.0), title=""):
        self.api = api
        self.scene = scene
        self.prefix = prefix
        self.origin_m = np.asarray(origin_m, dtype=float)
        self.geometry = FigureGeometry.for_eye_height(scene.character_eye_height_m)
        self.joints = {}
        self._last = {}
        self._pose = None
        self._lid_rest = {}
        self._build_room(title)
        self._build_figure()

    # -- building -------------------------------------------------------------------------
    def _p(self, *xyz):
        return tuple(float(v) for v in self.origin_m + np.asarray(xyz, dtype=float))

    def _build_room(self, title):
        api, s, pre = self.api, self.scene, self.prefix
        floor_y = -self.geometry.rest_eyes_m[1]
        api.add_grid(f"{pre}/floor", width=4.0, height=5.0, plane="xz", cell_size=0.25,
                     section_size=1.0, position=self._p(0.0, floor_y, 0.6))
        if title:
            api.add_label(f"{pre}/title", title, position=self._p(0.0, 0.45, 0.0),
                          anchor="bottom-center", font_screen_scale=1.2)
        # the screen: a window into the scene, W_s x H_s, D in front of the user's eye
        sc, vc = s.screen, np.asarray(s.virtual_camera_m, dtype=float)
        centre = vc + np.array([-sc.user_offset_m,
                                sc.top_height_m - 0.5 * sc.height_m - sc.user_eye_height_m,
                                -sc.user_distance_m])
        hw, hh = 0.5 * sc.width_m, 0.5 * sc.height_m
        corners = [centre + np.array(c) for c in ((-hw, -hh, 0), (hw, -hh, 0), (hw, hh, 0),
                                                  (-hw, hh, 0))]
        edges = np.array([[corners[i], corners[(i + 1) % 4]] for i in range(4)]) + self.origin_m
        api.add_line_segments(f"{pre}/screen", edges, _SCREEN, thickness=0.008)
        api.add_label(f"{pre}/screen_label", "screen", position=tuple(edges[2][1]),
                      anchor="bottom-left", font_screen_scale=0.8)
        for name, poi in s.points_of_interest.items():
            api.add_icosphere(f"{pre}/poi/{name}", radius=min(0.05, poi.radius_m), color=_POI,
                              subdivisions=2, position=self._p(*poi.position_m))
            api.add_label(f"{pre}/poi/{name}/label", name, position=(0.0, 0.06, 0.0),
                          anchor="bottom-center", font_screen_scale=0.8)
        self.user = api.add_icosphere(f"{pre}/user", radius=0.11, color=_USER, subdivisions=3,
                                      position=self._p(*s.virtual_camera_m))
        api.add_label(f"{pre}/user/label", "user", position=(0.0, 0.14, 0.0),
                      anchor="bottom-center", font_screen_scale=0.9)
        self.target = api.add_icosphere(f"{pre}/target", radius=0.035,
                                        color=_KIND_COLOURS["user"], subdivisions=2,
                                        position=self._p(*s.virtual_camera_m))
        self.motion = api.add_icosphere(f"{pre}/motion", radius=0.09,
                                        color=_KIND_COLOURS["motion"], opacity=0.45,
                                        subdivisions=2, visible=False)
        self.joint_region = api.add_icosphere(
            f"{pre}/joint_region", radius=float(s.controller.gaze_dwell_radius_m),
            color=_KIND_COLOURS["joint"], opacity=0.2, subdivisions=3, visible=False)

    def _build_figure(self):
        api, g, pre = self.api, self.geometry, f"{self.prefix}/figure"
        paths = {}
        for name, parent, _ in CHAIN:
            path = f"{pre}/{name}" if parent is None else f"{paths[parent]}/{name}"
            paths[name] = path
            pos = g.offsets[name] if parent is not None else g.root_position_m + self.origin_m
            self.joints[name] = api.add_frame(path, show_axes=False,
                                              position=tuple(float(v) for v in pos))
        self.paths = paths
        hips_y = float(g.offsets["pelvis"][1])
        root = paths["root"]
        for side, x in (("left", 0.1), ("right", -0.1)):  # +x is the character's left
            api.add_box(f"{root}/foot_{side}", _LIMB, (0.1, 0.05, 0.24), position=(x, 0.025, 0.05))
            api.add_box(f"{root}/leg_{side}", _LIMB, (0.11, hips_y - 0.05, 0.12),
                        position=(x, 0.05 + 0.5 * (hips_y - 0.05), 0.0))
        api.add_box(f"{paths['pelvis']}/body", _BODY, (0.32, 0.14, 0.19))
        api.add_box(f"{paths['spine']}/body", _BODY, (0.29, 0.2, 0.17), position=(0.0, 0.1, 0.0))
        api.add_box(f"{paths['chest']}/body", _BODY, (0.38, 0.22, 0.2), position=(0.0, 0.1, 0.0))
        for side, x in (("left", 0.23), ("right", -0.23)):
            api.add_box(f"{paths['chest']}/arm_{side}", _LIMB, (0.08, 0.5, 0.09),
                        position=(x, -0.05, 0.0))
        api.add_box(f"{paths['neck']}/body", _SKIN, (0.08, 0.11, 0.08), position=(0.0, 0.05, 0.0))
        head = paths["head"]
        api.add_icosphere(f"{head}/skull", radius=0.095, color=_SKIN, subdivisions=3,
                          position=(0.0, 0.07, -0.008))
        api.add_box(f"{head}/nose", _SKIN, (0.03, 0.04, 0.04), position=(0.0, 0.035, 0.095))
        api.add_box(f"{head}/hair", (70, 50, 40), (0.2, 0.05, 0.19), position=(0.0, 0.15, -0.02))
        ray = np.array([[[0.0, 0.0, 0.0], [0.0, 0.0, GAZE_RAY_M]]])
        for eye in ("eye_left", "eye_right"):
            e = paths[eye]
            api.add_icosphere(f"{e}/ball", radius=0.021, color=_EYE_WHITE, subdivisions=2)
            api.add_icosphere(f"{e}/pupil", radius=0.0085, color=_PUPIL, subdivisions=1,
                              position=(0.0, 0.0, 0.018))
            api.add_line_segments(f"{e}/gaze", ray, _GAZE, thickness=0.004)
        # the upper lids hang from the head (they do not turn with the eyes): a skin-coloured
        # shell above each eye, lowered over it as the lids close
        self.lids = {}
        for eye in ("eye_left", "eye_right"):
            x, y, z = (float(v) for v in g.offsets[eye])
            self._lid_rest[eye] = (x, y, z + 0.016)
            self.lids[eye] = api.add_box(f"{head}/lid_{eye}", _SKIN, (0.05, _LID_H, 0.03),
                                         position=self._lid_position(eye, 0.0))

    def _lid_position(self, eye, closed):
        """The lid's centre: just above the eye when open, over it when shut."""
        x, y, z = self._lid_rest[eye]
        return (x, y + _LID_H * (1.0 - float(closed)), z)

    # -- showing a frame ------------------------------------------------------------------
    def show(self, f: Frame) -> None:
        pose = np.asarray(f.pose, dtype=float)
        shown = pose if f.eyes is None else np.concatenate([pose, np.asarray(f.eyes, float)])
        if self._pose is None or not np.array_equal(shown, self._pose):  # settled: no work
            self._pose = shown.copy()
            for name, q in local_rotations(pose, f.eyes).items():
                self._set(self.joints[name], "wxyz", q)
        for eye, lid in self.lids.items():
            self._set(lid, "position", self._lid_position(eye, f.lid_closed))
        if f.user_face_m is not None:
            self._set(self.user, "position", self._p(*f.user_face_m))
        if f.target_m is not None:
            self._set(self.target, "position", self._p(*f.target_m))
            colour = _KIND_COLOURS.get(f.target_kind)
            if colour is not None:
                self._set(self.target, "color", colour)
        self._place(self.motion, f.motion_m)
        self._place(self.joint_region, f.joint_m)

    def _place(self, handle, point):
        if point is None:
            self._set(handle, "visible", False)
        else:
            self._set(handle, "position", self._p(*point))
            self._set(handle, "visible", True)

    def _set(self, handle, attr, value):
        # only what changed goes over the wire
        key = (id(handle), attr)
        v = tuple(float(x) for x in value) if isinstance(value, (tuple, list, np.ndarray)) \
            else value
        if self._last.get(key) == v:
            return
        self._last[key] = v
        setattr(handle, attr, value)
