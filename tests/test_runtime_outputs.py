"""Runtime outputs: trace CSV, BVH recording, VMC over OSC/UDP, timeline figure, layering."""

import csv
import math
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from gazeshare.runtime import (
    LAYERED_JOINTS,
    TRACE_COLUMNS,
    VMC_BONES,
    BvhSink,
    Controller,
    CueParser,
    TimelineRecorder,
    TraceSink,
    VmcSink,
    default_scene,
    iter_cue_file,
    joint_yaw_pitch_deg,
    layer_on_base,
    quat_from_yaw_pitch,
    quat_to_unity,
    run_session,
    timeline_figure,
)

DATA = Path(__file__).parent / "data" / "runtime"
LOG = DATA / "weapon_shop_cues.jsonl"
SPEC_COLUMNS = ("t, conversation_state, attention_state, target_kind, target_x_m, target_y_m, "
                "target_z_m, attention_yaw_deg, attention_pitch_deg, eye_yaw_deg, eye_pitch_deg, "
                "head_yaw_deg, head_pitch_deg, torso_yaw_deg, torso_pitch_deg, root_yaw_deg, R, "
                "L_s, eye_left_yaw_deg, eye_left_pitch_deg, eye_right_yaw_deg, "
                "eye_right_pitch_deg, lid_closed").split(", ")


def session(sinks, *, seconds=None, seed=0, n=1):
    scene = default_scene()
    ctl = Controller(scene=scene, seed=seed, n_characters=n, record_events=True)
    parser = CueParser(scene)
    summary = run_session(ctl, iter_cue_file(LOG, parser), parser=parser, sinks=sinks,
                          seconds=seconds)
    for s in sinks:
        s.close(True)
    return ctl, summary


def read_trace(path):
    with open(path, newline="") as fh:
        rows = list(csv.reader(fh))
    return rows[0], rows[1:]


def test_trace_columns_rows_and_byte_identical_replay(tmp_path):
    a, b, c = tmp_path / "a.csv", tmp_path / "b.csv", tmp_path / "c.csv"
    ctl, summary = session([TraceSink(a)], seconds=12.0, seed=4)
    session([TraceSink(b)], seconds=12.0, seed=4)
    session([TraceSink(c)], seconds=12.0, seed=5)
    header, rows = read_trace(a)
    assert header == SPEC_COLUMNS == list(TRACE_COLUMNS)
    assert len(rows) == summary.ticks == 720
    assert a.read_bytes() == b.read_bytes()
    assert a.read_bytes() != c.read_bytes()
    states = {r[1] for r in rows}
    assert states <= {"idle", "speaking_start", "speaking", "speaking_end", "listening"}
    assert {"idle", "listening", "speaking_start"} <= states
    assert {r[2] for r in rows} == {"user", "other"}
    assert {r[3] for r in rows} <= {"user", "idle", "motion", "joint", "aversion"}
    assert float(rows[1][0]) == pytest.approx(1 / 60, abs=1e-6)
    assert not list(tmp_path.glob(".*"))  # no temp files left


def test_failed_session_leaves_no_file(tmp_path):
    sink = TraceSink(tmp_path / "t.csv")
    ctl = Controller()
    for _ in range(5):
        ctl.tick()
        sink.write(ctl)
    sink.close(False)
    assert list(tmp_path.iterdir()) == []


def parse_bvh(text):
    """A minimal BVH reader: joints with channels, frame count, frame time, frame values."""
    lines = text.splitlines()
    joints, channels, i = [], [], 0
    while lines[i].strip() != "MOTION":
        words = lines[i].split()
        if words and words[0] in ("ROOT", "JOINT"):
            joints.append(words[1])
        elif words and words[0] == "CHANNELS":
            assert int(words[1]) == len(words) - 2
            channels.append((joints[-1], tuple(words[2:])))
        i += 1
    frames = int(lines[i + 1].split(":")[1])
    frame_time = float(lines[i + 2].split(":")[1])
    values = np.array([[float(x) for x in ln.split()] for ln in lines[i + 3:] if ln.strip()])
    return joints, channels, frames, frame_time, values


