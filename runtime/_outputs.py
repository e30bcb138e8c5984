"""Output adapters of a session: trace CSV, BVH recording, VMC over OSC/UDP, timeline history.

Each sink has ``write(controller)`` (once per tick) and ``close(ok)``; files are streamed to a
temporary file beside the target and renamed only when the session ends well, so memory
stays flat and nothing half-written is left behind. With N characters the trace has a
``character`` column first and one row per character per tick; a BVH or VMC sink records
one character (``character=i``): :func:`character_paths` names one BVH file per character
and the CLI sends character i to the VMC port + i. The timeline records character 0.
"""

from __future__ import annotations

import contextlib
import os
from pathlib import Path

import numpy as np

from gazeshare._io import new_temp_file, replace_into
from gazeshare.model import BvhJoint, BvhSkeleton, motion_header

from ._controller import ATTENTION_STATES, CONVERSATION_STATES, TARGET_KINDS
from ._layering import (
    LAYERED_JOINTS,
    joint_yaw_pitch_deg,
    quat_from_yaw_pitch,
    quat_to_unity,
    vec_to_unity,
)

TRACE_COLUMNS = (
    "t", "conversation_state", "attention_state", "target_kind", "target_x_m", "target_y_m",
    "target_z_m", "attention_yaw_deg", "attention_pitch_deg", "eye_yaw_deg", "eye_pitch_deg",
    "head_yaw_deg", "head_pitch_deg", "torso_yaw_deg", "torso_pitch_deg", "root_yaw_deg",
    "R", "L_s", "eye_left_yaw_deg", "eye_left_pitch_deg", "eye_right_yaw_deg",
    "eye_right_pitch_deg", "lid_closed",
)
"""The trace columns of docs/runtime.md, in order."""

_FLUSH_ROWS = 2048


class _Spool:
    """Text streamed to a temp file next to ``path``; renamed onto it by ``commit``."""

    def __init__(self, path):
        self.path = Path(path)
        fd, self.tmp = new_temp_file(self.path)  # .NAME.XXXXXXXX.gz-tmp, mode as open()
        self.fh = os.fdopen(fd, "w", encoding="utf-8", newline="\n")
        self.rows = []

    def add(self, line):
        self.rows.append(line)
        if len(self.rows) >= _FLUSH_ROWS:
            self.flush()

    def flush(self):
        if self.rows:
            self.fh.write("".join(self.rows))
            self.rows.clear()

    def commit(self):
        self.flush()
        self.fh.flush()
        os.fsync(self.fh.fileno())
        self.fh.close()
        replace_into(self.tmp, self.path)  # inside an output set: with the others

    def discard(self):
        with contextlib.suppress(Exception):
            self.fh.close()
        with contextlib.suppress(FileNotFoundError):
            os.unlink(self.tmp)


def _f(x, fmt="%.4f"):
    s = fmt % x
    return s[1:] if s.startswith("-") and float(s) == 0.0 else s


def character_paths(path, n_characters: int) -> list:
    """Output files of N characters: ``path`` itself for one, else ``<stem>_<i><suffix>``
    (``motion.bvh`` -> ``motion_0.bvh``, ``motion_1.bvh`` ...)."""
    path = Path(path)
    if n_characters == 1:
        return [path]
    return [path.with_name(f"{path.stem}_{i}{path.suffix}") for i in range(n_characters)]


class TraceSink:
    """The trace CSV of docs/runtime.md: one row per tick, or with ``n_characters`` > 1 a
    ``character`` column first and one row per character per tick."""

    def __init__(self, path, n_characters: int = 1):
        self._spool = _Spool(path)
        self.n = int(n_characters)
        columns = TRACE_COLUMNS if self.n == 1 else ("character",) + TRACE_COLUMNS
        self._spool.add(",".join(columns) + "\n")
        self.path = self._spool.path

    def write(self, c):
        head = f"{c.t:.6f},{CONVERSATION_STATES[c.conversation_state]},"
        rl = f",{_f(c.R)},{_f(c.L_s)},"
        eyes, lids = c.eye_angles_deg, c.lid_closed
        for i in range(self.n):
            tm = c.target_m[i]
            p = c.pose[i]
            e = eyes[i]
            self._spool.add(
                (f"{i}," if self.n > 1 else "") + head
                + f"{ATTENTION_STATES[c.attention_state[i]]},{TARGET_KINDS[c.target_kind[i]]},"
                f"{_f(tm[0])},{_f(tm[1])},{_f(tm[2])},"
                f"{_f(c.attention_yaw_deg[i])},{_f(c.attention_pitch_deg[i])},"
                f"{_f(p[0])},{_f(p[1])},{_f(p[2])},{_f(p[3])},{_f(p[4])},{_f(p[5])},{_f(p[6])}"
                + rl + f"{_f(e[0])},{_f(e[1])},{_f(e[2])},{_f(e[3])},{_f(lids[i])}\n"
            )

    def close(self, ok=True):
        self._spool.commit() if ok else self._spool.discard()


