"""The BVH motion capture format, read and written (numpy only): one description of the
format for the importers (which read motion capture), the runtime and the synthetic lab
(which write it) and the browser view (which replays what the runtime wrote).

The file (Biovision, as Blender, MotionBuilder and the common readers parse it):
``HIERARCHY`` with ``ROOT`` / ``JOINT`` / ``End Site`` blocks, each joint an ``OFFSET``
from its parent and its ``CHANNELS``; then ``MOTION``, ``Frames: N``, ``Frame Time: T``
and one line of numbers per frame.

- A skeleton (:class:`BvhSkeleton`) is its joints (:class:`BvhJoint`: name, offset from
  the parent, parent name, channel names in order, End Site); one or more roots. Joints
  are stored depth first (the children of a joint in the order they are given), and a
  frame holds every joint's channels in that order, each joint's in its own order
  (:meth:`BvhSkeleton.channel_columns`).
- Rotation channels are intrinsic Euler angles in degrees, in channel order: a joint with
  ``Zrotation Xrotation Yrotation`` has the local rotation ``Rz @ Rx @ Ry``
  (:meth:`BvhSkeleton.rotation_order` gives ``"ZXY"``); orders may differ between joints.
  A position channel replaces that coordinate of the joint's offset.
- In the zero-rotation rest pose every joint frame is aligned with the file's frame.
"""

from __future__ import annotations

import io
import math
import re
import warnings
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from gazeshare.errors import InputError
from gazeshare._io import (
    atomic_write_bytes,
    check_declared,
    decode_utf8,
    one_line,
    parse_integer,
    parse_number,
    quote,
    read_input_bytes,
)

POSITION_CHANNELS = ("Xposition", "Yposition", "Zposition")
ROTATION_CHANNELS = ("Xrotation", "Yrotation", "Zrotation")
CHANNEL_NAMES = POSITION_CHANNELS + ROTATION_CHANNELS
"""The channel names of a joint, as they are written (a file may write them in any case)."""

_BY_LOWER = {c.lower(): c for c in CHANNEL_NAMES}
_NAME = re.compile(r"[^\s{}]+(?: [^\s{}]+)*")  # the rest of a ROOT/JOINT line, as read

MIN_FRAME_TIME_S, MAX_FRAME_TIME_S = 1e-5, 10.0
"""Frame times accepted from a BVH file (100 kHz to 0.1 Hz)."""


@dataclass(frozen=True)
class BvhJoint:
    """One joint: ``offset`` from its parent (length unit of the file), ``channels`` in order.

    ``parent`` is ``None`` for a root. ``end_site`` is the End Site offset of a
    leaf joint; ``None`` writes a leaf with the same offset as its own link, so every
    bone has a length (Blender drops zero-length bones' direction).
    """

    name: str
    offset: tuple = (0.0, 0.0, 0.0)
    parent: str | None = None
    channels: tuple = ("Zrotation", "Xrotation", "Yrotation")
    end_site: tuple | None = None


