"""Reading what a replay shows: a trace CSV, a BVH recording, a cue log, a demo folder.

Each reader returns :class:`Recording` objects (one per run) or raises
:class:`gazeshare.errors.InputError` with one line naming the file, line and field. Nothing is
written: a cue log is run through the controller in memory.
"""

from __future__ import annotations

import csv
import io
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from gazeshare.errors import InputError
from gazeshare._io import parse_number
from gazeshare.model import CHANNELS

from ._stage import Frame

POSE_COLUMNS = CHANNELS  # the measured channels, gazeshare.model.CHANNELS
_STATE_COLUMNS = ("conversation_state", "attention_state", "target_kind")


@dataclass
class Recording:
    """Per-tick values of one character of one run and its cue events ``(t, label, text)``."""

    name: str
    t: np.ndarray
    pose: np.ndarray  # (n, 7), POSE_COLUMNS
    states: dict | None = None  # conversation_state / attention_state / target_kind (n,) str
    target_m: np.ndarray | None = None  # (n, 3)
    R: np.ndarray | None = None
    L_s: np.ndarray | None = None
    events: list = field(default_factory=list)
    events_from: str = ""  # where the events come from, shown to the user
    eyes: np.ndarray | None = None  # (n, 4) per-eye yaw/pitch (EYE_FIELDS)
    lid_closed: np.ndarray | None = None  # (n,)
    source: str = ""
    character: int = 0

    def __post_init__(self):
        n = len(self.t)
        self._face = [None] * n
        self._kind = None
        if self.states is not None and self.target_m is not None:
            kind = np.asarray(self.states["target_kind"])
            self._kind = kind
            # the user's face: the last target the character had on the user (forward fill)
            on_user = np.flatnonzero(kind == "user")
            idx = np.searchsorted(on_user, np.arange(n), side="right") - 1
            self._face_idx = np.where(idx >= 0, on_user[np.maximum(idx, 0)], -1)

    @property
    def duration_s(self) -> float:
        return float(self.t[-1]) if len(self.t) else 0.0

    def index_at(self, t_s: float) -> int:
        i = int(np.searchsorted(self.t, t_s + 1e-9, side="right")) - 1
        return min(max(i, 0), len(self.t) - 1)

    def frame(self, i: int, default_face=None) -> Frame:
        f = Frame(t=float(self.t[i]), pose=self.pose[i])
        if self.states is not None:
            f.conversation_state = str(self.states["conversation_state"][i])
            f.attention_state = str(self.states["attention_state"][i])
            f.target_kind = str(self.states["target_kind"][i])
        if self.target_m is not None:
            f.target_m = tuple(self.target_m[i])
            if self._kind is not None:
                j = self._face_idx[i]
                f.user_face_m = tuple(self.target_m[j]) if j >= 0 else default_face
                if f.target_kind == "motion":
                    f.motion_m = f.target_m
                elif f.target_kind == "joint":
                    f.joint_m = f.target_m
        if self.R is not None:
            f.R, f.L_s = float(self.R[i]), float(self.L_s[i])
        if self.eyes is not None:
            f.eyes = self.eyes[i]
        if self.lid_closed is not None:
            f.lid_closed = float(self.lid_closed[i])
        return f

    def events_until(self, t_s: float) -> list:
        return [e for e in self.events if e[0] <= t_s + 1e-9]


# -- trace CSV ------------------------------------------------------------------------------

MAX_CHARACTERS_SHOWN = 4
VIEW_MAX_BYTES = 1 << 30
"""Trace and BVH files larger than this are refused before they are read."""



MAX_TRACE_S = 86400.0
"""The latest tick time of a trace read (a day; the runtime's sessions are at most an hour)."""

def read_trace(path, character=0) -> Recording:
    """A trace CSV of ``gazeshare run`` / ``demo``; with a ``character`` column (N
    characters), the rows of ``character``."""
    recs = read_trace_characters(path)
    for rec in recs:
        if rec.character == character:
            return rec
    raise InputError(f"{path}: column 'character': no rows of character {character}")


