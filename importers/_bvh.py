"""BVH motion capture as a recording: the skeleton mapping, forward kinematics of the
pelvis -> chest -> head chain, and head-on-torso / torso-on-pelvis yaw and pitch. The file
itself (hierarchy, channels, Euler orders) is read by :mod:`gazeshare.model`'s BVH module.

Conventions (docs/importers.md has the long form):

- Rotations are intrinsic Euler angles in each joint's own channel order
  (``Zrotation Xrotation Yrotation`` means ``R = Rz Rx Ry``,
  :meth:`gazeshare.model.BvhSkeleton.rotation_order`). Translations do not matter for
  orientations and are ignored.
- In the zero-rotation rest pose every joint frame is aligned with the file's
  frame, so an offset (and a sum of offsets) is a direction in any joint's local
  frame. Each segment (pelvis, chest, head) gets anatomical ``up`` and ``left``
  axes in its local frame, snapped to the nearest signed principal axis:
  ``up`` toward the next segment (head: its End Site), ``left`` from the first
  left-side minus right-side joints below it (hips, shoulders). A segment without
  such joints borrows them from its neighbour (head from chest); when no lateral
  joints exist at all, ``left = up x forward_axis`` (default ``+z``: BVH
  characters face +Z). ``forward = left x up`` (right-handed files).
- A child's yaw/pitch on its parent is the direction of the child's forward axis in
  the parent's (forward, left, up) frame: ``yaw = atan2(left, forward)`` (positive
  LEFT), ``pitch = atan2(up, horizontal)`` (positive UP). The rest pose is 0/0.
- ``root_yaw_deg`` is the pelvis forward axis in the horizontal plane of the
  file's ``up_axis`` (default ``+y``), unwrapped, positive to the left.
"""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np

from gazeshare.errors import InputError
from gazeshare.model import BvhMotion, read_bvh_motion as _read_bvh_file

from ._common import ANGLE_COLUMNS, AUX_COLUMNS, RECORDING_MAX_BYTES, Recording, Stream, clean_subject
from ._rotation import direction_yaw_pitch_deg, euler_intrinsic, unwrap_deg

# name -> the pelvis, chest and head joints (one parent-to-child chain)
SKELETONS = {
    "hips-spine-chest": {"pelvis": "Hips", "chest": "Chest", "head": "Head"},
    "cmu": {"pelvis": "Hips", "chest": "Spine1", "head": "Head"},
    "mixamo": {"pelvis": "Hips", "chest": "Spine2", "head": "Head"},
    "spine-only": {"pelvis": "Hips", "chest": "Spine", "head": "Head"},
}
# Prefixes that exporters put before joint names (Bandai's ``joint_Root``, Mixamo).
_PREFIXES = ("joint_", "mixamorig:", "mixamorig_", "mixamorig1:", "bip01_", "bip01 ", "j_")


def read_bvh_motion(path, *, check_units=True) -> BvhMotion:
    """A BVH file read by :func:`gazeshare.model.read_bvh_motion`, up to the recordings'
    size limit."""
    return _read_bvh_file(path, check_units=check_units, max_bytes=RECORDING_MAX_BYTES)


def _joints(motion) -> tuple:
    """The :class:`gazeshare.model.BvhJoint` of each joint, in file order (the indices
    below are into it)."""
    sk = motion.skeleton
    return tuple(sk.joint(n) for n in sk.order)


def _local_rotations(motion, k) -> np.ndarray:
    """Per-frame local rotation matrices of joint ``k``, shape (frames, 3, 3)."""
    name = motion.skeleton.order[k]
    axes = motion.skeleton.rotation_order(name)
    if not axes:
        return np.broadcast_to(np.eye(3), (motion.n_frames, 3, 3))
    cols = list(motion.skeleton.rotation_columns(name))
    return euler_intrinsic(axes, np.radians(motion.motion[:, cols]))


# ---------------------------------------------------------------------------
# skeleton mapping and anatomical axes


_AXES = {
    "+x": (1, 0, 0),
    "-x": (-1, 0, 0),
    "+y": (0, 1, 0),
    "-y": (0, -1, 0),
    "+z": (0, 0, 1),
    "-z": (0, 0, -1),
}


def _axis(spec, what):
    key = str(spec).strip().lower()
    if key in ("x", "y", "z"):
        key = "+" + key
    if key not in _AXES:
        raise InputError(f"{what}: axis must be one of {', '.join(_AXES)}, got {spec!r}")
    return np.array(_AXES[key], dtype=float)