def test_bvh_recording_parses_with_the_motion(tmp_path):
    path, trace = tmp_path / "out.bvh", tmp_path / "t.csv"
    ctl, summary = session([BvhSink(path, 60.0), TraceSink(trace)], seconds=10.0, seed=1)
    text = path.read_text()
    assert text.count("{") == text.count("}")
    joints, channels, frames, frame_time, values = parse_bvh(text)
    assert joints == ["Hips", "Spine", "Chest", "Neck", "Head", "LeftEye", "RightEye"]
    assert frames == summary.ticks == values.shape[0] == 600
    assert frame_time == pytest.approx(1 / 60)
    assert values.shape[1] == sum(len(c) for _, c in channels) == 3 + 7 * 3
    header, rows = read_trace(trace)
    col = {name: i for i, name in enumerate(header)}
    head_yaw = np.array([float(r[col["head_yaw_deg"]]) for r in rows])
    root = np.array([float(r[col["root_yaw_deg"]]) for r in rows])
    offs = {name: 3 + 3 * k for k, name in enumerate(joints)}  # Yrot Xrot Zrot after Hips pos
    np.testing.assert_allclose(values[:, offs["Head"]] + values[:, offs["Neck"]], head_yaw,
                               atol=2e-4)
    # each eye its own rotation: the trace's per-eye angles (vergence makes them differ)
    for joint, side in (("LeftEye", "left"), ("RightEye", "right")):
        yaw = np.array([float(r[col[f"eye_{side}_yaw_deg"]]) for r in rows])
        pitch = np.array([float(r[col[f"eye_{side}_pitch_deg"]]) for r in rows])
        np.testing.assert_allclose(values[:, offs[joint]], yaw, atol=1e-4)
        np.testing.assert_allclose(-values[:, offs[joint] + 1], pitch, atol=1e-4)
    assert np.abs(values[:, offs["LeftEye"]] - values[:, offs["RightEye"]]).max() > 1.0
    np.testing.assert_allclose(values[:, offs["Hips"]], root, atol=1e-4)
    assert np.abs(values[:, offs["Head"]]).max() > 5.0


def test_layering_distribution_and_quaternions():
    pose = np.array([10.0, -5.0, 30.0, 12.0, 40.0, 0.0, 20.0])
    yp = joint_yaw_pitch_deg(pose)
    names = list(LAYERED_JOINTS)
    assert yp[names.index("Hips")].tolist() == [20.0, 0.0]
    assert yp[names.index("Spine"), 0] + yp[names.index("Chest"), 0] == pytest.approx(40.0)
    assert yp[names.index("Neck"), 1] + yp[names.index("Head"), 1] == pytest.approx(12.0)
    assert yp[names.index("LeftEye")].tolist() == yp[names.index("RightEye")].tolist() == [10, -5]
    # Ry(yaw) Rx(-pitch) turns forward (+z) to the direction (yaw left, pitch up)
    q = quat_from_yaw_pitch(35.0, 20.0)
    w, x, y, z = q
    R = np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
                  [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
                  [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)]])
    fwd = R @ [0, 0, 1]
    assert math.degrees(math.atan2(fwd[0], fwd[2])) == pytest.approx(35.0)
    assert math.degrees(math.asin(fwd[1])) == pytest.approx(20.0)
    # Unity: +x right; a left turn is a negative rotation about Unity's +y
    ux, uy, uz, uw = quat_to_unity(quat_from_yaw_pitch(30.0, 0.0))
    assert uy == pytest.approx(-math.sin(math.radians(15.0))) and uw > 0
    # over an identity base, layering gives the offsets themselves
    base = np.tile([1.0, 0, 0, 0], (7, 1))
    np.testing.assert_allclose(layer_on_base(base, pose), quat_from_yaw_pitch(yp[:, 0], yp[:, 1]))


