"""The browser view: scene transforms against the trace (no browser), the command line's
behaviour, and real headless Chromium checks of `gazeshare view` and `run --view` from the
pixels."""

from __future__ import annotations

import csv
import io
import json
import math
import os
import re
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from gazeshare.runtime import TRACE_COLUMNS, Controller, CueParser, TraceSink, default_scene

DATA = Path(__file__).parent / "data" / "runtime"
CUES = DATA / "weapon_shop_cues.jsonl"
GAZESHARE = [sys.executable, "-m", "gazeshare.cli.main"]


def _chain_rotation(row, upto):
    """World rotation of a joint from a trace row, composed with scipy (an independent
    reference for the view's quaternion code): root yaw, then per joint Ry(yaw) Rx(-pitch)
    with the layering shares (spine/chest 0.4/0.6 of the torso, neck/head 0.4/0.6 of the
    head, each eye its own angles)."""
    chain = [("root", row["root_yaw_deg"], 0.0),
             ("spine", 0.4 * row["torso_yaw_deg"], 0.4 * row["torso_pitch_deg"]),
             ("chest", 0.6 * row["torso_yaw_deg"], 0.6 * row["torso_pitch_deg"]),
             ("neck", 0.4 * row["head_yaw_deg"], 0.4 * row["head_pitch_deg"]),
             ("head", 0.6 * row["head_yaw_deg"], 0.6 * row["head_pitch_deg"]),
             ("eye_left", row["eye_left_yaw_deg"], row["eye_left_pitch_deg"])]
    r = Rotation.identity()
    for name, yaw, pitch in chain:
        r = r * Rotation.from_euler("YX", [yaw, -pitch], degrees=True)
        if name == upto:
            return r
    raise KeyError(upto)


def _compose(stage, name):
    """World rotation and position of a figure joint from the scene handles (the kinematic
    tree the browser composes)."""
    from gazeshare.view._figure import CHAIN

    parents = {n: p for n, p, _ in CHAIN}
    path = []
    while name is not None:
        path.append(name)
        name = parents[name]
    r, pos = Rotation.identity(), np.zeros(3)
    for n in reversed(path):
        h = stage.joints[n]
        w, x, y, z = np.asarray(h.wxyz, dtype=float)
        pos = pos + r.apply(np.asarray(h.position, dtype=float))
        r = r * Rotation.from_quat([x, y, z, w])
    return r, pos


def _read_trace(path):
    with open(path, newline="") as fh:
        rows = list(csv.DictReader(fh))
    return [{k: (v if k in ("conversation_state", "attention_state", "target_kind")
                 else float(v)) for k, v in r.items()} for r in rows]


@pytest.fixture(scope="module")
def weapon_shop_trace(tmp_path_factory):
    """The weapon-shop log through the runtime: the trace and the controller's ticks."""
    from gazeshare.view import LiveView

    out = tmp_path_factory.mktemp("trace")
    scene = default_scene()
    ctl = Controller(scene=scene, seed=3, record_events=True)
    parser = CueParser(scene)
    from gazeshare.runtime import iter_cue_file

    cues = list(iter_cue_file(CUES, parser))
    trace = TraceSink(out / "trace.csv")
    view = LiveView("127.0.0.1", 0, scene)
    view._stop.set()  # drive the view's refresh by hand (the same code its thread runs)
    view._thread.join()
    sink = view.sink()
    shown = {}
    it = iter(cues)
    nxt = next(it, None)
    try:
        for k in range(int(14 * 60)):
            t = k / 60.0
            batch = []
            while nxt is not None and nxt.t <= t:
                batch.append(nxt)
                nxt = next(it, None)
            ctl.tick(batch)
            trace.write(ctl)
            sink.write(ctl)
            if k % 37 == 0:
                view._panel_t[0] = -1e9  # the panel's 5 Hz clock is due (no wall time here)
                view.refresh()  # shows the tick's snapshot and re-arms the sink
                stage = view.stages[0]
                k = round(view.shown_t[0] * 60.0)  # the tick the view took its frame from
                shown[k] = {n: (np.array(h.wxyz, dtype=float), np.array(h.position, dtype=float))
                            for n, h in stage.joints.items()}
                shown[k]["target"] = np.array(stage.target.position, dtype=float)
                shown[k]["panel"] = view.panels[0]._text
                shown[k]["head_world"] = _compose(stage, "head")[0]
                shown[k]["eye_world"] = _compose(stage, "eye_left")
        trace.close(True)
    finally:
        view.close()
    return _read_trace(out / "trace.csv"), shown