def read_trace_characters(path) -> list:
    """Every character's :class:`Recording` in a trace CSV (one without a ``character``
    column has one)."""
    from gazeshare.runtime import EYE_FIELDS, TRACE_COLUMNS

    # traces written before the eyes (no per-eye columns) replay with both eyes alike
    eye_columns = EYE_FIELDS + ("lid_closed",)
    required = tuple(c for c in TRACE_COLUMNS if c not in eye_columns)

    from gazeshare._io import read_input_text

    path = Path(path)
    # the strict opener: a FIFO or a device is refused at once, never waited on
    fh = io.StringIO(read_input_text(path, what="a trace CSV", max_bytes=VIEW_MAX_BYTES),
                     newline="")
    by_char = {}  # character -> (numbers, states, line numbers)
    with fh:
        try:
            reader = csv.reader(fh)
            header = next(reader, None)
            if header is None:
                raise InputError(f"{path}: empty file, expected a trace CSV header")
            header = [h.strip() for h in header]
            missing = [c for c in required if c not in header]
            if missing:
                raise InputError(f"{path}: line 1: not a gazeshare trace: no column "
                                 f"'{missing[0]}' (a trace has {', '.join(TRACE_COLUMNS)})")
            col = {name: header.index(name) for name in header}
            char = col.get("character")
            with_eyes = all(c in col for c in eye_columns)
            num_cols = ["t"] + list(POSE_COLUMNS) + ["target_x_m", "target_y_m", "target_z_m",
                                                    "R", "L_s"]
            if with_eyes:
                num_cols += list(eye_columns)
            for lineno, row in enumerate(reader, start=2):
                if not row or (len(row) == 1 and not row[0].strip()):
                    continue
                if len(row) != len(header):
                    raise InputError(f"{path}: line {lineno}: {len(row)} fields, the header "
                                     f"has {len(header)}")
                who = 0
                if char is not None:
                    text = row[char].strip()
                    if not (text.isascii() and text.isdigit()):  # "²" is a digit to isdigit
                        raise InputError(f"{path}: line {lineno}: column 'character': not a "
                                         f"character number: {text!r}")
                    who = int(text)
                nums, strs, lines = by_char.setdefault(who, ([], [], []))
                vals = []
                for name in num_cols:
                    vals.append(parse_number(row[col[name]],
                                             f"{path}: line {lineno}: column '{name}'"))
                if not 0.0 <= vals[0] <= MAX_TRACE_S:
                    raise InputError(f"{path}: line {lineno}: column 't': {vals[0]:g} is not a "
                                     f"session time (0 to {MAX_TRACE_S:g} s)")
                if nums and vals[0] <= nums[-1][0]:
                    raise InputError(f"{path}: line {lineno}: column 't': time does not go on "
                                     f"({vals[0]:g} after {nums[-1][0]:g}; one row per tick)")
                nums.append(vals)
                strs.append([row[col[name]].strip() for name in _STATE_COLUMNS])
                lines.append(lineno)
        except UnicodeDecodeError as exc:
            raise InputError(f"{path}: not UTF-8 text ({exc.reason})") from None
        except csv.Error as exc:
            raise InputError(f"{path}: not a CSV file ({exc})") from None
    if not by_char:
        raise InputError(f"{path}: no rows: a trace has one row per tick")
    for who, (nums, _, _) in by_char.items():
        if len(nums) < 2:  # one tick is a pose, not a replay
            raise InputError(f"{path}: character {who} has {len(nums)} row; a replay needs "
                             "two ticks at least")
    out = []
    for who in sorted(by_char):
        nums, strs, lines = by_char[who]
        a = np.asarray(nums, dtype=float)
        st = np.asarray(strs, dtype=object)
        states = {name: st[:, k].astype(str) for k, name in enumerate(_STATE_COLUMNS)}
        _check_states(path, states, lines)
        name = path.stem if len(by_char) == 1 else f"{path.stem}: character {who}"
        rec = Recording(name=name, t=a[:, 0], pose=a[:, 1:8], states=states,
                        target_m=a[:, 8:11], R=a[:, 11], L_s=a[:, 12], source=str(path),
                        eyes=a[:, 13:17] if with_eyes else None,
                        lid_closed=a[:, 17] if with_eyes else None)
        rec.character = who
        rec.events = events_from_trace(rec)
        rec.events_from = "derived from the trace's states (a trace has no cue log)"
        out.append(rec)
    return out