YAW_CHANNEL, PITCH_CHANNEL = "Yrotation", "Xrotation"
"""In a BVH recording a joint's yaw is its Yrotation and its pitch up minus its Xrotation."""


def character_skeleton(eye_height_m: float = 1.55) -> BvhSkeleton:
    """The recording skeleton (metres, +x left, +y up, +z forward, as the character frame):
    Hips > Spine > Chest > Neck > Head > LeftEye, RightEye; rotations ``Yrotation Xrotation
    Zrotation`` (``Ry @ Rx @ Rz``), so yaw is Yrotation and pitch up is minus Xrotation."""
    rot = (YAW_CHANNEL, PITCH_CHANNEL, "Zrotation")
    hips_y = eye_height_m - 0.67
    return BvhSkeleton([
        BvhJoint("Hips", (0.0, hips_y, 0.0), None,
                 ("Xposition", "Yposition", "Zposition") + rot),
        BvhJoint("Spine", (0.0, 0.10, 0.0), "Hips", rot),
        BvhJoint("Chest", (0.0, 0.20, 0.0), "Spine", rot),
        BvhJoint("Neck", (0.0, 0.20, 0.0), "Chest", rot),
        BvhJoint("Head", (0.0, 0.10, 0.0), "Neck", rot),
        BvhJoint("LeftEye", (0.032, 0.07, 0.08), "Head", rot, end_site=(0.0, 0.0, 0.02)),
        BvhJoint("RightEye", (-0.032, 0.07, 0.08), "Head", rot, end_site=(0.0, 0.0, 0.02)),
    ])


def recorded_yaw_pitch_deg(motion) -> dict:
    """What :class:`BvhSink` recorded, read back: ``{joint: (yaw, pitch)}`` per frame
    (degrees) of a :class:`gazeshare.model.BvhMotion` on :func:`character_skeleton`."""
    return {name: (motion.channel(name, YAW_CHANNEL), -motion.channel(name, PITCH_CHANNEL))
            for name in motion.skeleton.order}


class BvhSink:
    """A BVH recording of the produced motion over the rest pose (opens in Blender).

    The hierarchy comes from :class:`gazeshare.model.BvhSkeleton`; frames are
    spooled to disk as they come (the frame count is only known at the end).
    """

    decimals = 4

    def __init__(self, path, rate_hz, eye_height_m=1.55, *, character: int = 0):
        self.path = Path(path)
        self.character = int(character)
        self.skeleton = character_skeleton(eye_height_m)
        self.frame_time_s = 1.0 / float(rate_hz)
        self._hips = self.skeleton.joint("Hips").offset
        self._spool = _Spool(self.path.with_name(self.path.name + ".frames"))
        self.frames = 0
        order = self.skeleton.order
        # per-joint (yaw, pitch) rows from joint_yaw_pitch_deg, in file order
        self._rows = [LAYERED_JOINTS.index(name) for name in order]
        # the constant parts of a frame line, formatted once: the Hips position, Zrotation 0
        self._fmt = f"%.{self.decimals}f"
        self._hips_text = " ".join(_f(v, self._fmt) for v in self._hips)
        self._zero_text = _f(0.0, self._fmt)

    def write(self, c):
        i = self.character
        yp = joint_yaw_pitch_deg(c.pose[i], c.eye_angles_deg[i])[self._rows]
        fmt, zero = self._fmt, self._zero_text
        parts = [self._hips_text]
        for yaw, pitch in yp:  # YAW_CHANNEL, PITCH_CHANNEL (pitch up: minus), Zrotation
            parts.append(f"{_f(yaw, fmt)} {_f(-pitch, fmt)} {zero}")
        self._spool.add(" ".join(parts) + "\n")
        self.frames += 1

    def close(self, ok=True):
        if not ok:
            self._spool.discard()
            return
        self._spool.flush()
        self._spool.fh.close()
        frames_path = self._spool.tmp  # the frames stay a temporary: never a stray file
        head = motion_header(self.skeleton, self.frames, self.frame_time_s)
        out = _Spool(self.path)
        try:
            out.fh.write(head)
            with open(frames_path, encoding="utf-8") as src:
                while True:
                    chunk = src.read(1 << 20)
                    if not chunk:
                        break
                    out.fh.write(chunk)
            out.commit()
        except BaseException:
            out.discard()
            raise
        finally:
            with contextlib.suppress(FileNotFoundError):
                os.unlink(frames_path)