def _fold(name: str) -> str:
    n = name.strip().lower()
    for p in _PREFIXES:
        if n.startswith(p) and len(n) > len(p):
            n = n[len(p) :]
            break
    return n


def load_skeleton_map(path) -> dict:
    """A user mapping: JSON ``{"pelvis": NAME, "chest": NAME, "head": NAME}``, optionally
    ``"axes": {"pelvis": {"up": "+y", "left": "+x"}, ...}``, ``"up_axis"``, ``"forward_axis"``.

    Read by the shared strict reader and checked field by field before use."""
    from gazeshare._io import Checker, one_line, read_json

    source = one_line(str(path))
    obj = read_json(path, what="a skeleton map", max_bytes=1 << 16)
    check = Checker(source)
    segments = ("pelvis", "chest", "head")
    if not isinstance(obj, dict):
        check.fail("", "expected a JSON object with pelvis/chest/head")
    check.obj(obj, "", required=segments, optional=("axes", "up_axis", "forward_axis"))
    out = {k: check.string(obj[k], k, nonempty=True) for k in segments}
    axis_names = tuple(_AXES) + ("x", "y", "z")

    def axis(value, where):
        check.string(value, where)
        if value.strip().lower() not in axis_names:
            check.fail(where, f"axis must be one of {', '.join(_AXES)}, got {value!r:.40}")
        return value

    for k in ("up_axis", "forward_axis"):
        if k in obj:
            out[k] = axis(obj[k], k)
    if "axes" in obj:
        axes = check.obj(obj["axes"], "axes", optional=segments)
        out["axes"] = {}
        for seg, spec in axes.items():
            check.obj(spec, f"axes.{seg}", optional=("up", "left"))
            out["axes"][seg] = {k: axis(v, f"axes.{seg}.{k}") for k, v in spec.items()}
    out["source"] = str(path)
    return out


def _resolve(motion: BvhMotion, mapping: dict):
    names = {}
    folded = {}
    for i, j in enumerate(_joints(motion)):
        folded.setdefault(_fold(j.name), i)
        names.setdefault(j.name, i)
    out = {}
    missing = []
    for seg in ("pelvis", "chest", "head"):
        want = mapping[seg]
        idx = names.get(want, folded.get(_fold(want)))
        if idx is None:
            missing.append(f"{seg} joint {want!r}")
        else:
            out[seg] = idx
    return out, missing


def resolve_skeleton(motion: BvhMotion, skeleton=None) -> dict:
    """Indices of the pelvis, chest and head joints.

    ``skeleton`` is None (try the shipped mappings in order), a shipped name, a
    mapping dict, or a path to a JSON mapping.
    """
    if skeleton is None or skeleton == "auto":
        tried = []
        for name, mapping in SKELETONS.items():
            out, missing = _resolve(motion, mapping)
            if not missing and _on_chain(motion, out):
                return {**out, "mapping": name}
            tried.append((len(missing), name, missing))
        tried.sort()
        n, name, missing = tried[0]
        names = ", ".join(motion.skeleton.order[:15])
        raise InputError(
            f"{motion.path}: no shipped skeleton mapping fits: {name!r} lacks {'; '.join(missing) or 'a pelvis>chest>head chain'} "
            f"(joints: {names}{' ...' if len(motion.skeleton.order) > 15 else ''}); give --skeleton MAP.json"
        )
    if isinstance(skeleton, (str, Path)) and str(skeleton) in SKELETONS:
        mapping, label = SKELETONS[str(skeleton)], str(skeleton)
    elif isinstance(skeleton, dict):
        mapping, label = skeleton, skeleton.get("source", "mapping")
    else:
        mapping = load_skeleton_map(skeleton)
        label = str(skeleton)
    out, missing = _resolve(motion, mapping)
    if missing:
        raise InputError(f"{motion.path}: missing {missing[0]} (skeleton mapping {label})")
    if not _on_chain(motion, out):
        raise InputError(
            f"{motion.path}: joints {mapping['pelvis']!r} > {mapping['chest']!r} > {mapping['head']!r} "
            f"are not one parent-to-child chain (skeleton mapping {label})"
        )
    return {**out, "mapping": label, "custom": mapping}


def _ancestors(motion, i):
    out = []
    while i >= 0:
        out.append(i)
        i = motion.skeleton.parents[i]
    return out  # i, parent, ..., root


def _on_chain(motion, seg):
    return (
        seg["chest"] in _ancestors(motion, seg["head"])
        and seg["pelvis"] in _ancestors(motion, seg["chest"])
        and seg["pelvis"] != seg["chest"] != seg["head"]
    )