def _check_states(path, states, lines):
    from gazeshare.runtime import ATTENTION_STATES, CONVERSATION_STATES, TARGET_KINDS

    allowed = {"conversation_state": CONVERSATION_STATES, "attention_state": ATTENTION_STATES,
               "target_kind": TARGET_KINDS}
    for name, values in states.items():
        bad = ~np.isin(values, allowed[name])
        if bad.any():
            i = int(np.flatnonzero(bad)[0])
            raise InputError(f"{path}: line {lines[i]}: column '{name}': {values[i]!r} is not "
                             f"one of {', '.join(allowed[name])}")


def events_from_trace(rec: Recording) -> list:
    """Cue events a trace shows by itself: the reflexes' effects (the target turning to a
    motion location, a joint-attention region, an aversion target; the speech-onset rule's
    R = 1) and the conversation state entering listening or speaking."""
    out = []
    kind = rec.states["target_kind"]
    conv = rec.states["conversation_state"]
    for i in range(1, len(rec.t)):
        t = float(rec.t[i])
        if kind[i] != kind[i - 1]:
            label = {"motion": "motion", "joint": "joint_attention",
                     "aversion": "mutual_gaze"}.get(kind[i])
            if label:
                out.append((t, label, "target " + kind[i]))
        if rec.R[i] >= 1.0 > rec.R[i - 1]:
            out.append((t, "speech_onset", "R = 1"))
        if conv[i] != conv[i - 1] and conv[i] in ("listening", "speaking_start"):
            out.append((t, {"listening": "user_speech_start",
                            "speaking_start": "character_speech_start"}[conv[i]], ""))
    return out


# -- BVH ------------------------------------------------------------------------------------

def read_bvh(path) -> Recording:
    """A BVH recording written by ``gazeshare run --bvh`` / ``demo`` (its skeleton,
    :func:`gazeshare.runtime.character_skeleton`: Hips > Spine > Chest > Neck > Head >
    LeftEye, RightEye), read by :func:`gazeshare.model.read_bvh_motion`; the seven angles
    are the sums of each split pair, each eye its own angles (the pose's eye: their mean).
    Other skeletons are refused."""
    from gazeshare.model import read_bvh_motion
    from gazeshare.runtime import character_skeleton, recorded_yaw_pitch_deg

    path = Path(path)
    joints = character_skeleton().order

    def ours(skeleton):
        if skeleton.order != joints:
            raise InputError(f"{path}: not a gazeshare recording: joints "
                             f"{', '.join(skeleton.order)} (the view replays BVH written by "
                             f"gazeshare: {', '.join(joints)})")

    # a recording may move by less than the radians check allows: no units check
    motion = read_bvh_motion(path, check_units=False, max_bytes=VIEW_MAX_BYTES,
                             check_skeleton=ours)
    if motion.n_frames < 2:
        raise InputError(f"{path}: 1 frame; a replay needs 2 at least")
    yp = recorded_yaw_pitch_deg(motion)
    eyes = np.stack([*yp["LeftEye"], *yp["RightEye"]], axis=1)
    pose = np.zeros((motion.n_frames, 7))
    pose[:, 0:2] = 0.5 * (eyes[:, 0:2] + eyes[:, 2:4])  # the eye: between the two
    pose[:, 2:4] = np.add(yp["Neck"], yp["Head"]).T
    pose[:, 4:6] = np.add(yp["Spine"], yp["Chest"]).T
    pose[:, 6] = yp["Hips"][0]
    return Recording(name=path.stem, t=np.arange(motion.n_frames) * motion.frame_time_s,
                     pose=pose, source=str(path),
                     events_from="none: a BVH file has the motion only", eyes=eyes)


# -- cue log --------------------------------------------------------------------------------

class _Recorder:
    def __init__(self):
        self.rows = []

    def write(self, c):
        self.rows.append((c.t, c.pose[0].copy(), c.conversation_state, int(c.attention_state[0]),
                          int(c.target_kind[0]), c.target_m[0].copy(), c.R, c.L_s,
                          c.eye_angles_deg[0].copy(), float(c.lid_closed[0])))

    def close(self, ok=True):
        pass


