"""BVH motion capture: hierarchy, per-joint channel orders, forward kinematics of
the pelvis -> chest -> head chain, and head-on-torso / torso-on-pelvis yaw and pitch.

Conventions (docs/importers.md has the long form):

- Rotations are intrinsic Euler angles in each joint's own channel order
  (``Zrotation Xrotation Yrotation`` means ``R = Rz Rx Ry``); orders may differ
  between joints. Translations do not matter for orientations and are ignored.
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

import dataclasses
import math
import re
import warnings
from pathlib import Path

import numpy as np

from gazeshare.errors import InputError
from gazeshare._io import (
    check_declared,
    decode_utf8,
    one_line,
    parse_integer,
    parse_number,
    quote,
    read_input_bytes,
)

from ._common import ANGLE_COLUMNS, AUX_COLUMNS, RECORDING_MAX_BYTES, Recording, Stream, clean_subject
from ._rotation import direction_yaw_pitch_deg, euler_intrinsic, unwrap_deg

# what no plain decimal number holds (np.fromstring would read inf, nan and hex)
_NOT_DECIMAL = re.compile(r"[^0-9eE+\-. \t\r\n\f\v]")
_ROT = {"xrotation": "X", "yrotation": "Y", "zrotation": "Z"}
_POS = {"xposition", "yposition", "zposition"}

# name -> the pelvis, chest and head joints (one parent-to-child chain)
SKELETONS = {
    "hips-spine-chest": {"pelvis": "Hips", "chest": "Chest", "head": "Head"},
    "cmu": {"pelvis": "Hips", "chest": "Spine1", "head": "Head"},
    "mixamo": {"pelvis": "Hips", "chest": "Spine2", "head": "Head"},
    "spine-only": {"pelvis": "Hips", "chest": "Spine", "head": "Head"},
}
# Prefixes that exporters put before joint names (Bandai's ``joint_Root``, Mixamo).
_PREFIXES = ("joint_", "mixamorig:", "mixamorig_", "mixamorig1:", "bip01_", "bip01 ", "j_")


@dataclasses.dataclass(frozen=True)
class BvhJoint:
    name: str
    parent: int  # -1 for a root
    offset: tuple
    channels: tuple  # lower-case channel names in file order
    first_column: int  # index of the joint's first channel in a frame row
    end_site: tuple | None = None  # offset of an End Site child, if any


@dataclasses.dataclass(frozen=True)
class BvhMotion:
    """A parsed BVH file: joints (file order) and the motion matrix (frames x channels)."""

    joints: tuple
    frame_time_s: float
    motion: np.ndarray
    path: str = ""

    @property
    def n_frames(self) -> int:
        return self.motion.shape[0]

    def index(self, name: str) -> int:
        for i, j in enumerate(self.joints):
            if j.name == name:
                return i
        raise KeyError(name)

    def local_rotations(self, joint: int) -> np.ndarray:
        """Per-frame local rotation matrices of one joint, shape (frames, 3, 3)."""
        j = self.joints[joint]
        order = "".join(_ROT[c] for c in j.channels if c in _ROT)
        if not order:
            return np.broadcast_to(np.eye(3), (self.n_frames, 3, 3))
        cols = [j.first_column + k for k, c in enumerate(j.channels) if c in _ROT]
        return euler_intrinsic(order, np.radians(self.motion[:, cols]))


def _tokens_with_lines(text):
    for lineno, line in enumerate(text.splitlines(), 1):
        for tok in line.split():
            yield lineno, tok


MIN_FRAME_TIME_S, MAX_FRAME_TIME_S = 1e-5, 10.0
"""Frame times accepted from a BVH file (100 kHz to 0.1 Hz)."""


def read_bvh_motion(path, *, check_units=True) -> BvhMotion:
    """Parse a BVH file (hierarchy and motion) with one-line errors."""
    path = Path(path)
    raw = read_input_bytes(path, what="a BVH file", max_bytes=RECORDING_MAX_BYTES)
    if not raw.strip():
        raise InputError(f"{one_line(path)}: file is empty")
    text = decode_utf8(raw, one_line(path))
    m = re.search(r"^\s*MOTION\s*$", text, flags=re.MULTILINE)
    if not text.lstrip().upper().startswith("HIERARCHY"):
        raise InputError(f"{path}: line 1: not a BVH file (expected 'HIERARCHY')")
    if m is None:
        raise InputError(f"{path}: no MOTION section: the file looks truncated")
    head_text = text[: m.start()]
    joints = _parse_hierarchy(head_text, path)
    n_channels = sum(len(j.channels) for j in joints)
    body = text[m.end() :]
    header_lines = head_text.count("\n") + 1
    frames_m = re.match(r"\s*Frames:\s*(\S+)\s*\n\s*Frame\s+Time:\s*(\S+)[^\n]*\n?", body)
    if frames_m is None:
        raise InputError(
            f"{path}: line {header_lines + 1}: expected 'Frames: N' and 'Frame Time: T'"
        )
    src = one_line(path)
    n_frames = parse_integer(frames_m.group(1), f"{src}: line {header_lines + 1}: Frames",
                             0, what="a frame count")
    frame_time = parse_number(frames_m.group(2), f"{src}: line {header_lines + 2}: Frame Time",
                              what="a frame time in seconds")
    if math.isfinite(frame_time) and frame_time > 0 and not (
            MIN_FRAME_TIME_S <= frame_time <= MAX_FRAME_TIME_S):
        raise InputError(
            f"{one_line(path)}: line {header_lines + 2}: Frame Time {frame_time:g} s is not a "
            f"motion capture rate (expected {MIN_FRAME_TIME_S:g}..{MAX_FRAME_TIME_S:g} s)")
    if not frame_time > 0 or not math.isfinite(frame_time):
        raise InputError(
            f"{path}: line {header_lines + 2}: Frame Time must be positive, got {frame_time}"
        )
    data = body[frames_m.end() :]
    first_data_line = header_lines + 3
    # each value takes two bytes at least ("0 "): a count the file cannot hold is refused
    # before anything is allocated for it
    check_declared(n_frames * n_channels, 2, len(data) + 1, f"{src}: line {header_lines + 1}",
                   "motion values ('Frames' x channels)")
    odd = _NOT_DECIMAL.search(data)
    if odd is not None:  # inf, nan, hex: strtod would read them as numbers
        k = data.count("\n", 0, odd.start())
        token = data[data.rfind("\n", 0, odd.start()) + 1:].split("\n", 1)[0].split()
        bad = next((t for t in token if _NOT_DECIMAL.search(t)), odd.group())
        raise InputError(f"{src}: line {first_data_line + k}: {quote(bad)} is not a number "
                         "(motion values are plain decimal numbers; a lost sample is not "
                         "written as inf or nan)")
    try:
        with warnings.catch_warnings():
            # np.fromstring warns (error here) when it stops early at a non-number
            warnings.simplefilter("error")
            values = np.fromstring(data, dtype=float, sep=" ") if data.strip() else np.zeros(0)
    except (ValueError, DeprecationWarning):
        values = None
    if values is None or values.size != n_frames * n_channels:
        _diagnose_motion(data, n_frames, n_channels, first_data_line, path)
    if n_frames == 0:
        raise InputError(f"{path}: 'Frames: 0': no motion (empty stream)")
    motion = values.reshape(n_frames, n_channels)
    if check_units:
        _check_degrees(joints, motion, path)
    return BvhMotion(joints=tuple(joints), frame_time_s=frame_time, motion=motion, path=str(path))


def _check_degrees(joints, motion, path):
    """Refuse rotations written in radians: BVH angles are degrees.

    Recognised when every rotation value of the file lies within +-pi while some
    channel still moves by more than 0.2 (in degrees, a whole capture in which no
    joint ever turns more than 3 degrees from zero).
    """
    cols = [j.first_column + k for j in joints for k, c in enumerate(j.channels) if c in _ROT]
    if not cols or motion.shape[0] < 2:
        return
    rot = motion[:, cols]
    if np.abs(rot).max() <= np.pi * 1.001 and np.ptp(rot, axis=0).max() > 0.2:
        raise InputError(
            f"{path}: rotation channels look like radians, not degrees (every value within "
            f"+-{np.abs(rot).max():.2f}): BVH rotations are degrees (--no-units-check if they are)"
        )


def _diagnose_motion(data, n_frames, n_channels, first_line, path):
    lines = data.splitlines()
    rows = 0
    for k, line in enumerate(lines):
        fields = line.split()
        if not fields:
            continue
        for f in fields:
            try:
                float(f)
            except ValueError:
                raise InputError(
                    f"{path}: line {first_line + k}: {f[:30]!r} is not a number"
                ) from None
        if len(fields) != n_channels:
            last = k == len(lines) - 1 or not any(s.strip() for s in lines[k + 1 :])
            why = "the file looks truncated" if last and len(fields) < n_channels else "bad row"
            raise InputError(
                f"{path}: line {first_line + k}: frame has {len(fields)} values, the "
                f"hierarchy declares {n_channels} channels ({why})"
            )
        rows += 1
    raise InputError(
        f"{path}: header says {n_frames} frames but the MOTION block has {rows}"
        + (": the file looks truncated" if rows < n_frames else "")
    )


def _parse_hierarchy(text, path):
    toks = list(_tokens_with_lines(text))
    joints: list[BvhJoint] = []
    stack: list[int] = []
    column = 0
    i = 1  # skip HIERARCHY
    pending = None  # the joint whose '{' comes next
    in_end = False
    end_offset = None

    def err(k, what):
        line = toks[k][0] if k < len(toks) else (toks[-1][0] if toks else 1)
        raise InputError(f"{path}: line {line}: {what}")

    def current(k, what):
        if not stack:
            err(k, f"{what} outside a joint")
        return joints[stack[-1]]

    while i < len(toks):
        line, tok = toks[i]
        up = tok.upper()
        if up in ("ROOT", "JOINT"):
            # a name may contain spaces ("Bip01 Spine"): the rest of the line
            k = i + 1
            while k < len(toks) and toks[k][0] == line and toks[k][1] != "{":
                k += 1
            if k == i + 1:
                err(i, f"{tok} without a name")
            name = " ".join(t for _, t in toks[i + 1 : k])
            parent = stack[-1] if stack else -1
            if up == "JOINT" and parent < 0:
                err(i, f"JOINT {name} outside a ROOT")
            pending = {"name": name, "parent": parent, "offset": None, "channels": ()}
            i = k
        elif up == "END":
            in_end = True
            end_offset = None
            i += 2  # End Site
        elif tok == "{":
            if not in_end:
                if pending is None:
                    err(i, "'{' without a joint")
                joints.append(pending)
                stack.append(len(joints) - 1)
                pending = None
            i += 1
        elif tok == "}":
            if in_end:
                in_end = False
                if stack:
                    joints[stack[-1]]["end_site"] = end_offset
            elif stack:
                stack.pop()
            else:
                err(i, "unbalanced '}'")
            i += 1
        elif up == "OFFSET":
            try:
                vals = tuple(parse_number(toks[i + k][1], "OFFSET") for k in (1, 2, 3))
            except (InputError, IndexError):
                err(i, "OFFSET needs three finite decimal numbers")
            if in_end:
                end_offset = vals
            else:
                current(i, "OFFSET")["offset"] = vals
            i += 4
        elif up == "CHANNELS":
            try:
                n = parse_integer(toks[i + 1][1], "CHANNELS", 0, 6)
                chans = tuple(toks[i + 2 + k][1].lower() for k in range(n))
            except (InputError, IndexError):
                err(i, "CHANNELS needs a count and that many names")
            joint = current(i, "CHANNELS")
            for c in chans:
                if c not in _ROT and c not in _POS:
                    err(i, f"unknown channel {c!r} in joint {joint['name']}")
            joint["channels"] = chans
            joint["first_column"] = column
            column += n
            i += 2 + n
        else:
            err(i, f"unexpected {tok!r} in the hierarchy")
    if stack or in_end:
        raise InputError(f"{path}: hierarchy ends inside a joint block: the file looks truncated")
    if not joints:
        raise InputError(f"{path}: hierarchy has no joints")
    out = []
    for j in joints:
        out.append(
            BvhJoint(
                name=j["name"],
                parent=j["parent"],
                offset=j["offset"] or (0.0, 0.0, 0.0),
                channels=j["channels"],
                first_column=j.get("first_column", 0),
                end_site=j.get("end_site"),
            )
        )
    return out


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
    for i, j in enumerate(motion.joints):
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
        names = ", ".join(j.name for j in motion.joints[:15])
        raise InputError(
            f"{motion.path}: no shipped skeleton mapping fits: {name!r} lacks {'; '.join(missing) or 'a pelvis>chest>head chain'} "
            f"(joints: {names}{' ...' if len(motion.joints) > 15 else ''}); give --skeleton MAP.json"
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
        i = motion.joints[i].parent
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
        p += motion.joints[k].offset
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
    kids = {i: [] for i in range(len(motion.joints))}
    for i, j in enumerate(motion.joints):
        if j.parent >= 0:
            kids[j.parent].append(i)
    return kids


def _lateral(motion, seg_joint, chain_child, kids):
    """First left and right joints with a non-zero rest position below ``seg_joint``,
    searching breadth-first outside the spine chain."""
    found = {}
    queue = [k for k in kids[seg_joint] if k != chain_child]
    while queue and len(found) < 2:
        nxt = []
        for k in queue:
            side = _side(motion.joints[k].name)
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
        "head": np.array(motion.joints[h].end_site or (0, 0, 0), dtype=float),
    }
    if np.linalg.norm(up["head"]) < 1e-9:
        up["head"] = up["chest"]
    for k in ("pelvis", "chest"):
        if np.linalg.norm(up[k]) < 1e-9:
            raise InputError(
                f"{motion.path}: {k} joint {motion.joints[seg[k]].name!r} and the next segment "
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
            cache[k] = motion.local_rotations(k)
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
    spine = set(_path_down(motion, seg["pelvis"], seg["head"]))
    best = 0.0
    stack = [(k, 0.0) for k in kids[seg["pelvis"]] if k not in spine]
    while stack:
        k, d = stack.pop()
        d += float(np.linalg.norm(motion.joints[k].offset))
        if motion.joints[k].end_site is not None:
            best = max(best, d + float(np.linalg.norm(motion.joints[k].end_site)))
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
        j = motion.joints[k]
        local = np.broadcast_to(np.asarray(j.offset, dtype=float), (motion.n_frames, 3)).copy()
        pc = [(j.first_column + n, "xyz".index(c[0])) for n, c in enumerate(j.channels)
              if c in _POS]
        if pc:
            moved = True
            for col, ax in pc:
                local[:, ax] = motion.motion[:, col]  # a position channel replaces the offset
        pos = pos + (local if r_parent is None else np.einsum("nij,nj->ni", r_parent, local))
        if k not in cache:
            cache[k] = motion.local_rotations(k)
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
        "joints": {k: motion.joints[seg[k]].name for k in ("pelvis", "chest", "head")},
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