class BvhSkeleton:
    """An ordered, validated set of joints (one or more roots); raises ValueError."""

    def __init__(self, joints):
        joints = tuple(joints)
        if not joints:
            raise ValueError("a BVH skeleton needs at least one joint")
        names = [j.name for j in joints]
        for j in joints:
            if not isinstance(j.name, str) or not _NAME.fullmatch(j.name):
                raise ValueError(f"joint name {j.name!r} must be non-empty, without braces, "
                                 "line breaks, tabs or leading, trailing or double spaces")
            if names.count(j.name) > 1:
                raise ValueError(f"joint name {j.name!r} appears more than once")
            if j.parent is not None and j.parent not in names:
                raise ValueError(f"joint {j.name!r} has parent {j.parent!r}, which is not a joint")
            bad = [c for c in j.channels if c not in CHANNEL_NAMES]
            if bad or len(set(j.channels)) != len(j.channels):
                raise ValueError(f"joint {j.name!r}: channels must be distinct names from "
                                 f"{CHANNEL_NAMES}, got {j.channels!r}")
            for what, v in (("offset", j.offset), ("end_site", j.end_site)):
                if v is not None and (np.shape(v) != (3,) or not np.all(np.isfinite(v))):
                    raise ValueError(f"joint {j.name!r}: {what} must be 3 finite numbers, got {v!r}")
        self.joints = joints
        self._by_name = {j.name: j for j in joints}
        self._children = {n: [j.name for j in joints if j.parent == n] for n in names}
        order = []
        for root in (j.name for j in joints if j.parent is None):
            self._dfs(root, order)
        if len(order) != len(joints):  # a cycle leaves joints unreachable from any root
            missing = sorted(set(names) - set(order))
            raise ValueError(f"joints {missing} are not reachable from a root (a parent cycle)")
        self.order = tuple(order)
        """The joint names as the file stores them (depth first)."""
        at = {n: i for i, n in enumerate(order)}
        self.parents = tuple(-1 if self._by_name[n].parent is None
                             else at[self._by_name[n].parent] for n in order)
        """Per joint of :attr:`order`, the index of its parent there (-1: a root)."""
        first, column = [], 0
        for n in order:
            first.append(column)
            column += len(self._by_name[n].channels)
        self.first_columns = tuple(first)
        """Per joint of :attr:`order`, the column of its first channel in a frame."""
        self.n_channels = column

    def _dfs(self, name, order):
        todo = [name]  # a stack, not recursion: a file may nest joints deeply
        while todo:
            n = todo.pop()
            order.append(n)
            todo.extend(reversed(self._children[n]))

    def joint(self, name) -> BvhJoint:
        return self._by_name[name]

    def channel_columns(self) -> tuple:
        """``(joint, channel)`` for every value of a frame, in the order the file stores them."""
        return tuple((n, c) for n in self.order for c in self._by_name[n].channels)

    def rotation_order(self, name) -> str:
        """The axes of the joint's rotation channels in their order (``"ZXY"``: ``Rz @ Rx @
        Ry``); "" for a joint without rotation channels."""
        return "".join(c[0] for c in self._by_name[name].channels if c in ROTATION_CHANNELS)

    def rotation_columns(self, name) -> tuple:
        """The frame columns of the joint's rotation channels, in :meth:`rotation_order`."""
        first = self.first_columns[self.order.index(name)]
        return tuple(first + k for k, c in enumerate(self._by_name[name].channels)
                     if c in ROTATION_CHANNELS)

    def position_columns(self, name) -> tuple:
        """``(column, axis 0-2)`` of the joint's position channels."""
        first = self.first_columns[self.order.index(name)]
        return tuple((first + k, "XYZ".index(c[0]))
                     for k, c in enumerate(self._by_name[name].channels)
                     if c in POSITION_CHANNELS)

    def hierarchy_text(self, *, decimals: int = 6) -> str:
        out = io.StringIO()
        out.write("HIERARCHY\n")
        for root in (j.name for j in self.joints if j.parent is None):
            self._write_joint(out, root, 0, decimals)
        return out.getvalue()

    def _write_joint(self, out, name, level, decimals):
        j = self._by_name[name]
        pad = "\t" * level
        out.write(f"{pad}{'ROOT' if j.parent is None else 'JOINT'} {name}\n{pad}{{\n")
        out.write(f"{pad}\tOFFSET {_vec(j.offset, decimals)}\n")
        out.write(f"{pad}\tCHANNELS {len(j.channels)} {' '.join(j.channels)}\n")
        children = self._children[name]
        for child in children:
            self._write_joint(out, child, level + 1, decimals)
        if not children:
            end = j.end_site if j.end_site is not None else j.offset
            out.write(f"{pad}\tEnd Site\n{pad}\t{{\n{pad}\t\tOFFSET {_vec(end, decimals)}\n"
                      f"{pad}\t}}\n")
        out.write(f"{pad}}}\n")


@dataclass(frozen=True)
class BvhMotion:
    """A BVH file read: its skeleton, frame time and motion (frames x channels, in
    :meth:`BvhSkeleton.channel_columns` order)."""

    skeleton: BvhSkeleton
    frame_time_s: float
    motion: np.ndarray
    path: str = ""

    @property
    def n_frames(self) -> int:
        return self.motion.shape[0]

    def channel(self, joint: str, channel: str) -> np.ndarray:
        """One channel's values per frame (zeros where the joint does not have it)."""
        i = self.skeleton.order.index(joint)
        chans = self.skeleton.joint(joint).channels
        if channel not in chans:
            return np.zeros(self.n_frames)
        return self.motion[:, self.skeleton.first_columns[i] + chans.index(channel)]


# -- writing ------------------------------------------------------------------------------


def _vec(v, decimals):
    return " ".join(_fmt(float(x), decimals) for x in v)


def _fmt(x, decimals):
    s = f"{round(x, decimals) + 0.0:.{decimals}f}"
    return "0" + s[2:] if s.startswith("-0") and float(s) == 0 else s