def replay_cue_log(path, *, params=None, scene=None, rate_hz=60.0, seed=0, reactive=True,
                   warn=None) -> Recording:
    """Run a cue log through the controller in memory (as ``gazeshare run --cues``)."""
    from gazeshare.runtime import (ATTENTION_STATES, CONVERSATION_STATES, TARGET_KINDS,
                                   Controller, CueParser, default_scene, iter_cue_file,
                                   run_session)

    path = Path(path)
    scene = default_scene() if scene is None else scene
    ctl = Controller(params, scene, rate_hz=rate_hz, seed=seed, reactive=reactive,
                     record_events=True)
    parser = CueParser(scene, warn=warn or (lambda m: None), source=str(path))
    rec = _Recorder()
    run_session(ctl, iter_cue_file(path, parser), parser=parser, sinks=[rec])
    if not rec.rows:
        raise InputError(f"{path}: no cues to replay")
    t = np.array([r[0] for r in rec.rows])
    states = {"conversation_state": np.array([CONVERSATION_STATES[r[2]] for r in rec.rows]),
              "attention_state": np.array([ATTENTION_STATES[r[3]] for r in rec.rows]),
              "target_kind": np.array([TARGET_KINDS[r[4]] for r in rec.rows])}
    return Recording(name=path.stem, t=t, pose=np.array([r[1] for r in rec.rows]),
                     states=states, target_m=np.array([r[5] for r in rec.rows]),
                     R=np.array([r[6] for r in rec.rows]), L_s=np.array([r[7] for r in rec.rows]),
                     events=list(ctl.events), source=str(path),
                     eyes=np.array([r[8] for r in rec.rows]),
                     lid_closed=np.array([r[9] for r in rec.rows]),
                     events_from="the controller, replaying the cue log "
                     f"({'reactive' if reactive else 'recognition only'}, seed {seed})")


# -- demo folder ----------------------------------------------------------------------------

DEMO_RUNS = (("reactive", "reactive attention"),
             ("recognition_only", "recognition only (no reactive attention)"))


def read_folder(path) -> list:
    """A ``gazeshare demo`` folder (both runs side by side), or a folder with a trace.csv."""
    path = Path(path)
    runs = [(name, title) for name, title in DEMO_RUNS if (path / name / "trace.csv").is_file()]
    if not runs:
        if (path / "trace.csv").is_file():
            return [read_trace(path / "trace.csv")]
        raise InputError(f"{path}: no trace.csv in it, nor in reactive/ or recognition_only/ "
                         "(a gazeshare demo folder)")
    events = {}
    summary = path / "summary.json"
    if summary.is_file():
        from gazeshare._io import read_json

        try:
            doc = read_json(summary, what="a demo summary")
            for name, _ in runs:
                events[name] = [(float(e[0]), str(e[1]), str(e[2]))
                                for e in doc["runs"][name]["events"]]
        except (ValueError, KeyError, TypeError, IndexError, UnicodeDecodeError):
            raise InputError(f"{summary}: field 'runs.<run>.events': not the demo's "
                             "summary (a list of [t, label, text] per run)") from None
    out = []
    for name, title in runs:
        rec = read_trace(path / name / "trace.csv")
        rec.name = title
        if name in events:
            rec.events = events[name]
            rec.events_from = f"the demo's controller ({summary.name})"
        out.append(rec)
    return out


def read_any(path, *, warn=None, **replay_kw) -> list:
    """The recordings in ``path``, by what it is: folder, .csv, .bvh or a cue log."""
    path = Path(path)
    if not path.exists():
        raise InputError(f"{path}: no such file or folder")
    if path.is_dir():
        return read_folder(path)
    suffix = path.suffix.lower()
    if suffix == ".csv":
        recs = read_trace_characters(path)
        if len(recs) > MAX_CHARACTERS_SHOWN and warn is not None:
            warn(f"{path}: {len(recs)} characters; the view shows the first "
                 f"{MAX_CHARACTERS_SHOWN} side by side")
        return recs[:MAX_CHARACTERS_SHOWN]
    if suffix == ".bvh":
        return [read_bvh(path)]
    if suffix in (".jsonl", ".ndjson"):
        return [replay_cue_log(path, warn=warn, **replay_kw)]
    if suffix == ".json":
        raise InputError(f"{path}: a .json file is not a recording (a parameter file goes "
                         "with --params; a cue log is JSON Lines, .jsonl)")
    raise InputError(f"{path}: unknown kind of file (the view replays a trace .csv, a .bvh "
                     "recording, a .jsonl cue log or a demo folder)")