def test_live_scene_transforms_match_the_trace(weapon_shop_trace):
    rows, shown = weapon_shop_trace
    turned = 0
    for k, s in shown.items():
        row = rows[k]
        for joint in ("head", "eye_left"):
            expected = _chain_rotation(row, joint)
            got = s["head_world" if joint == "head" else "eye_world"]
            got = got[0] if isinstance(got, tuple) else got
            # the trace keeps 4 decimals of a degree (2e-6 rad per angle)
            assert (expected.inv() * got).magnitude() < 2e-5, (k, joint)
        np.testing.assert_allclose(s["target"], [row["target_x_m"], row["target_y_m"],
                                                 row["target_z_m"]], atol=1e-4)
        assert f"| conversation | {row['conversation_state']} |" in s["panel"]
        assert f"t = {row['t']:.2f} s" in s["panel"]
        turned += abs(row["head_yaw_deg"]) > 5.0
    assert turned >= 3  # the sample covers turned heads, not only the rest pose


def test_settled_gaze_ray_points_at_the_target(weapon_shop_trace):
    """When a shift has settled (eye + head + torso + root = the attention direction), the
    eyes' ray in the scene passes near the attention target."""
    rows, shown = weapon_shop_trace
    checked = 0
    for k, s in shown.items():
        row = rows[k]
        gaze_yaw = row["eye_yaw_deg"] + row["head_yaw_deg"] + row["torso_yaw_deg"] \
            + row["root_yaw_deg"]
        gaze_pitch = row["eye_pitch_deg"] + row["head_pitch_deg"] + row["torso_pitch_deg"]
        if abs(gaze_yaw - row["attention_yaw_deg"]) + abs(gaze_pitch -
                                                          row["attention_pitch_deg"]) > 0.2:
            continue  # moving
        r, eye_m = s["eye_world"]
        ray = r.apply([0.0, 0.0, 1.0])
        # the left eye looks at the target from where it is (vergence); the split over
        # joints composes to the attention direction to first order in the angles
        to_target = s["target"] - eye_m
        to_target /= np.linalg.norm(to_target)
        angle = math.degrees(math.acos(min(1.0, float(np.dot(ray, to_target)))))
        # the eyes' own saccades ride on top (the user's eyes and mouth, microsaccades): the
        # left eye's angles less the cyclopean eye and the vergence toward the target
        psi = math.radians(row["head_yaw_deg"] + row["torso_yaw_deg"] + row["root_yaw_deg"])
        ex, ez = 0.0315 * math.cos(psi), -0.0315 * math.sin(psi)
        tx, ty, tz = s["target"]
        vy = math.degrees(math.atan2(tx - ex, tz - ez) - math.atan2(tx, tz))
        vp = math.degrees(math.atan2(ty, math.hypot(tx - ex, tz - ez))
                          - math.atan2(ty, math.hypot(tx, tz)))
        angle -= math.hypot(row["eye_left_yaw_deg"] - row["eye_yaw_deg"] - vy,
                            row["eye_left_pitch_deg"] - row["eye_pitch_deg"] - vp)
        # (exact for yaw alone or pitch alone; looking down at the counter, yaw 27 and
        # pitch -42 deg, the composition is 2.7 deg off for the cyclopean eye, up to 4.2 deg
        # for the left eye, which turns further toward the near counter)
        small = min(abs(row["attention_yaw_deg"]), abs(row["attention_pitch_deg"])) < 3.0
        assert angle < (0.3 if small else 4.5), (k, angle, row["attention_yaw_deg"],
                                                 row["attention_pitch_deg"])
        checked += 1
    assert checked >= 3


