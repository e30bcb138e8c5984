"""The live view: a session's sink that a viser server shows in the browser as it runs.

The tick never waits for the view. :class:`ViewSink.write` (on the tick thread) checks one
flag; when the view thread has asked for a frame it copies character 0's values (the same
per-tick values the trace writes) into a slot. The view thread wakes at most 30 times a
second, takes the slot, re-arms the flag and updates the scene and the panels, so updates
are coalesced to the view's rate whatever the tick rate, and a fast replay hands over one
frame per view update. A browser that connects, lags or closes changes nothing for the run.
"""

from __future__ import annotations

import threading
import time

import numpy as np

from ._panels import StatusPanel
from ._server import close_server, open_server, url_of
from ._stage import Frame, Stage

VIEW_RATE_HZ = 30.0
PANEL_RATE_HZ = 5.0  # the text panels: a state change shows at once, the clock at 5 Hz
STAGE_SPACING_M = 3.6


CAMERA_FOV_DEG = 50.0  # vertical


def camera_pose(n_stages=1, *, look_at_y=-0.35):
    """(position, look_at) of the initial camera: a three-quarter view from the front right
    (the user's side) of ``n_stages`` figures, in the character frame."""
    mid = 0.5 * (n_stages - 1) * STAGE_SPACING_M
    mid += 0.9 * (n_stages > 1)  # several: keep the right-most clear of the side panel
    return ((mid + 1.5 + 0.7 * (n_stages - 1), 0.55, 3.1 + 2.6 * (n_stages - 1)),
            (mid, look_at_y, 0.4))


def set_camera(server, n_stages=1):
    import math

    position, look_at = camera_pose(n_stages)
    cam = server.initial_camera
    cam.fov = math.radians(CAMERA_FOV_DEG)
    cam.up = (0.0, 1.0, 0.0)
    cam.look_at = look_at
    cam.position = position


class ViewSink:
    """A session sink (``write(controller)`` per tick, ``close(ok)``) feeding one stage."""

    __slots__ = ("want", "snap", "ended", "character")

    def __init__(self, character=0):
        self.want = True
        self.snap = None
        self.ended = False
        self.character = character

    def write(self, c):
        if self.want:  # the only work on a tick the view has not asked for
            self.want = False
            i = self.character
            self.snap = (c.t, c.pose[i].copy(), c.conversation_state, int(c.attention_state[i]),
                         int(c.target_kind[i]), c.target_m[i].copy(), c.R, c.L_s,
                         c.user_face_m, c.motion_point_m, c.joint_point_m, c.events,
                         c.eye_angles_deg[i].copy(), float(c.lid_closed[i]))

    def close(self, ok=True):
        self.ended = True

    def take(self):
        snap = self.snap
        if snap is not None:
            self.snap = None
        return snap


def frame_from_snapshot(snap) -> tuple:
    """(:class:`Frame`, the controller's event list or None) from a :class:`ViewSink` slot."""
    from gazeshare.runtime import ATTENTION_STATES, CONVERSATION_STATES, TARGET_KINDS

    (t, pose, conv, att, kind, target, R, L_s, face, motion, joint, events, eyes, lid) = snap
    frame = Frame(t=float(t), pose=np.asarray(pose), conversation_state=CONVERSATION_STATES[conv],
                  attention_state=ATTENTION_STATES[att], target_kind=TARGET_KINDS[kind],
                  target_m=tuple(target), R=float(R), L_s=float(L_s), user_face_m=tuple(face),
                  motion_m=None if motion is None else tuple(motion),
                  joint_m=None if joint is None else tuple(joint), eyes=np.asarray(eyes),
                  lid_closed=float(lid))
    return frame, events


class LiveView:
    """A viser server showing one stage per title (side by side), each fed by its sink.

    ``LiveView(host, port, scene, titles=("run",))``; :meth:`sink` gives stage ``i``'s
    session sink, which shows character ``characters[i]`` of its controller (default 0 for
    every stage: one run each); :meth:`close` stops the view thread and the server.
    """

    def __init__(self, host, port, scene, *, titles=("run",), characters=None,
                 label="gazeshare live"):
        self.server = open_server(host, port, label=label)
        self.url = url_of(self.server)
        try:
            set_camera(self.server, len(titles))
            self.stages, self.panels, self.sinks = [], [], []
            for i, title in enumerate(titles):
                self.stages.append(Stage(self.server.scene, scene, prefix=f"/run{i}",
                                         origin_m=(i * STAGE_SPACING_M, 0.0, 0.0),
                                         title=title if len(titles) > 1 else ""))
                self.panels.append(StatusPanel(self.server.gui, title))
                self.sinks.append(ViewSink(characters[i] if characters else 0))
        except BaseException:
            close_server(self.server)
            raise
        self._seen = [0] * len(titles)
        self.shown_t = [None] * len(titles)  # the session time of each stage's frame
        self._panel_key = [None] * len(titles)
        self._panel_t = [-1e9] * len(titles)
        self._events = [[] for _ in titles]
        self._stop = threading.Event()
        self.updates = 0
        self._thread = threading.Thread(target=self._loop, name="gazeshare-view", daemon=True)
        self._thread.start()

    def sink(self, i=0) -> ViewSink:
        return self.sinks[i]

    def _loop(self):
        period = 1.0 / VIEW_RATE_HZ
        while not self._stop.wait(period):
            self.refresh()

    def refresh(self):
        """Show every stage's latest frame (the view thread calls this at 30 Hz)."""
        for i, sink in enumerate(self.sinks):
            snap = sink.take()
            if snap is None:
                continue
            frame, events = frame_from_snapshot(snap)
            if events is not None and len(events) > self._seen[i]:
                n = len(events)
                self._events[i] = (self._events[i] + events[self._seen[i]:n])[-50:]
                self._seen[i] = n
            with self.server.atomic():
                self.stages[i].show(frame)
            self.shown_t[i] = frame.t
            now = time.monotonic()
            key = (frame.conversation_state, frame.attention_state, frame.target_kind,
                   frame.R, frame.L_s, self._seen[i], sink.ended)
            if key != self._panel_key[i] or now - self._panel_t[i] >= 1.0 / PANEL_RATE_HZ:
                self._panel_key[i], self._panel_t[i] = key, now
                self.panels[i].update(frame, self._events[i],
                                      "run finished" if sink.ended else "")
            self.updates += 1
            sink.want = True

    def close(self):
        self._stop.set()
        self._thread.join(timeout=2.0)
        close_server(self.server)
