"""A small, general BVH writer (numpy only; the runtime records produced motion with it).

A skeleton is a tuple of :class:`BvhJoint` (name, offset from the parent, parent
name, channel names in the order they are written). Frames are Euler angles in
degrees (and positions in the skeleton's length unit), one row per frame.
The file follows the Biovision format as Blender, MotionBuilder and the common
readers parse it: ``HIERARCHY`` with ``ROOT``/``JOINT``/``End Site`` blocks,
then ``MOTION``, ``Frames:``, ``Frame Time:`` and one line of numbers per frame.

Channel values of one frame are written in hierarchy order (depth first, the
children of a joint in the order they appear in the skeleton), each joint's
channels in its own order; :meth:`BvhSkeleton.channel_columns` lists that order.
Rotation channels are intrinsic in channel order, as BVH defines them: a joint
with ``Zrotation Xrotation Yrotation`` has the local rotation ``Rz @ Rx @ Ry``.
"""

from __future__ import annotations

import io
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from gazeshare._io import atomic_write_bytes

CHANNEL_NAMES = ("Xposition", "Yposition", "Zposition", "Xrotation", "Yrotation", "Zrotation")


@dataclass(frozen=True)
class BvhJoint:
    """One joint: ``offset`` from its parent (length unit of the file), ``channels`` in order.

    ``parent`` is ``None`` for a root. ``end_site`` is the End Site offset of a
    leaf joint; ``None`` gives a leaf the same offset as its own link, so every
    bone has a length (Blender drops zero-length bones' direction).
    """

    name: str
    offset: tuple = (0.0, 0.0, 0.0)
    parent: str | None = None
    channels: tuple = ("Zrotation", "Xrotation", "Yrotation")
    end_site: tuple | None = None


class BvhSkeleton:
    """An ordered, validated set of joints (one or more roots)."""

    def __init__(self, joints):
        joints = tuple(joints)
        if not joints:
            raise ValueError("a BVH skeleton needs at least one joint")
        names = [j.name for j in joints]
        for j in joints:
            if not isinstance(j.name, str) or not j.name or any(c.isspace() for c in j.name) \
                    or any(c in j.name for c in "{}"):
                raise ValueError(f"joint name {j.name!r} must be non-empty without spaces or braces")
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

    def _dfs(self, name, order):
        order.append(name)
        for child in self._children[name]:
            self._dfs(child, order)

    def joint(self, name) -> BvhJoint:
        return self._by_name[name]

    def channel_columns(self) -> tuple:
        """``(joint, channel)`` for every value of a frame, in the order the file stores them."""
        return tuple((n, c) for n in self.order for c in self._by_name[n].channels)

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
        keys = list(frames)
        n = None
        for v in frames.values():
            n = np.shape(v)[0] if n is None else n
            if np.shape(v)[0] != n:
                raise ValueError("all frame arrays must have the same number of frames")
        out = np.zeros((n or 0, len(cols)), dtype=float)
        index = {c: i for i, c in enumerate(cols)}
        for k in keys:
            v = np.asarray(frames[k], dtype=float)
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