def receive_vmc(ctl, ticks, *, scene, every_tick=None):
    """Tick ``ctl`` ``ticks`` times into a VmcSink and return the messages a python-osc
    receiver on loopback decoded, in arrival order: [(address, args)]."""
    from pythonosc.dispatcher import Dispatcher
    # a receiver handles datagrams in arrival order, as a VMC client does (the threading
    # server runs one thread per datagram, so its handlers could append out of order)
    from pythonosc.osc_server import BlockingOSCUDPServer

    got = []
    lock = threading.Lock()

    def handler(address, *args):
        with lock:
            got.append((address, args))

    disp = Dispatcher()
    disp.map("/VMC/Ext/*", handler)
    server = BlockingOSCUDPServer(("127.0.0.1", 0), disp)
    port = server.server_address[1]
    thread = threading.Thread(target=server.serve_forever, daemon=True)
    thread.start()
    try:
        sink = VmcSink("127.0.0.1", port, scene=scene)
        for _ in range(ticks):
            ctl.tick()
            sink.write(ctl)
            if every_tick is not None:
                every_tick(ctl)
            time.sleep(0.002)
        sink.close()
        deadline = time.monotonic() + 3.0
        while time.monotonic() < deadline:
            with lock:
                if sum(a == "/VMC/Ext/T" for a, _ in got) >= ticks:
                    break
            time.sleep(0.02)
    finally:
        server.shutdown()
        server.server_close()
    with lock:
        return list(got)


def test_vmc_stream_decoded_by_independent_receivers():
    scene = default_scene()
    ctl = Controller(scene=scene, seed=3)
    poses = []
    msgs = receive_vmc(ctl, 40, scene=scene, every_tick=lambda c: poses.append(c.pose[0].copy()))
    times = [args[0] for a, args in msgs if a == "/VMC/Ext/T"]
    assert len(times) == 40 and times == sorted(times)
    bones = [args for a, args in msgs if a == "/VMC/Ext/Bone/Pos"]
    assert len(bones) == 40 * len(VMC_BONES)
    assert {b[0] for b in bones} == set(VMC_BONES)
    assert all(len(b) == 8 and math.isclose(sum(v * v for v in b[4:]), 1.0, rel_tol=1e-5)
               for b in bones)
    assert sum(a == "/VMC/Ext/Root/Pos" for a, _ in msgs) == 40
    assert all(args == (1,) for a, args in msgs if a == "/VMC/Ext/OK")
    # the last Head rotation is the layered offset of the last pose, in Unity's frame
    last_head = [b for b in bones if b[0] == "Head"][-1]
    yp = joint_yaw_pitch_deg(poses[-1])[list(LAYERED_JOINTS).index("Head")]
    np.testing.assert_allclose(last_head[4:], quat_to_unity(quat_from_yaw_pitch(*yp)), atol=1e-6)
    # the vmcp package's event types accept the same messages (Unity bone names, fields)
    events = pytest.importorskip("vmcp.events")
    ev = events.BoneTransformEvent.from_message_data("test", "/VMC/Ext/Bone/Pos", last_head)
    assert ev.joint.value == "Head" and ev.rotation.w == pytest.approx(last_head[7])
    root = [args for a, args in msgs if a == "/VMC/Ext/Root/Pos"][-1]
    events.RootTransformEvent.from_message_data("test", "/VMC/Ext/Root/Pos", root)
    events.StateEvent.from_message_data("test", "/VMC/Ext/OK", (1,))
    events.RelativeTimeEvent.from_message_data("test", "/VMC/Ext/T", (times[-1],))


def test_timeline_figure(tmp_path):
    rec = TimelineRecorder()
    ctl, _ = session([rec], seconds=18.0, seed=0)
    labels = {e[1] for e in ctl.events}
    assert {"speech_onset", "motion", "joint_attention", "mutual_gaze", "asr", "reply"} <= labels
    out = timeline_figure(tmp_path / "tl.png", rec, ctl.events)
    assert Path(out).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_timeline_legends_every_colour(tmp_path, monkeypatch):
    """Each panel has a legend beside it (the conversation states' colours included), the
    cues carry fig. 12's words, and given utterances are the user's bars."""
    import matplotlib.pyplot as plt

    from gazeshare.runtime import CUE_NAMES
    from gazeshare.runtime import _timeline

    rec = TimelineRecorder()
    ctl, _ = session([rec], seconds=6.0, seed=0)
    figs = []
    monkeypatch.setattr(plt, "close", lambda fig: figs.append(fig))
    _timeline.timeline_figure(tmp_path / "tl.png", rec, ctl.events, utterances=[(1.0, 2.5)])
    fig = figs[0]
    legends = [ax.get_legend() for ax in fig.axes]
    assert all(legends)
    texts = {t.get_text() for leg in legends for t in leg.get_texts()}
    assert {"listening", "speaking", "idle", "character speaks"} <= texts
    assert set(CUE_NAMES.values()) <= texts
    bars = fig.axes[0].collections[0].get_paths()
    assert len(bars) == 1 and np.allclose(bars[0].get_extents().x0, 1.0)
    for t in fig.findobj(lambda a: hasattr(a, "get_fontsize") and hasattr(a, "get_text")):
        assert not t.get_text().strip() or t.get_fontsize() >= 9