def _path_down(motion, top, bottom):
    """Joints strictly below ``top`` down to and including ``bottom``."""
    anc = _ancestors(motion, bottom)
    return anc[: anc.index(top)][::-1]


def _rest_position(motion, top, joint):
    """Position of ``joint`` relative to ``top`` in the rest pose (sum of offsets)."""
    p = np.zeros(3)
    for k in _path_down(motion, top, joint):
        p += motion.skeleton.joint(motion.skeleton.order[k]).offset
    return p


def _side(name):
    n = _fold(name)
    raw = name.strip()
    if (
        re.match(r"^(left|l(?=[A-Z_.\s]))", raw)
        or re.search(r"([_.\s:]l|left)$", n)
        or n.startswith(("left", "l_", "l."))
    ):
        return "L"
    if (
        re.match(r"^(right|r(?=[A-Z_.\s]))", raw)
        or re.search(r"([_.\s:]r|right)$", n)
        or n.startswith(("right", "r_", "r."))
    ):
        return "R"
    return None


def _children(motion):
    kids = {i: [] for i in range(len(motion.skeleton.order))}
    for i, parent in enumerate(motion.skeleton.parents):
        if parent >= 0:
            kids[parent].append(i)
    return kids


def _lateral(motion, seg_joint, chain_child, kids):
    """First left and right joints with a non-zero rest position below ``seg_joint``,
    searching breadth-first outside the spine chain."""
    found = {}
    queue = [k for k in kids[seg_joint] if k != chain_child]
    while queue and len(found) < 2:
        nxt = []
        for k in queue:
            side = _side(motion.skeleton.order[k])
            pos = _rest_position(motion, seg_joint, k)
            if side and side not in found and np.linalg.norm(pos) > 1e-9:
                found[side] = pos
            nxt.extend(kids[k])
        queue = nxt
    if len(found) == 2:
        return found["L"] - found["R"]
    return None


def _snap(v):
    v = np.asarray(v, dtype=float)
    k = int(np.argmax(np.abs(v)))
    out = np.zeros(3)
    out[k] = np.sign(v[k])
    return out


def segment_axes(motion: BvhMotion, seg: dict, *, forward_axis="+z", overrides=None) -> dict:
    """Anatomical (forward, left, up) axes of pelvis, chest and head in their local frames."""
    kids = _children(motion)
    p, c, h = seg["pelvis"], seg["chest"], seg["head"]
    chain_pc = _path_down(motion, p, c)
    chain_ch = _path_down(motion, c, h)
    up = {
        "pelvis": _rest_position(motion, p, c),
        "chest": _rest_position(motion, c, h),
        "head": np.array(_joints(motion)[h].end_site or (0, 0, 0), dtype=float),
    }
    if np.linalg.norm(up["head"]) < 1e-9:
        up["head"] = up["chest"]
    for k in ("pelvis", "chest"):
        if np.linalg.norm(up[k]) < 1e-9:
            raise InputError(
                f"{motion.path}: {k} joint {motion.skeleton.order[seg[k]]!r} and the next segment "
                "coincide in the rest pose; give the axes in --skeleton MAP.json"
            )
    up = {k: _snap(v) for k, v in up.items()}
    left = {}
    for k, joint, child in (("pelvis", p, chain_pc[0]), ("chest", c, chain_ch[0])):
        v = _lateral(motion, joint, child, kids)
        if v is not None:
            v = v - np.dot(v, up[k]) * up[k]
            if np.linalg.norm(v) > 1e-9:
                left[k] = _snap(v)
    if "chest" not in left and "pelvis" in left:
        left["chest"] = left["pelvis"]
    if "pelvis" not in left and "chest" in left:
        left["pelvis"] = left["chest"]
    fwd = _axis(forward_axis, "forward_axis")
    for k in ("pelvis", "chest"):
        if k not in left:
            v = np.cross(up[k], fwd)
            if np.linalg.norm(v) < 1e-9:
                raise InputError(
                    f"{motion.path}: forward_axis {forward_axis} is the {k}'s up axis; give another"
                )
            left[k] = _snap(v)
    left["head"] = left["chest"]
    for k, spec in (overrides or {}).items():
        if k not in up:
            raise InputError(f"skeleton mapping: axes for unknown segment {k!r}")
        if "up" in spec:
            up[k] = _axis(spec["up"], f"axes.{k}.up")
        if "left" in spec:
            left[k] = _axis(spec["left"], f"axes.{k}.left")
    out = {}
    for k in ("pelvis", "chest", "head"):
        if abs(np.dot(up[k], left[k])) > 0.5:
            raise InputError(
                f"{motion.path}: could not tell the {k}'s up and left axes apart; give them in --skeleton MAP.json"
            )
        f = np.cross(left[k], up[k])
        out[k] = np.stack([f, left[k], up[k]], axis=1)  # columns: forward, left, up
    return out