def frames_array(skeleton: BvhSkeleton, frames) -> np.ndarray:
    """Frames as one ``(n_frames, n_channels)`` float array in file order.

    ``frames`` is that array already, or a mapping ``joint -> (n_frames, n_channels_of_joint)``
    (a joint left out is written as zeros), or ``(joint, channel) -> (n_frames,)``.
    """
    cols = skeleton.channel_columns()
    if isinstance(frames, dict):
        n = None
        for v in frames.values():
            n = np.shape(v)[0] if n is None else n
            if np.shape(v)[0] != n:
                raise ValueError("all frame arrays must have the same number of frames")
        out = np.zeros((n or 0, len(cols)), dtype=float)
        index = {c: i for i, c in enumerate(cols)}
        for k, v in frames.items():
            v = np.asarray(v, dtype=float)
            if isinstance(k, tuple):
                if k not in index:
                    raise ValueError(f"{k!r} is not a (joint, channel) of the skeleton")
                out[:, index[k]] = v
                continue
            if k not in skeleton.order:
                raise ValueError(f"{k!r} is not a joint of the skeleton")
            chans = skeleton.joint(k).channels
            if v.ndim != 2 or v.shape[1] != len(chans):
                raise ValueError(f"frames[{k!r}] must have shape (n_frames, {len(chans)}), "
                                 f"got {v.shape}")
            for i, c in enumerate(chans):
                out[:, index[(k, c)]] = v[:, i]
        return out
    arr = np.asarray(frames, dtype=float)
    if arr.ndim != 2 or arr.shape[1] != len(cols):
        raise ValueError(f"frames must have shape (n_frames, {len(cols)}), got {arr.shape}")
    return arr


def motion_header(skeleton: BvhSkeleton, n_frames: int, frame_time_s: float) -> str:
    """Everything before the first frame line: the hierarchy, ``MOTION``, frame count and time.

    For writers that stream frames and learn the count at the end (the runtime's recorder).
    """
    return (skeleton.hierarchy_text() + "MOTION\n" + f"Frames: {int(n_frames)}\n"
            + f"Frame Time: {float(frame_time_s):.8f}\n")


def bvh_text(skeleton: BvhSkeleton, frames, frame_time_s: float, *, decimals: int = 4) -> str:
    """The whole BVH file as text (``\\n`` line ends, final newline)."""
    arr = frames_array(skeleton, frames)
    if not np.all(np.isfinite(arr)):
        raise ValueError("BVH frames must be finite (BVH has no missing-value marker); "
                         "fill gaps before writing")
    frame_time_s = float(frame_time_s)
    if not (frame_time_s > 0 and np.isfinite(frame_time_s)):
        raise ValueError(f"frame_time_s must be positive, got {frame_time_s!r}")
    parts = [motion_header(skeleton, arr.shape[0], frame_time_s)]
    if arr.size:
        rounded = np.round(arr, decimals) + 0.0  # + 0.0 turns -0.0 into 0.0
        buf = io.StringIO()
        np.savetxt(buf, rounded, fmt=f"%.{decimals}f", delimiter=" ")
        parts.append(buf.getvalue().replace(f"-{0:.{decimals}f}", f"{0:.{decimals}f}"))
    return "".join(parts)


def write_bvh(path, skeleton: BvhSkeleton, frames, frame_time_s: float, *,
              decimals: int = 4) -> Path:
    """Write a BVH file atomically; return its path."""
    path = Path(path)
    atomic_write_bytes(path, bvh_text(skeleton, frames, frame_time_s, decimals=decimals)
                       .encode("ascii"))
    return path


# -- reading ------------------------------------------------------------------------------

# what no plain decimal number holds (np.fromstring would read inf, nan and hex)
_NOT_DECIMAL = re.compile(r"[^0-9eE+\-. \t\r\n\f\v]")