def test_vmc_stream_received_by_the_vmcp_package():
    """vmcp's own receiver (osc4py3 backend): an OSC/VMC stack written by others."""
    pytest.importorskip("osc4py3")
    import socket

    from vmcp.events import (BoneTransformEvent, RelativeTimeEvent, RootTransformEvent,
                             StateEvent)
    from vmcp.facades import on_receive
    from vmcp.osc import OSC
    from vmcp.osc.backend.osc4py3 import as_eventloop

    probe = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    probe.bind(("127.0.0.1", 0))
    port = probe.getsockname()[1]
    probe.close()
    got = []
    scene = default_scene()
    with OSC(as_eventloop) as osc:
        receiver = osc.create_receiver("127.0.0.1", port, "gazeshare-test").open()
        for event in (RootTransformEvent, BoneTransformEvent, StateEvent, RelativeTimeEvent):
            on_receive(receiver, event, got.append)
        ctl = Controller(scene=scene, seed=3)
        sink = VmcSink("127.0.0.1", port, scene=scene)
        for _ in range(20):
            ctl.tick()
            sink.write(ctl)
            osc.run()
            time.sleep(0.002)
        deadline = time.monotonic() + 3.0
        while len(got) < 20 * (len(VMC_BONES) + 3) and time.monotonic() < deadline:
            osc.run()
            time.sleep(0.01)
        sink.close()
    assert len(got) == 20 * (len(VMC_BONES) + 3)
    bones = [e for e in got if isinstance(e, BoneTransformEvent)]
    assert sorted({e.joint.value for e in bones}) == sorted(VMC_BONES)
    times = [e.delta for e in got if isinstance(e, RelativeTimeEvent)]
    assert times == sorted(times) and times[-1] == pytest.approx(19 / 60, abs=1e-6)
    assert all(e.model_state.value == 1 for e in got if isinstance(e, StateEvent))


def test_vmc_receiver_sees_blink_values_and_distinct_eye_bones():
    import dataclasses

    from gazeshare.model import BlinkRates, paper_params

    p = paper_params()
    p = p.replace(eyes=dataclasses.replace(p.eyes, blink_rate_per_min=BlinkRates(*(120.0,) * 5)))
    scene = default_scene()
    ctl = Controller(p, scene, seed=2)
    ticks = 90
    sent = []
    msgs = receive_vmc(ctl, ticks, scene=scene,
                       every_tick=lambda c: sent.append(float(c.lid_closed[0])))
    blend = [args for a, args in msgs if a == "/VMC/Ext/Blend/Val"]
    apply = [a for a, _ in msgs if a == "/VMC/Ext/Blend/Apply"]
    assert len(blend) == len(apply) == ticks
    assert all(b[0] == "Blink" for b in blend)
    np.testing.assert_allclose([b[1] for b in blend], sent, atol=1e-6)  # float32
    assert max(b[1] for b in blend) > 0.9  # a blink was seen
    # each tick's Blend/Val comes before its Apply
    order = [a for a, _ in msgs if a in ("/VMC/Ext/Blend/Val", "/VMC/Ext/Blend/Apply")]
    assert order == ["/VMC/Ext/Blend/Val", "/VMC/Ext/Blend/Apply"] * ticks
    eyes = {}
    for a, args in msgs:
        if a == "/VMC/Ext/Bone/Pos" and args[0] in ("LeftEye", "RightEye"):
            eyes.setdefault(args[0], []).append(args[4:8])
    left, right = np.array(eyes["LeftEye"]), np.array(eyes["RightEye"])
    assert len(left) == len(right) == ticks
    assert np.abs(left - right).max() > 1e-3  # vergence: the two eyes rotate differently
