"""The articulated figure's kinematics: from the seven attention angles to joint transforms.

Numpy only (no viser): the browser scene, the tests and any other renderer share it. The
chain is the runtime's recording skeleton (:func:`gazeshare.runtime.character_skeleton`) and
its layering (:func:`gazeshare.runtime.joint_yaw_pitch_deg`): root yaw on the feet, the
torso angle split over spine (40 %) and chest (60 %), the head angle over neck (40 %) and
head (60 %), the eye angle on both eyes (or each eye its own, from the trace's per-eye
columns). Each joint's local rotation is ``Ry(yaw) @
Rx(-pitch)`` in its parent's frame, the character frame being +x to the character's left,
+y up, +z forward (toward the user), yaw positive to the left and pitch positive up.

The figure stands so that the midpoint of its eyes at rest is the origin of the character
frame, as the runtime's scene and cues assume.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from gazeshare.runtime import character_skeleton, joint_yaw_pitch_deg, quat_from_yaw_pitch

# figure joints, parent first: (name, parent, skeleton joint giving the offset and rotation)
CHAIN = (
    ("root", None, None),          # the feet on the floor: whole-body (root) yaw
    ("pelvis", "root", "Hips"),    # the Hips offset above the floor, no rotation of its own
    ("spine", "pelvis", "Spine"),
    ("chest", "spine", "Chest"),
    ("neck", "chest", "Neck"),
    ("head", "neck", "Head"),
    ("eye_left", "head", "LeftEye"),
    ("eye_right", "head", "RightEye"),
)
"""(figure joint, its parent, the recording skeleton's joint)."""

# rows of joint_yaw_pitch_deg (LAYERED_JOINTS = Hips, Spine, Chest, Neck, Head, LeftEye,
# RightEye) driving each figure joint; the Hips row (root yaw) drives "root"
_ROW = {"root": 0, "pelvis": None, "spine": 1, "chest": 2, "neck": 3, "head": 4,
        "eye_left": 5, "eye_right": 6}


@dataclass(frozen=True)
class FigureGeometry:
    """Joint offsets (metres, in the parent's frame) of a figure with this eye height."""

    eye_height_m: float
    offsets: dict  # figure joint -> (3,) offset from its parent
    rest_eyes_m: np.ndarray  # midpoint of the eyes at rest, above the root (the floor)

    @classmethod
    def for_eye_height(cls, eye_height_m: float = 1.55) -> "FigureGeometry":
        skel = character_skeleton(eye_height_m)
        offsets = {"root": np.zeros(3)}
        for name, _, joint in CHAIN[1:]:
            offsets[name] = np.asarray(skel.joint(joint).offset, dtype=float)
        rest = np.zeros(3)
        for name in ("pelvis", "spine", "chest", "neck", "head"):
            rest = rest + offsets[name]
        eyes = rest + 0.5 * (offsets["eye_left"] + offsets["eye_right"])
        return cls(float(eye_height_m), offsets, eyes)

    @property
    def root_position_m(self) -> np.ndarray:
        """Where the feet stand in the character frame (eyes at rest at the origin)."""
        return -self.rest_eyes_m


def local_rotations(pose, eyes=None) -> dict:
    """Local rotation quaternions ``(w, x, y, z)`` of every figure joint for ``pose``
    (the seven angles of a trace row: eye, head, torso yaw/pitch, root yaw), each eye with
    its own angles when ``eyes`` (left yaw, left pitch, right yaw, right pitch) is given."""
    yp = joint_yaw_pitch_deg(np.asarray(pose, dtype=float), eyes)
    q = quat_from_yaw_pitch(yp[:, 0], yp[:, 1])
    ident = np.array([1.0, 0.0, 0.0, 0.0])
    return {name: (ident if row is None else q[row]) for name, row in _ROW.items()}


def quat_rotate(q, v) -> np.ndarray:
    """Rotate vector ``v`` by the unit quaternion ``q = (w, x, y, z)``."""
    w, u = q[0], np.asarray(q[1:])
    v = np.asarray(v, dtype=float)
    return v + 2.0 * np.cross(u, np.cross(u, v) + w * v)


def quat_mul(a, b) -> np.ndarray:
    aw, ax, ay, az = a
    bw, bx, by, bz = b
    return np.array([aw * bw - ax * bx - ay * by - az * bz,
                     aw * bx + ax * bw + ay * bz - az * by,
                     aw * by - ax * bz + ay * bw + az * bx,
                     aw * bz + ax * by - ay * bx + az * bw])


def world_transforms(pose, geometry: FigureGeometry, origin_m=(0.0, 0.0, 0.0),
                     eyes=None) -> dict:
    """Each joint's world rotation and position, ``{name: (wxyz, position_m)}``, in the
    character frame shifted by ``origin_m`` (side-by-side figures)."""
    local = local_rotations(pose, eyes)
    out = {}
    for name, parent, _ in CHAIN:
        if parent is None:
            pos = geometry.root_position_m + np.asarray(origin_m, dtype=float)
            out[name] = (local[name], pos)
            continue
        pq, pp = out[parent]
        out[name] = (quat_mul(pq, local[name]), pp + quat_rotate(pq, geometry.offsets[name]))
    return out


def gaze_direction(pose, geometry: FigureGeometry, eyes=None, eye="eye_left") -> np.ndarray:
    """Unit direction of an eye's line of sight (its local +z) in the character frame."""
    q, _ = world_transforms(pose, geometry, eyes=eyes)[eye]
    return quat_rotate(q, (0.0, 0.0, 1.0))