def read_bvh_motion(path, *, max_bytes: int, check_units: bool = True,
                    check_skeleton=None) -> BvhMotion:
    """Read a BVH file (hierarchy and motion); a bad file is one line naming its line.

    ``max_bytes``: a larger file is refused before it is read. ``check_units``: refuse rotations that look like radians (see
    :func:`check_degrees`).
    ``check_skeleton``: optional callable ``check_skeleton(skeleton)`` that refuses
    (InputError) a skeleton before the motion is read (the view takes only its own)."""
    path = Path(path)
    raw = read_input_bytes(path, what="a BVH file", max_bytes=max_bytes)
    if not raw.strip():
        raise InputError(f"{one_line(path)}: file is empty")
    # CRLF and old Mac CR line ends read as LF (line numbers stay those of the file)
    text = decode_utf8(raw, one_line(path)).replace("\r\n", "\n").replace("\r", "\n")
    m = re.search(r"^\s*MOTION\s*$", text, flags=re.MULTILINE)
    if not text.lstrip().upper().startswith("HIERARCHY"):
        raise InputError(f"{path}: line 1: not a BVH file (expected 'HIERARCHY')")
    if m is None:
        raise InputError(f"{path}: no MOTION section: the file looks truncated")
    head_text = text[: m.start()]
    skeleton = _parse_hierarchy(head_text, path)
    if check_skeleton is not None:
        check_skeleton(skeleton)
    n_channels = skeleton.n_channels
    body = text[m.end() :]
    header_lines = head_text.count("\n") + 1
    frames_m = re.match(r"\s*Frames:\s*(\S+)[ \t]*\n\s*Frame\s+Time:\s*(\S+)[ \t]*(?:\n|$)",
                        body)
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
    if n_channels == 0:
        raise InputError(f"{src}: the hierarchy declares no channels (every joint has "
                         "'CHANNELS 0'): there is no motion to read")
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
    if values is None or values.size != n_frames * n_channels or not _rows_whole(
            data, n_frames, n_channels):
        _diagnose_motion(data, n_frames, n_channels, first_data_line, path)
    _check_magnitudes(values, data, n_channels, first_data_line, src)
    if n_frames == 0:
        raise InputError(f"{path}: 'Frames: 0': no motion (empty stream)")
    motion = values.reshape(n_frames, n_channels)
    if check_units:
        check_degrees(skeleton, motion, path)
    return BvhMotion(skeleton=skeleton, frame_time_s=frame_time, motion=motion, path=str(path))


MAX_BVH_DEPTH = 256
"""The deepest nesting of joints read (a human skeleton is some tens deep)."""

MAX_MOTION_VALUE = 1e9
"""The largest magnitude of a motion value read (degrees or the file's length unit): beyond
it a value is an overflow or a corrupt field, not motion capture."""


def _rows_whole(data, n_frames, n_channels) -> bool:
    """Every frame on a line of its own: ``n_frames`` lines of ``n_channels`` values each
    (the total count alone passes two frames on one line, or a frame split over two)."""
    rows = [line for line in data.split("\n") if line.strip()]
    return len(rows) == n_frames and all(len(line.split()) == n_channels for line in rows)


def _check_magnitudes(values, data, n_channels, first_line, src) -> None:
    """Refuse a value that overflowed (``1e999`` reads as infinity) or lies beyond
    :data:`MAX_MOTION_VALUE`, naming its line."""
    bad = np.flatnonzero(~(np.abs(values) <= MAX_MOTION_VALUE))
    if not len(bad):
        return
    frame, col = divmod(int(bad[0]), n_channels)
    rows = [k for k, line in enumerate(data.split("\n")) if line.strip()]
    token = data.split("\n")[rows[frame]].split()[col]
    raise InputError(f"{src}: line {first_line + rows[frame]}: {quote(token)} is not a motion "
                     f"value (beyond +-{MAX_MOTION_VALUE:g}: an overflow or a corrupt field)")


def check_degrees(skeleton: BvhSkeleton, motion, path) -> None:
    """Refuse rotations written in radians: BVH angles are degrees.

    Recognised when every rotation value of the file lies within +-pi while some
    channel still moves by more than 0.2 (in degrees, a whole capture in which no
    joint ever turns more than 3 degrees from zero).
    """
    cols = [c for n in skeleton.order for c in skeleton.rotation_columns(n)]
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


def _tokens_with_lines(text):
    for lineno, line in enumerate(text.splitlines(), 1):
        for tok in line.split():
            yield lineno, tok