def test_view_needs_no_jax_and_runtime_no_viser():
    code = ("import sys, gazeshare.runtime; assert 'viser' not in sys.modules; "
            "import gazeshare.view._explorer, gazeshare.view._replay, gazeshare.cli._view; "
            "assert 'jax' not in sys.modules, 'jax'")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr


def test_bvh_replay_gives_the_trace_angles(tmp_path):
    from gazeshare.view._recordings import read_bvh, read_trace

    trace, bvh = tmp_path / "t.csv", tmp_path / "m.bvh"
    r = subprocess.run(GAZESHARE + ["run", "--cues", str(CUES), "--trace", str(trace), "--bvh",
                                    str(bvh), "--seconds", "8"], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    a, b = read_trace(trace), read_bvh(bvh)
    assert len(a.t) == len(b.t)
    np.testing.assert_allclose(b.pose[:, 2:], a.pose[:, 2:], atol=2e-3)
    np.testing.assert_allclose(b.eyes, a.eyes, atol=2e-3)  # each eye its own rotation
    np.testing.assert_allclose(b.pose[:, :2], 0.5 * (a.eyes[:, 0:2] + a.eyes[:, 2:4]),
                               atol=2e-3)  # the eye: the two eyes' mean
    np.testing.assert_allclose(b.t, a.t, atol=1e-5)  # the trace keeps 6 decimals


def test_cue_log_replay_is_the_run(tmp_path):
    """`gazeshare view CUES.jsonl` replays the log through the controller in memory: the
    same ticks as `gazeshare run --cues` writes to its trace, and the controller's events."""
    from gazeshare.view._recordings import read_any, read_trace

    trace = tmp_path / "t.csv"
    r = subprocess.run(GAZESHARE + ["run", "--cues", str(CUES), "--trace", str(trace),
                                    "--seed", "2"], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    before = sorted(tmp_path.rglob("*"))
    (rec,) = read_any(CUES, seed=2)
    ref = read_trace(trace)
    assert len(rec.t) == len(ref.t)
    np.testing.assert_allclose(rec.pose, ref.pose, atol=1e-4)  # the trace keeps 4 decimals
    assert list(rec.states["target_kind"]) == list(ref.states["target_kind"])
    said = [e[2] for e in rec.events if e[1] == "asr"]
    assert said and all(said)  # the recognised text, for the panel and the timeline
    assert sorted(tmp_path.rglob("*")) == before  # the replay wrote nothing


def test_n_characters_side_by_side(tmp_path):
    """A trace of N characters replays as N figures; live, each stage shows its character."""
    from gazeshare.view import LiveView
    from gazeshare.view._live import frame_from_snapshot
    from gazeshare.view._recordings import read_any

    trace = tmp_path / "t.csv"
    r = subprocess.run(GAZESHARE + ["run", "--cues", str(CUES), "--trace", str(trace),
                                    "--characters", "3", "--seconds", "6"],
                       capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    recs = read_any(trace)
    assert [rec.character for rec in recs] == [0, 1, 2]
    assert not np.allclose(recs[0].pose, recs[1].pose)  # their own attention processes
    rows = list(csv.DictReader(open(trace, newline="")))
    one = [r for r in rows if r["character"] == "2"]
    np.testing.assert_allclose(recs[2].pose[:, 2], [float(r["head_yaw_deg"]) for r in one])

    scene = default_scene()
    ctl = Controller(scene=scene, n_characters=3, seed=1)
    view = LiveView("127.0.0.1", 0, scene, titles=("a", "b"), characters=(0, 2))
    try:
        for _ in range(90):
            ctl.tick()
        view.sink(1).want = True
        view.sink(1).write(ctl)
        frame, _ = frame_from_snapshot(view.sink(1).take())
        np.testing.assert_array_equal(frame.pose, ctl.pose[2])
    finally:
        view.close()


def test_explorer_settles_and_shifts():
    from gazeshare.model import load_params, share_angles
    from gazeshare.view._explorer import ExplorerView

    view = ExplorerView(None, host="127.0.0.1", port=0)
    try:
        view.control.position = (-1.2, 0.1, 0.4)  # far to the character's right: a root turn?
        view._on_drag()
        yaw, pitch = view._direction()
        expected = np.array([float(v) for v in share_angles(yaw, pitch)])
        np.testing.assert_allclose(view.settled, expected, atol=1e-9)
        # the stage shows exactly that pose
        from gazeshare.view._figure import local_rotations

        for n, q in local_rotations(expected).items():
            np.testing.assert_allclose(view.stage.joints[n].wxyz, q, atol=1e-9)
        times, poses = view.trajectory()
        np.testing.assert_allclose(poses[0], view.shown_pose, atol=1e-6)  # no jump
        np.testing.assert_allclose(poses[-1], view.settled, atol=0.05)  # ends settled
        # a slider changes the settled pose and the curves
        before = np.concatenate(view.charts["yaw"][0].data[-4:])  # eye, head, torso, root
        view.alpha.value = 0.5
        view._on_param(type("E", (), {"client": object(), "target": view.alpha})())
        assert not np.allclose(np.concatenate(view.charts["yaw"][0].data[-4:]), before)
        view.b[0].value = 60.0  # pushes b2, b3 up: the breakpoints stay ordered
        view._on_param(type("E", (), {"client": object(), "target": view.b[0]})())
        b = [h.value for h in view.b]
        assert b == sorted(b) and b[1] > 60.0
    finally:
        view.close()



def test_explorer_bands_and_verdict_from_a_file(tmp_path):
    from gazeshare.model import ParamFile, load_params, paper_params, save_params
    from gazeshare.view._explorer import curves, goodness_text, interval_band

    unc = {"share.yaw_breakpoints_deg": {"std": [1, 2, 2, 5], "ci95_low": [12, 26, 45, 120],
                                         "ci95_high": [18, 34, 55, 140]},
           "share.alpha": {"std": 0.05, "ci95_low": 0.85, "ci95_high": 1.0}}
    p = tmp_path / "p.json"
    save_params(p, paper_params(), uncertainty=unc)
    pf = load_params(p)
    # the calibration's verdict (provenance.goodness_of_fit), as a loaded file carries it
    pf = ParamFile(pf.params, pf.uncertainty, {"goodness_of_fit": {
        "verdict": "inadequate", "residual_scale_deg": 4.2, "noise_deg": 1.0}})
    band, have, lack = interval_band(pf.params.share, pf, "yaw")
    assert have == ["b1", "b2", "b3", "b4", "alpha"] and lack == ["beta"]
    mid = curves(pf.params.share, "yaw")
    for part, (lo, hi) in band.items():
        assert np.all(lo <= mid[part] + 1e-9) and np.all(mid[part] <= hi + 1e-9)
    assert np.max(band["eye"][1] - band["eye"][0]) > 1.0  # a band, not a line
    assert "inadequate" in goodness_text(pf) and "4.20 deg" in goodness_text(pf)
    assert interval_band(paper_params().share, None, "pitch")[0] == {}


def _demo_like_folder(root):
    """A folder laid out as `gazeshare demo` writes it: two runs' traces and their events."""
    from gazeshare.runtime import iter_cue_file, run_session

    scene = default_scene()
    events = {}
    for name, reactive in (("reactive", True), ("recognition_only", False)):
        ctl = Controller(scene=scene, seed=0, reactive=reactive, record_events=True)
        parser = CueParser(scene)
        sink = TraceSink(root / name / "trace.csv")
        run_session(ctl, iter_cue_file(CUES, parser), parser=parser, sinks=[sink], seconds=12)
        sink.close(True)
        events[name] = {"events": [[t, label, text] for t, label, text in ctl.events]}
    (root / "summary.json").write_text(json.dumps({"runs": events}))
    return root


def test_demo_folder_side_by_side(tmp_path):
    from gazeshare.view._figure import local_rotations
    from gazeshare.view._recordings import read_any
    from gazeshare.view._replay import ReplayView

    recs = read_any(_demo_like_folder(tmp_path))
    assert [r.name for r in recs] == ["reactive attention",
                                      "recognition only (no reactive attention)"]
    assert any(e[1] == "speech_onset" for e in recs[0].events)
    assert not any(e[1] == "speech_onset" for e in recs[1].events)  # no reflexes there
    view = ReplayView(recs, default_scene(), host="127.0.0.1", port=0, autoplay=False)
    try:
        assert len(view.stages) == 2
        x0 = np.asarray(view.stages[0].joints["root"].position)[0]
        x1 = np.asarray(view.stages[1].joints["root"].position)[0]
        assert x1 - x0 > 2.0  # side by side
        onset = next(e[0] for e in recs[0].events if e[1] == "speech_onset")
        assert any(abs((m[0] if isinstance(m, tuple) else m) - round(onset, 3)) < 1e-9
                   for m in view.marks)  # the cue is on the timeline
        t = onset + 1.0
        view.show(t)
        for rec, stage in zip(recs, view.stages):
            row = rec.index_at(t)
            for n, q in local_rotations(rec.pose[row], rec.eyes[row]).items():
                np.testing.assert_allclose(stage.joints[n].wxyz, q, atol=1e-12)
        label = view.cue_labels[0]
        assert label.visible and label.text == "speech onset"  # shown as it happens
        assert not view.cue_labels[1].visible
        assert "speech onset" in view.panels[0]._text
    finally:
        view.close()


# -- the command line -----------------------------------------------------------------------

def _view(args, cwd, **kw):
    return subprocess.run(GAZESHARE + ["view"] + args, capture_output=True, text=True, cwd=cwd,
                          timeout=120, **kw)


def _one_error_line(r):
    assert r.returncode == 1, (r.returncode, r.stderr)
    lines = [ln for ln in r.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and lines[0].startswith("gazeshare "), r.stderr
    assert "Traceback" not in r.stderr
    return lines[0]


def test_busy_port_bad_file_and_missing_browser_are_one_line(tmp_path):
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        s.listen()
        port = s.getsockname()[1]
        line = _one_error_line(_view(["--serve", f"127.0.0.1:{port}", "--seconds", "1"],
                                     tmp_path))
        assert f"127.0.0.1:{port}" in line and "cannot listen" in line
        line = _one_error_line(subprocess.run(
            GAZESHARE + ["run", "--seconds", "1", "--view", f"127.0.0.1:{port}"],
            capture_output=True, text=True, cwd=tmp_path))
        assert "cannot listen" in line
        line = _one_error_line(subprocess.run(
            GAZESHARE + ["demo", "--view", f"127.0.0.1:{port}"], capture_output=True, text=True,
            cwd=tmp_path))
        assert "cannot listen" in line
        assert list(tmp_path.iterdir()) == []  # refused before the demo wrote anything
    bad = tmp_path / "bad.csv"
    bad.write_text(",".join(TRACE_COLUMNS) + "\n0.0,idle,user,user,0,0,1.6,0,0,x,0,0,0,0,0,0,"
                   "0.5,1,0,0,0,0,0\n")
    line = _one_error_line(_view([str(bad), "--serve", "127.0.0.1:0", "--seconds", "1"],
                                 tmp_path))
    assert "bad.csv: line 2: column 'eye_yaw_deg'" in line
    (tmp_path / "x.bvh").write_text("HIERARCHY\nROOT Pelvis\n{\nOFFSET 0 0 0\n}\nMOTION\n")
    line = _one_error_line(_view([str(tmp_path / "x.bvh"), "--seconds", "1"], tmp_path))
    assert "not a gazeshare recording" in line
    line = _one_error_line(_view([str(tmp_path / "nothing.csv"), "--seconds", "1"], tmp_path))
    assert "no such file" in line
    env = {k: v for k, v in os.environ.items() if k not in ("DISPLAY", "WAYLAND_DISPLAY",
                                                             "BROWSER")}
    env["PATH"] = os.path.dirname(sys.executable)  # no browser on it
    line = _one_error_line(_view(["--serve", "127.0.0.1:0", "--seconds", "1", "--open"],
                                 tmp_path, env=env))
    assert "no web browser found" in line and "http" not in line  # refused before serving


def test_seconds_ends_a_view_that_writes_nothing(tmp_path):
    t0 = time.monotonic()
    r = _view(["--serve", "127.0.0.1:0", "--seconds", "1.5"], tmp_path)
    assert r.returncode == 0, r.stderr
    assert time.monotonic() - t0 < 30
    assert re.search(r"share-model explorer \(the paper values\) at http://127\.0\.0\.1:\d+/",
                     r.stderr)
    assert r.stdout == ""  # viser's console banner stays off our output
    assert list(tmp_path.iterdir()) == []


# -- a real browser -------------------------------------------------------------------------

def _chromium():
    from gazeshare.view._browser import BrowserMissing, find_chromium

    try:
        return find_chromium()
    except BrowserMissing as exc:
        pytest.skip(f"no Chromium on this machine ({exc}); .ci/run installs Debian's chromium")


def _png_pixels(data):
    import matplotlib.image as mpimg

    return (mpimg.imread(io.BytesIO(data), format="png")[..., :3] * 255).astype(np.int16)


def _project(point, n_stages, width, height):
    """Pixel (x, y) of a character-frame point in the view's initial camera."""
    from gazeshare.view._live import CAMERA_FOV_DEG, camera_pose

    pos, look = (np.asarray(v, dtype=float) for v in camera_pose(n_stages))
    fwd = (look - pos) / np.linalg.norm(look - pos)
    right = np.cross(fwd, [0.0, 1.0, 0.0])
    right /= np.linalg.norm(right)
    up = np.cross(right, fwd)
    d = np.asarray(point, dtype=float) - pos
    x, y, z = d @ right, d @ up, d @ fwd
    f = 0.5 * height / math.tan(math.radians(CAMERA_FOV_DEG) / 2.0)
    return 0.5 * width + f * x / z, 0.5 * height - f * y / z


def _head_box(n_stages, width, height, stage=0, half_m=0.16):
    from gazeshare.view._figure import FigureGeometry
    from gazeshare.view._live import STAGE_SPACING_M

    g = FigureGeometry.for_eye_height(default_scene().character_eye_height_m)
    centre = g.rest_eyes_m + g.root_position_m + np.array([stage * STAGE_SPACING_M, 0.0, 0.0])
    xs, ys = [], []
    for dx in (-half_m, half_m):
        for dy in (-half_m, half_m):
            x, y = _project(centre + [dx, dy + 0.03, 0.0], n_stages, width, height)
            xs.append(x)
            ys.append(y)
    return int(min(xs)), int(max(xs)) + 1, int(min(ys)), int(max(ys)) + 1


def _shown_time(browser):
    text = browser.evaluate("document.body.innerText") or ""
    m = re.search(r"t = (\d+\.\d+) s", text)
    return float(m.group(1)) if m else None


def _wait_shown(browser, ok, timeout_s=60.0):
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        t = _shown_time(browser)
        if t is not None and ok(t):
            return t
        time.sleep(0.1)
    raise AssertionError(f"the page never showed the time wanted (last {_shown_time(browser)})")


def _screens_differ_at_the_head(a, b, n_stages, width, height, stage=0):
    x0, x1, y0, y1 = _head_box(n_stages, width, height, stage)
    head_a, head_b = a[y0:y1, x0:x1], b[y0:y1, x0:x1]
    # the box is on the figure: it holds the head's skin-coloured pixels in both frames
    for img in (head_a, head_b):
        skin = (img[..., 0] > 170) & (img[..., 0] - img[..., 2] > 35)
        assert skin.sum() > 30, "the head is not where the camera puts it"
    changed = (np.abs(head_a - head_b).sum(axis=-1) > 60).mean()
    # a region the character never enters (the floor's far corner) stays as it was
    far = (np.abs(a[-60:, :80] - b[-60:, :80]).sum(axis=-1) > 60).mean()
    return changed, far


def _wait_ready(browser, timeout_s=90.0):
    """Until the page has drawn the scene (the first frames of a software renderer come
    late on a loaded machine): the head's box holds skin-coloured pixels."""
    x0, x1, y0, y1 = _head_box(1, W, H)
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        img = _png_pixels(browser.screenshot())[y0:y1, x0:x1]
        if ((img[..., 0] > 170) & (img[..., 0] - img[..., 2] > 35)).sum() > 30:
            _dismiss_notifications(browser)
            time.sleep(0.6)  # the notification's closing animation
            return
        time.sleep(0.3)
    raise AssertionError("the page never drew the figure")


def _check_canvas(img):
    # non-blank: a rendered scene, not a white page (many distinct colours, dark pixels)
    assert img.std() > 20
    assert len(np.unique(img.reshape(-1, 3) // 8, axis=0)) > 50
    assert (img.sum(axis=-1) < 300).mean() > 0.002


def _dismiss_notifications(browser):
    browser.evaluate("document.querySelectorAll('.mantine-Notification-closeButton')"
                     ".forEach(b => b.click())")


def _start(cmd, cwd):
    proc = subprocess.Popen(cmd, cwd=cwd, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True)
    line = proc.stderr.readline()
    m = re.search(r"http://127\.0\.0\.1:\d+/", line)
    if m is None:
        proc.kill()
        raise AssertionError(f"no address printed: {line}{proc.stderr.read()}")
    return proc, m.group(0)


W, H = 960, 640


def _head_trace(path, seconds=12.0, turn_s=2.0, rate=30.0):
    """A trace whose head is turned 50 deg right until ``turn_s``, then 50 deg left."""
    with open(path, "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(TRACE_COLUMNS)
        for k in range(int(seconds * rate)):
            t = k / rate
            yaw = -50.0 if t < turn_s else 50.0
            x, z = 1.6 * math.sin(math.radians(yaw)), 1.6 * math.cos(math.radians(yaw))
            w.writerow([f"{t:.6f}", "idle", "user", "user", f"{x:.4f}", "0", f"{z:.4f}",
                        f"{yaw:.4f}", "0", "0", "0", f"{yaw:.4f}", "0", "0", "0", "0", "0.5",
                        "1", "0", "0", "0", "0", "0"])


def test_replay_in_a_real_browser(tmp_path):
    from gazeshare.view._browser import HeadlessBrowser

    _chromium()
    trace = tmp_path / "turn.csv"
    _head_trace(trace)
    work = tmp_path / "cwd"
    work.mkdir()
    proc, url = _start(GAZESHARE + ["view", str(trace), "--serve", "127.0.0.1:0",
                                    "--seconds", "60", "--paused"], work)
    try:
        with HeadlessBrowser(width=W, height=H) as b:
            b.open(url)
            _wait_shown(b, lambda t: t == 0.0)
            _wait_ready(b)
            a = _png_pixels(b.screenshot())
            # press play in the page, as a user would
            assert b.evaluate("(() => { const b = [...document.querySelectorAll('button')]"
                              ".find(e => e.textContent.trim() == 'play / pause');"
                              " if (!b) return false; b.click(); return true; })()")
            _wait_shown(b, lambda t: t > 3.5)
            time.sleep(0.3)
            img = _png_pixels(b.screenshot())
        _check_canvas(a)
        _check_canvas(img)
        changed, far = _screens_differ_at_the_head(a, img, 1, W, H)
        assert changed > 0.05, changed
        assert far < 0.01, far
    finally:
        proc.kill()
        proc.wait()
    assert list(work.iterdir()) == []


def test_run_view_in_a_real_browser(tmp_path):
    """A live run with a browser connected: the head turns when the user moves; closing the
    browser does not stop the run; the trace written beside it turns the head too."""
    from gazeshare.view._browser import HeadlessBrowser

    _chromium()
    # always on the user (R = 1 in every state), the user's face moves across at t = 6 s
    from gazeshare.model import paper_params, save_params
    from gazeshare.model import StateAttention

    p = paper_params()
    states = {k: StateAttention(1.0, v.L_s) for k, v in p.attention.states.items()}
    params = tmp_path / "always_user.json"
    save_params(params, p.replace(attention=type(p.attention)(
        states=states, mutual_gaze_aversion_after_s=3600.0)))
    # the user's face moves from the character's right to its left and back every 5 s
    log = tmp_path / "cues.jsonl"
    log.write_text("".join(json.dumps({"t": float(t), "type": "user_face",
                                       "scene_m": [-1.3 if (t // 5) % 2 == 0 else 1.3, 0.0, 1.0]})
                           + "\n" for t in range(0, 20, 5)))
    trace = tmp_path / "trace.csv"
    proc, url = _start(GAZESHARE + ["run", "--cues", str(log), "--params", str(params),
                                    "--trace", str(trace), "--seconds", "20",
                                    "--view", "127.0.0.1:0"], tmp_path)

    def settled(t):  # at least 1.2 s after the face moved, before it moves again
        return 1.2 < t % 5.0 < 4.8

    def shot_in_phase(b, phase=None):
        """A screenshot taken while the shown time stays within one settled phase (the
        time read before and after it); ``phase``: that one, else the first that comes."""
        while True:
            t0 = _wait_shown(b, lambda t: settled(t) and (phase is None or t // 5 == phase))
            png = b.screenshot()
            t1 = _shown_time(b)
            if t1 is not None and t1 // 5 == t0 // 5 and settled(t1):
                return png, t0
            assert phase is None or t1 // 5 <= phase, "the run passed the phase wanted"

    try:
        with HeadlessBrowser(width=W, height=H) as b:
            b.open(url)
            _wait_ready(b)
            png_a, t_a = shot_in_phase(b)
            png_b, t_b = shot_in_phase(b, t_a // 5 + 1)
        a, img, shot = _png_pixels(png_a), _png_pixels(png_b), png_b
        # the browser is gone; the run goes on to its end
        out, err = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode == 0, err
    assert "1200 ticks (20.00 s at 60 Hz" in out.splitlines()[-1]
    _check_canvas(a)
    _check_canvas(img)
    changed, far = _screens_differ_at_the_head(a, img, 1, W, H)
    assert changed > 0.05, changed
    assert far < 0.01, far
    rows = _read_trace(trace)
    yaw_a, yaw_b = rows[round(t_a * 60)]["head_yaw_deg"], rows[round(t_b * 60)]["head_yaw_deg"]
    assert yaw_a * yaw_b < 0 and abs(yaw_a - yaw_b) > 40  # the head turned across
    target = os.environ.get("GAZESHARE_VIEW_SCREENSHOT")
    if target:  # the README's picture: `GAZESHARE_VIEW_SCREENSHOT=docs/img/view.png pytest ...`
        Path(target).write_bytes(shot)



def test_traces_and_options_the_slider_cannot_take_are_one_line(tmp_path, capsys):
    """A tick repeated or before the session's start, a character number in a digit that is
    not ASCII, ``--at nan`` and an address this machine does not have (port 0 too: the
    server waited forever) are refused before a server starts."""
    from gazeshare.cli.main import main

    good = tmp_path / "good.csv"
    _head_trace(good, seconds=1.0)
    rows = good.read_text().splitlines()
    cases = {"repeated": [rows[0]] + [",".join(["0.0"] + r.split(",")[1:]) for r in rows[1:]],
             "negative": [rows[0]] + [",".join([f"{float(r.split(',')[0]) - 5:.6f}"]
                                               + r.split(",")[1:]) for r in rows[1:]],
             "digit": ["character," + rows[0]] + ["\u00b2," + r for r in rows[1:]]}
    messages = {"repeated": "line 3: column 't': time does not go on",
                "negative": "line 2: column 't': -5 is not a session time",
                "digit": "line 2: column 'character': not a character number"}
    for name, lines in cases.items():
        path = tmp_path / f"{name}.csv"
        path.write_text("\n".join(lines) + "\n")
        assert main(["view", str(path), "--seconds", "1", "--serve", "127.0.0.1:0"]) == 1
        err = capsys.readouterr().err.strip()
        assert messages[name] in err and "\n" not in err, err
    line = _one_error_line(_view([str(good), "--at", "nan", "--seconds", "1", "--serve",
                                  "127.0.0.1:0"], tmp_path))
    assert "--at must be a finite number of seconds" in line
    line = _one_error_line(_view([str(good), "--seconds", "1", "--serve", "192.0.2.1:0"],
                                 tmp_path))
    assert "view address 192.0.2.1:0: cannot listen there" in line