def _chain_rotation(motion, joints, cache):
    r = None
    for k in joints:
        if k not in cache:
            cache[k] = _local_rotations(motion, k)
        r = cache[k] if r is None else r @ cache[k]
    if r is None:
        return np.broadcast_to(np.eye(3), (motion.n_frames, 3, 3))
    return r


def _relative_yaw_pitch(r_rel, a_parent, a_child):
    m = a_parent.T @ r_rel @ a_child
    return direction_yaw_pitch_deg(m[:, 0, 0], m[:, 1, 0], m[:, 2, 0])


def _tilt_deg(up_world, up_axis):
    """Angle (degrees) between a segment's up axis in the world and the world's up."""
    c = np.clip(up_world @ up_axis, -1.0, 1.0)
    return np.degrees(np.arccos(c))


def _leg_length(motion, seg):
    """Rest-pose path length from the pelvis down its longest branch outside the spine
    (hip, thigh, shank, foot): the body-size unit of the walking speed. Falls back to
    the pelvis-to-head length when the skeleton has no legs."""
    kids = _children(motion)
    joints = _joints(motion)
    spine = set(_path_down(motion, seg["pelvis"], seg["head"]))
    best = 0.0
    stack = [(k, 0.0) for k in kids[seg["pelvis"]] if k not in spine]
    while stack:
        k, d = stack.pop()
        d += float(np.linalg.norm(joints[k].offset))
        if joints[k].end_site is not None:
            best = max(best, d + float(np.linalg.norm(joints[k].end_site)))
        best = max(best, d)
        stack.extend((c, d) for c in kids[k])
    if best <= 0:
        best = float(np.linalg.norm(_rest_position(motion, seg["pelvis"], seg["head"])))
    return best


def _walk_speed(motion, seg, root_chain, cache, up):
    """Horizontal speed of the pelvis in leg lengths per second (smoothed over 0.25 s).

    The pelvis position comes from forward kinematics of the joints above it
    (offsets plus position channels); a file without position channels has a body
    that never travels (speed 0).
    """
    pos = np.zeros((motion.n_frames, 3))
    r_parent = None
    moved = False
    for k in root_chain:
        name = motion.skeleton.order[k]
        local = np.broadcast_to(np.asarray(motion.skeleton.joint(name).offset, dtype=float),
                                (motion.n_frames, 3)).copy()
        pc = motion.skeleton.position_columns(name)
        if pc:
            moved = True
            for col, ax in pc:
                local[:, ax] = motion.motion[:, col]  # a position channel replaces the offset
        pos = pos + (local if r_parent is None else np.einsum("nij,nj->ni", r_parent, local))
        if k not in cache:
            cache[k] = _local_rotations(motion, k)
        r_parent = cache[k] if r_parent is None else r_parent @ cache[k]
    if not moved or motion.n_frames < 3:
        return np.zeros(motion.n_frames)
    horiz = pos - np.outer(pos @ up, up)
    rate = 1.0 / motion.frame_time_s
    n = max(1, int(round(0.25 * rate)))
    pad = np.pad(horiz, ((n, n), (0, 0)), mode="edge")
    k = np.ones(n) / n
    sm = np.stack([np.convolve(pad[:, a], k, mode="same")[n:-n] for a in range(3)], axis=1)
    speed = np.linalg.norm(np.gradient(sm, axis=0), axis=1) * rate
    return speed / max(_leg_length(motion, seg), 1e-9)