def _parse_hierarchy(text, path) -> BvhSkeleton:
    toks = list(_tokens_with_lines(text))
    joints: list[dict] = []
    stack: list[int] = []
    seen = {}  # joint name -> the line that named it
    declared = []  # (joint, line) of each CHANNELS line: the order of a frame's values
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
            if in_end:
                err(i, f"{tok} {name} inside an End Site")
            if up == "JOINT" and parent < 0:
                err(i, f"JOINT {name} outside a ROOT")
            if up == "ROOT" and parent >= 0:
                err(i, f"ROOT {name} inside joint {quote(joints[parent]['name'])}")
            if parent >= 0 and joints[parent].get("end_line"):
                err(i, f"joint {quote(joints[parent]['name'])} has an End Site (line "
                       f"{joints[parent]['end_line']}) and a child joint: an End Site ends "
                       "a joint without children")
            if len(stack) >= MAX_BVH_DEPTH:
                err(i, f"joints nested more than {MAX_BVH_DEPTH} deep (no skeleton is)")
            if parent >= 0:
                joints[parent]["children"] = joints[parent].get("children", 0) + 1
            if name in seen:
                err(i, f"joint {quote(name)} is named twice (first on line {seen[name]}); "
                       "each joint of a skeleton is named once")
            if not _NAME.fullmatch(name):
                err(i, f"joint name {quote(name)} holds a brace")
            seen[name] = line
            pending = {"name": name, "parent": parent, "offset": None, "channels": ()}
            i = k
        elif up == "END":
            if i + 2 >= len(toks) or toks[i + 1][1].upper() != "SITE" or toks[i + 2][1] != "{":
                err(i, "expected 'End Site {'")
            joint = current(i, "End Site")
            if in_end or joint.get("end_line"):
                err(i, f"joint {quote(joint['name'])} has a second End Site")
            if joint.get("children"):
                err(i, f"joint {quote(joint['name'])} has child joints and an End Site: an "
                       "End Site ends a joint without children")
            joint["end_line"] = line
            in_end = True
            end_offset = None
            i += 2  # End Site (its '{' below)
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
                if end_offset is None:
                    err(i, f"the End Site of joint {quote(joints[stack[-1]]['name'])} has "
                           "no OFFSET")
                joints[stack[-1]]["end_site"] = end_offset
            elif stack:
                if joints[stack[-1]]["offset"] is None:
                    err(i, f"joint {quote(joints[stack[-1]]['name'])} has no OFFSET")
                stack.pop()
            else:
                err(i, "unbalanced '}'")
            i += 1
        elif up == "OFFSET":
            try:
                vals = tuple(parse_number(toks[i + k][1], "OFFSET") for k in (1, 2, 3))
            except (InputError, IndexError):
                err(i, "OFFSET needs three finite decimal numbers")
            joint = current(i, "OFFSET")
            if (end_offset if in_end else joint["offset"]) is not None:
                where = "the End Site of joint" if in_end else "joint"
                err(i, f"{where} {quote(joint['name'])} has a second OFFSET")
            if in_end:
                end_offset = vals
            else:
                joint["offset"] = vals
            i += 4
        elif up == "CHANNELS":
            try:
                n = parse_integer(toks[i + 1][1], "CHANNELS", 0, 6)
                chans = tuple(toks[i + 2 + k][1] for k in range(n))
            except (InputError, IndexError):
                err(i, "CHANNELS needs a count and that many names")
            joint = current(i, "CHANNELS")
            if in_end:
                err(i, f"CHANNELS inside the End Site of joint {quote(joint['name'])} (an End "
                       "Site has an OFFSET only)")
            if joint.get("channels_line"):
                err(i, f"joint {quote(joint['name'])} has a second CHANNELS line (the first on "
                       f"line {joint['channels_line']})")
            joint["channels_line"] = line
            for c in chans:
                if c.lower() not in _BY_LOWER:
                    err(i, f"unknown channel {c.lower()!r} in joint {joint['name']}")
            named = tuple(_BY_LOWER[c.lower()] for c in chans)
            if len(set(named)) != len(named):
                err(i, f"joint {joint['name']} names a channel twice ({' '.join(chans)})")
            joint["channels"] = named
            if named:
                declared.append((joint["name"], line))
            i += 2 + n
        else:
            err(i, f"unexpected {tok!r} in the hierarchy")
    if stack or in_end:
        raise InputError(f"{path}: hierarchy ends inside a joint block: the file looks truncated")
    if not joints:
        raise InputError(f"{path}: hierarchy has no joints")
    try:
        skeleton = BvhSkeleton(
            BvhJoint(name=j["name"], offset=j["offset"] or (0.0, 0.0, 0.0),
                     parent=None if j["parent"] < 0 else joints[j["parent"]]["name"],
                     channels=j["channels"], end_site=j.get("end_site"))
            for j in joints)
    except ValueError as exc:  # what the parse above has not already refused by its line
        raise InputError(f"{path}: {exc}") from None
    # a frame holds the joints' values depth first, as their CHANNELS lines come
    stored = [n for n in skeleton.order if skeleton.joint(n).channels]
    for (name, line), want in zip(declared, stored):
        if name != want:
            raise InputError(f"{path}: line {line}: the CHANNELS of joint {quote(name)} come "
                             f"before those of {quote(want)}, which encloses it: a joint's "
                             "CHANNELS go before its children")
    return skeleton