VMC_BONES = ("Hips", "Spine", "Chest", "Neck", "Head", "LeftEye", "RightEye")
"""Unity HumanBodyBones names sent in /VMC/Ext/Bone/Pos: ``Hips`` carries the whole-body
(root) yaw at the hips' height; the character's placement goes in /VMC/Ext/Root/Pos."""


def parse_host_port(text, default_port=39539):
    host, _, port = str(text).rpartition(":")
    if not host:
        host, port = port, str(default_port)
    try:
        port = int(port)
    except ValueError:
        raise ValueError(f"expected HOST:PORT, got {text!r}") from None
    if not 0 < port < 65536:
        raise ValueError(f"port must be 1-65535, got {port}")
    return host, port


class VmcSink:
    """Sends the pose of one character over the VMC protocol (OSC over UDP), one bundle a
    tick, as performer applications do: /VMC/Ext/Root/Pos "root" (the character's placement
    in the scene), /VMC/Ext/Bone/Pos per bone of :data:`VMC_BONES` (local position and
    rotation in Unity's left-handed frame; ``Hips`` first, with the root yaw; each eye its
    own rotation), /VMC/Ext/Blend/Val "Blink" (the lid closure, the VRM 0.x preset) and
    /VMC/Ext/Blend/Apply, /VMC/Ext/OK 1 and /VMC/Ext/T."""

    def __init__(self, host="127.0.0.1", port=39539, *, scene=None, eye_height_m=1.55,
                 character: int = 0):
        self.character = int(character)
        from gazeshare._optional import require

        bundles = require("pythonosc.osc_bundle_builder", "--vmc (the VMC/OSC stream)")
        messages = require("pythonosc.osc_message_builder", "--vmc (the VMC/OSC stream)")
        udp = require("pythonosc.udp_client", "--vmc (the VMC/OSC stream)")
        self._client = udp.SimpleUDPClient(host, int(port))
        self._bundle, self._message = bundles.OscBundleBuilder, messages.OscMessageBuilder
        self._now = bundles.IMMEDIATELY
        skel = character_skeleton(eye_height_m)
        self._offsets = {j.name: vec_to_unity(j.offset) for j in skel.joints}
        self._rows = [LAYERED_JOINTS.index(b) for b in VMC_BONES]
        self._root_pos = vec_to_unity(scene.character_position_m) if scene is not None \
            else np.zeros(3)
        root_yaw = float(scene.character_yaw_deg) if scene is not None else 0.0
        self._root_q = quat_to_unity(quat_from_yaw_pitch(root_yaw, 0.0))
        self.sent = 0

    def _msg(self, address, args):
        m = self._message(address=address)
        for a in args:
            if isinstance(a, str):
                m.add_arg(a, "s")
            elif isinstance(a, (int, np.integer)):
                m.add_arg(int(a), "i")
            else:
                m.add_arg(float(a), "f")
        return m.build()

    def write(self, c):
        i = self.character
        yp = joint_yaw_pitch_deg(c.pose[i], c.eye_angles_deg[i])
        b = self._bundle(self._now)
        b.add_content(self._msg("/VMC/Ext/Root/Pos", ["root", *self._root_pos, *self._root_q]))
        quats = quat_to_unity(quat_from_yaw_pitch(yp[self._rows, 0], yp[self._rows, 1]))
        for bone, q in zip(VMC_BONES, quats):
            b.add_content(self._msg("/VMC/Ext/Bone/Pos", [bone, *self._offsets[bone], *q]))
        b.add_content(self._msg("/VMC/Ext/Blend/Val", ["Blink", float(c.lid_closed[i])]))
        b.add_content(self._msg("/VMC/Ext/Blend/Apply", []))
        b.add_content(self._msg("/VMC/Ext/OK", [1]))
        b.add_content(self._msg("/VMC/Ext/T", [float(c.t)]))
        try:
            self._client.send(b.build())
            self.sent += 1
        except OSError:
            pass  # a receiver that is not listening must not stop the character

    def close(self, ok=True):
        with contextlib.suppress(Exception):
            self._client._sock.close()


class TimelineRecorder:
    """Per-tick history of character 0 for the timeline figure (memory grows with the run)."""

    def __init__(self):
        self.t, self.conv, self.att, self.kind = [], [], [], []
        self.angles = []

    def write(self, c):
        self.t.append(c.t)
        self.conv.append(c.conversation_state)
        self.att.append(int(c.attention_state[0]))
        self.kind.append(int(c.target_kind[0]))
        p = c.pose[0]
        self.angles.append((p[0], p[2], p[4] + p[6], p[1], p[3], p[5]))

    def close(self, ok=True):
        pass

    def arrays(self):
        return (np.asarray(self.t), np.asarray(self.conv), np.asarray(self.att),
                np.asarray(self.kind), np.asarray(self.angles).reshape(-1, 6))