def bvh_angles(motion: BvhMotion, skeleton=None, *, up_axis="+y", forward_axis="+z") -> dict:
    """Per-frame ``time_s``, head-on-torso, torso-on-pelvis and root yaw/pitch (degrees)."""
    seg = resolve_skeleton(motion, skeleton)
    custom = seg.get("custom") or {}
    up_axis = custom.get("up_axis", up_axis)
    forward_axis = custom.get("forward_axis", forward_axis)
    axes = segment_axes(motion, seg, forward_axis=forward_axis, overrides=custom.get("axes"))
    cache = {}
    r_pc = _chain_rotation(motion, _path_down(motion, seg["pelvis"], seg["chest"]), cache)
    r_ch = _chain_rotation(motion, _path_down(motion, seg["chest"], seg["head"]), cache)
    torso_yaw, torso_pitch = _relative_yaw_pitch(r_pc, axes["pelvis"], axes["chest"])
    head_yaw, head_pitch = _relative_yaw_pitch(r_ch, axes["chest"], axes["head"])
    root_chain = _ancestors(motion, seg["pelvis"])[::-1]
    r_world = _chain_rotation(motion, root_chain, cache)
    u = _axis(up_axis, "up_axis")
    f_ref = _axis(forward_axis, "forward_axis")
    if abs(np.dot(u, f_ref)) > 0.5:
        raise InputError(
            f"{motion.path}: up_axis {up_axis} and forward_axis {forward_axis} must differ"
        )
    l_ref = np.cross(u, f_ref)
    fwd_world = r_world @ axes["pelvis"][:, 0]
    root_yaw = np.degrees(np.arctan2(fwd_world @ l_ref, fwd_world @ f_ref))
    time_s = np.arange(motion.n_frames) * motion.frame_time_s
    # pose context: how upright the trunk is, and how fast the body travels
    r_chest = r_world @ r_pc
    tilt = np.maximum(_tilt_deg(r_world @ axes["pelvis"][:, 2], u),
                      _tilt_deg(r_chest @ axes["chest"][:, 2], u))
    return {
        "time_s": time_s,
        "head_yaw_deg": head_yaw,
        "head_pitch_deg": head_pitch,
        "torso_yaw_deg": torso_yaw,
        "torso_pitch_deg": torso_pitch,
        "root_yaw_deg": unwrap_deg(root_yaw),
        "walk_speed_leg_s": _walk_speed(motion, seg, root_chain, cache, u),
        "tilt_deg": tilt,
        "mapping": seg["mapping"],
        "joints": {k: motion.skeleton.order[seg[k]] for k in ("pelvis", "chest", "head")},
        "axes": axes,
    }


def _reference_first_frame(a) -> bool:
    """Frame 0 jumps to frame 1 by more than 5 deg and by more than 5x the largest later
    frame-to-frame change of any chain angle: a reference pose, not motion."""
    cols = ("head_yaw_deg", "head_pitch_deg", "torso_yaw_deg", "torso_pitch_deg", "root_yaw_deg")
    x = np.stack([np.asarray(a[c], dtype=float) for c in cols], axis=1)
    if len(x) < 10:
        return False
    d = np.abs(np.diff(x, axis=0)).max(axis=1)
    later = float(np.nanmax(d[1:]))
    return bool(d[0] > 5.0 and d[0] > 5.0 * later)


def read_bvh(
    path, *, skeleton=None, up_axis="+y", forward_axis="+z", subject=None, check_units=True
) -> Recording:
    """Read a BVH file into a :class:`Recording` with one ``body`` stream
    (head-on-torso, torso-on-pelvis, root yaw; no eye)."""
    motion = read_bvh_motion(path, check_units=check_units)
    a = bvh_angles(motion, skeleton, up_axis=up_axis, forward_axis=forward_axis)
    angles = {k: a[k] for k in (*ANGLE_COLUMNS, *AUX_COLUMNS) if k in a}  # no eye in a BVH
    j = a["joints"]
    notes = [
        f"BVH {Path(path).name}: {motion.n_frames} frames at {1 / motion.frame_time_s:.1f} Hz; "
        f"skeleton mapping {a['mapping']!r}: pelvis {j['pelvis']}, chest {j['chest']}, head {j['head']}; "
        "no eye channel (gaze-in-world = root + torso + head)",
    ]
    if _reference_first_frame(a):
        # exporters (the CMU conversions) put a reference pose in frame 0: drop it
        angles = {k: np.asarray(v)[1:] for k, v in angles.items()}
        a["time_s"] = a["time_s"][1:]
        notes.append("frame 0 is a reference pose (it jumps to frame 1 by far more than any "
                     "later frame-to-frame change): left out")
    walking = float(np.mean(angles["walk_speed_leg_s"] > 0.3))
    if walking > 0:
        notes.append(f"the body travels (pelvis faster than 0.3 leg lengths/s) in "
                     f"{100 * walking:.0f}% of the frames")
    notes = tuple(notes)
    return Recording(
        subject=subject or clean_subject(path),
        streams=(Stream("body", a["time_s"], angles, str(path)),),
        head_reference="torso",
        source=str(path),
        notes=notes,
        format="bvh",
    )
