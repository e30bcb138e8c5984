"""Sensors: gaze point (eq. 9-12), head-tracker adapters, camera motion, speech level, faults."""

import json
import math
import socket
import struct
import time
import uuid

import numpy as np
import pytest

from gazeshare.errors import InputError
from gazeshare.runtime import ScreenGeometry, default_scene
from gazeshare.sensors import (
    CueQueue,
    Faults,
    GazeMapper,
    LevelConfig,
    LevelDetector,
    LiveSource,
    MotionConfig,
    MotionDetector,
    OpenTrackReceiver,
    SessionClock,
    block_dbfs,
    decode_opentrack,
    gaze_point_px,
    hatire_frame,
    hue_deg,
    open_live_source,
    opentrack_datagram,
    parse_hatire,
    parse_head_tracker,
)

# 1 px per mm: a 2.0 x 1.5 m screen in a 2000 x 1500 window, top edge 2.0 m above the floor
GEO = ScreenGeometry(width_m=2.0, height_m=1.5, window_px=(2000, 1500), top_height_m=2.0,
                     user_distance_m=2.0, user_eye_height_m=1.25, user_offset_m=0.0)
GEO_P = ScreenGeometry(width_m=2.0, height_m=1.5, window_px=(2000, 1500), top_height_m=2.0,
                       user_distance_m=2.0, user_eye_height_m=1.25, user_offset_m=0.5)


def _wait_for(pred, timeout=5.0):
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if pred():
            return True
        time.sleep(0.01)
    return pred()


# -- eq. 9-12 -------------------------------------------------------------------------------

@pytest.mark.parametrize("geo, yaw, pitch, expect", [
    # straight ahead: the point in front of the eye, (L - H_e) below the top edge
    pytest.param(GEO, 0.0, 0.0, (1000.0, 750.0), id="ray-ahead"),
    # yaw right by atan(1/2): D tan = 1.0 m right of centre = the right edge
    pytest.param(GEO, -math.degrees(math.atan(0.5)), 0.0, (2000.0, 750.0), id="ray-right-edge"),
    # pitch up by atan(0.75/2): 0.75 m up = the top edge
    pytest.param(GEO, 0.0, math.degrees(math.atan(0.375)), (1000.0, 0.0), id="ray-top-edge"),
    # yaw left 45, pitch up 45: 2 m left, up 2 tan45 / cos45 = 2.828 m
    pytest.param(GEO, 45.0, 45.0, (-1000.0, 750.0 - 2000.0 * math.sqrt(2)), id="ray-diagonal"),
    # user standing 0.5 m right of centre
    pytest.param(GEO_P, 0.0, 0.0, (1500.0, 750.0), id="ray-offset"),
])
def test_gaze_ray_hand_cases(geo, yaw, pitch, expect):
    got = GazeMapper(geo)(yaw, pitch)
    np.testing.assert_allclose(got, expect, atol=1e-6)
    np.testing.assert_allclose(gaze_point_px(yaw, pitch, geo), expect, atol=1e-6)
    # the runtime's own mapping of the same geometry agrees
    scene = default_scene()
    import dataclasses
    other = dataclasses.replace(scene, screen=geo)
    np.testing.assert_allclose(other.screen_px_from_head(yaw, pitch), expect, atol=1e-6)


def test_gaze_eq9_hand_cases():
    m = GazeMapper(GEO, model="eq9")
    # eyes at the screen's centre height (L - H_s/2 = 1.25), P = 0: x0 = 0, y0 = 750
    assert m(0.0, 0.0) == pytest.approx((1000.0, 750.0))
    # eq. 11: theta at the right edge = atan((W_s/2 - P)/D) -> x1 = W_w/2 (yaw is to the right)
    assert m(-math.degrees(math.atan(0.5)), 0.0) == pytest.approx((2000.0, 750.0))
    # theta at the top edge = atan((L - H_e)/D) -> y1 = H_w/2
    assert m(0.0, math.degrees(math.atan(0.375))) == pytest.approx((1000.0, 0.0))
    # linear in the angle (the ray model is not): half the right-edge angle -> a quarter window
    half = -math.degrees(math.atan(0.5)) / 2
    assert m(half, 0.0)[0] == pytest.approx(1500.0)
    # the ray: D tan(theta/2) with tan(theta/2) = (sqrt(1 + 0.5^2) - 1) / 0.5, 1000 px per m
    assert GazeMapper(GEO)(half, 0.0)[0] == pytest.approx(1000.0 + 4000.0 * (math.sqrt(1.25) - 1))
    # P = 0.5 m: x0 = P W_w / W_s = 500; eq. 10's W_w/2 scale overshoots the edge by x0
    mp = GazeMapper(GEO_P, model="eq9")
    assert mp(0.0, 0.0) == pytest.approx((1500.0, 750.0))
    assert mp(-math.degrees(math.atan(0.25)), 0.0)[0] == pytest.approx(2500.0)
    # eyes 0.25 m above the bottom edge: y0 = 1500 * 0.25 / 1.5 = 250, straight ahead at 1250
    low = ScreenGeometry(width_m=2.0, height_m=1.5, window_px=(2000, 1500), top_height_m=2.0,
                         user_distance_m=2.0, user_eye_height_m=0.75, user_offset_m=0.0)
    assert GazeMapper(low, model="eq9")(0.0, 0.0) == pytest.approx((1000.0, 1250.0))
    assert GazeMapper(low)(0.0, 0.0) == pytest.approx((1000.0, 1250.0))


def test_gaze_vectorised_matches_scalar_and_misses_are_nan():
    rng = np.random.default_rng(1)
    yaw = rng.uniform(-60, 60, 200)
    pitch = rng.uniform(-40, 40, 200)
    for model in ("ray", "eq9"):
        m = GazeMapper(GEO, model=model)
        batch = m.batch(yaw, pitch)
        assert batch.shape == (200, 2)
        scalar = np.array([m(y, p) for y, p in zip(yaw, pitch)])
        np.testing.assert_allclose(batch, scalar, rtol=1e-12, atol=1e-9)
    out = gaze_point_px([95.0, -90.0, 0.0], [0.0, 0.0, 90.0], GEO)
    assert np.isnan(out).all()
    assert np.isnan(GazeMapper(GEO)(91.0, 0.0)).all()
    # broadcasting: a row of yaws against a column of pitches
    assert gaze_point_px(np.zeros(3), np.zeros((4, 1)), GEO).shape == (4, 3, 2)


def test_gaze_bad_geometry_is_refused():
    import dataclasses
    with pytest.raises(ValueError, match="user_offset_m"):
        GazeMapper(dataclasses.replace(GEO, user_offset_m=1.5))
    with pytest.raises(ValueError, match="user_distance_m"):
        GazeMapper(dataclasses.replace(GEO, user_distance_m=0.0))
    with pytest.raises(ValueError, match="top_height_m"):
        GazeMapper(dataclasses.replace(GEO, user_eye_height_m=2.0), model="eq9")
    with pytest.raises(ValueError, match="model"):
        GazeMapper(GEO, model="linear")


# -- head trackers ----------------------------------------------------------------------------

def test_opentrack_decode():
    d = opentrack_datagram(1.0, 2.0, 3.0, 10.0, -5.0, 2.5)
    assert len(d) == 48
    assert d == struct.pack("<6d", 1.0, 2.0, 3.0, 10.0, -5.0, 2.5)
    assert decode_opentrack(d) == (1.0, 2.0, 3.0, 10.0, -5.0, 2.5)
    assert decode_opentrack(d[:47]) is None
    assert decode_opentrack(d + b"\0") is None
    assert decode_opentrack(struct.pack("<6d", 0, 0, 0, math.nan, 0, 0)) is None


def test_opentrack_loopback_decodes_and_counts_malformed():
    clock, q, faults = SessionClock(), CueQueue(), Faults()
    rx = OpenTrackReceiver(clock, q, faults, host="127.0.0.1", port=0, geometry=GEO,
                           max_rate_hz=0).start()
    port = rx.address[1]
    tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        yaws = [0.0, -math.degrees(math.atan(0.5)), 12.5]
        for yaw in yaws:
            tx.sendto(opentrack_datagram(0, 0, 0, yaw, 0.0, 0.0), ("127.0.0.1", port))
        tx.sendto(b"\x00" * 47, ("127.0.0.1", port))
        tx.sendto(struct.pack("<6d", 0, 0, 0, 0, math.inf, 0), ("127.0.0.1", port))
        tx.sendto(opentrack_datagram(0, 0, 0, 0.0, math.degrees(math.atan(0.375)), 0),
                  ("127.0.0.1", port))
        assert _wait_for(lambda: rx.poses + rx.malformed >= 6)
    finally:
        tx.close()
        rx.close()
    cues = q.drain()
    assert [c["type"] for c in cues] == ["user_gaze"] * 4
    assert cues[0]["screen_px"] == pytest.approx([1000.0, 750.0])
    assert cues[1]["screen_px"] == pytest.approx([2000.0, 750.0])
    assert cues[2]["yaw_deg"] == pytest.approx(12.5)
    assert cues[3]["screen_px"] == pytest.approx([1000.0, 0.0], abs=0.01)
    assert all(a["t"] <= b["t"] for a, b in zip(cues, cues[1:]))
    assert rx.malformed == 2
    assert len([f for f in faults.reports if "malformed" in f]) == 1


def test_opentrack_rate_limit_and_signs():
    clock, q, faults = SessionClock(), CueQueue(), Faults()
    rx = OpenTrackReceiver(clock, q, faults, port=0, geometry=GEO, max_rate_hz=60,
                           yaw_sign=-1.0)
    for i in range(10):  # 10 poses within 10 ms -> one cue
        rx.on_pose(1.0 + i * 0.001, 10.0, 0.0)
    rx.on_pose(1.02, 10.0, 0.0)
    rx.close()
    cues = q.drain()
    assert len(cues) == 2 and cues[0]["yaw_deg"] == -10.0 and cues[0]["screen_px"][0] > 1000


@pytest.mark.parametrize("by", ["name", "type"])
def test_lsl_outlet_is_read(by):
    pylsl = pytest.importorskip("pylsl")
    name = f"gazeshare-test-{uuid.uuid4().hex[:8]}"
    info = pylsl.StreamInfo(name, f"HeadPose-{name}", 3, 100, "double64", name)
    chans = info.desc().append_child("channels")
    for label in ("roll", "yaw", "pitch"):  # labelled out of order on purpose
        chans.append_child("channel").append_child_value("label", label)
    outlet = pylsl.StreamOutlet(info)
    clock, q, faults = SessionClock(), CueQueue(), Faults()
    from gazeshare.sensors import LslHeadPose
    which = {"name": name} if by == "name" else {"stream_type": f"HeadPose-{name}"}
    sensor = LslHeadPose(clock, q, faults, **which, geometry=GEO, max_rate_hz=0).start()
    try:
        assert sensor.connected.wait(10.0), faults.reports
        time.sleep(0.2)
        for yaw in (0.0, -math.degrees(math.atan(0.5))):
            outlet.push_sample([3.0, yaw, 0.0])
        assert _wait_for(lambda: sensor.poses >= 2)
    finally:
        sensor.close()
        del outlet
    cues = q.drain()
    assert [c["screen_px"] for c in cues[:2]] == [pytest.approx([1000.0, 750.0]),
                                                  pytest.approx([2000.0, 750.0])]
    now = clock.now()
    assert all(0.0 <= c["t"] <= now for c in cues)


def test_hatire_frames_parse_with_resync():
    f1 = hatire_frame(1, 10.0, -5.0, 1.0, 0.1, 0.2, 0.3)
    f2 = hatire_frame(2, 20.0, 5.0, 0.0)
    assert len(f1) == 30 and f1[:2] == b"\xaa\xaa" and f1[-2:] == b"\x55\x55"
    bad = bytearray(hatire_frame(3, 1.0, 1.0, 1.0))
    bad[-1] = 0  # broken trailer
    stream = b"xyz" + f1 + bytes(bad) + f2 + f1[:11]
    frames, rest, skipped = parse_hatire(stream)
    assert [f[0] for f in frames] == [1, 2]
    assert frames[0][1:4] == pytest.approx((10.0, -5.0, 1.0))
    assert frames[1][1:3] == pytest.approx((20.0, 5.0))
    assert rest == f1[:11] and skipped >= 3
    frames2, rest2, _ = parse_hatire(rest + f1[11:])
    assert [f[0] for f in frames2] == [1] and rest2 == b""


@pytest.mark.parametrize("spec, kind, kw", [
    ("opentrack://127.0.0.1:4242", "opentrack", {"host": "127.0.0.1", "port": 4242}),
    ("opentrack", "opentrack", {"host": "127.0.0.1", "port": 4242}),
    ("opentrack://0.0.0.0:5000?yaw_sign=-1&model=eq9", "opentrack",
     {"host": "0.0.0.0", "port": 5000, "yaw_sign": -1.0, "model": "eq9"}),
    ("lsl://HeadTracker", "lsl", {"name": "HeadTracker"}),
    ("lsl://?type=HeadPose", "lsl", {"stream_type": "HeadPose"}),
    ("hatire:///dev/ttyUSB0?baud=9600", "hatire", {"port": "/dev/ttyUSB0", "baudrate": 9600}),
])
def test_head_tracker_specs(spec, kind, kw):
    assert parse_head_tracker(spec) == (kind, kw)


@pytest.mark.parametrize("spec, message", [
    ("udp://x", "expected opentrack"),
    ("opentrack://127.0.0.1:4242?yaw_sign=2", "yaw_sign"),
    ("opentrack://127.0.0.1:4242?speed=2", "unknown option"),
    ("lsl://", "stream name"),
    ("lsl://A?type=B", "not both"),
])
def test_head_tracker_bad_specs(spec, message):
    with pytest.raises(InputError, match=message):
        parse_head_tracker(spec)


# -- camera -------------------------------------------------------------------------------

def test_opencv_hue_matches_eq14_hue():
    cv2 = pytest.importorskip("cv2")
    rng = np.random.default_rng(0)
    bgr = rng.integers(0, 256, (50000, 1, 3)).astype(np.uint8)
    hsv = cv2.cvtColor(bgr, cv2.COLOR_BGR2HSV)[:, 0]
    ok = hsv[:, 1] > 0.15 * 255
    ref = hue_deg(bgr[:, 0, ::-1])
    diff = np.abs((ref - 2.0 * hsv[:, 0] + 180.0) % 360.0 - 180.0)  # OpenCV stores hue / 2
    assert diff[ok].max() <= 2.3
    # hand values: pure red 0, yellow 60, green 120, blue 240
    np.testing.assert_allclose(hue_deg([[255, 0, 0], [255, 255, 0], [0, 255, 0], [0, 0, 255]]),
                               [0, 60, 120, 240], atol=1e-9)
    # eq. 14 as printed leaves acos's domain for pure green: (2G) / sqrt(G^2) = 2
    r, g, b = 0.0, 1.0, 0.0
    assert ((g - b) + (g - r)) / math.sqrt((g - b) ** 2 + (g - r) * (b - r)) == 2.0


SKIN = (140, 172, 226)  # BGR, hue about 21 deg


def _frame(patches, size=(240, 320)):
    img = np.empty(size + (3,), np.uint8)
    img[:] = (72, 88, 80)
    for x, y, w, h in patches:
        img[y:y + h, x:x + w] = SKIN
    return img


def test_motion_detector_centroid_and_amount_exact():
    det = MotionDetector(MotionConfig(amount_threshold_per_s=0.01, refractory_s=0.0,
                                      face_interval_s=0.0, face_min_area_px=50))
    fps = 20.0
    face = (150, 10, 24, 30)
    assert det.process(_frame([face, (40, 150, 30, 30)]), 0.0)[0]["type"] == "user_face"
    # the hand moves 20 px right in one frame: the moving skin is the new 20 x 30 strip
    cues = det.process(_frame([face, (60, 150, 30, 30)]), 1 / fps)
    motion = [c for c in cues if c["type"] == "motion"]
    assert len(motion) == 1
    m = motion[0]
    assert m["camera_px"] == pytest.approx([79.5, 164.5], abs=0.01)
    assert m["area_px"] == 600
    assert m["amount"] == pytest.approx(600 / (320 * 240) * fps, rel=1e-3)
    faces = [c for c in cues if c["type"] == "user_face"]
    assert faces[0]["camera_px"] == pytest.approx([161.5, 24.5], abs=0.01)
    # standing still: no motion; a grey moving patch is not skin
    assert not [c for c in det.process(_frame([face, (60, 150, 30, 30)]), 2 / fps)
                if c["type"] == "motion"]
    grey = _frame([face])
    grey[150:180, 200:230] = (128, 128, 128)
    det.process(grey, 3 / fps)
    grey2 = _frame([face])
    grey2[150:180, 220:250] = (128, 128, 128)
    assert not [c for c in det.process(grey2, 4 / fps) if c["type"] == "motion"]


def test_motion_detector_downscales_full_size_frames():
    det = MotionDetector(MotionConfig(amount_threshold_per_s=0.01, refractory_s=0.0))
    a = _frame([(100, 300, 60, 60)], size=(480, 640))
    b = _frame([(140, 300, 60, 60)], size=(480, 640))
    det.process(a, 0.0)
    m = [c for c in det.process(b, 0.05) if c["type"] == "motion"][0]
    assert m["camera_px"] == pytest.approx([180.0, 330.0], abs=2.0)  # in 640 x 480 pixels
    assert m["area_px"] == pytest.approx(40 * 60, rel=0.1)


def _write_video(path, frames, fps):
    cv2 = pytest.importorskip("cv2")
    h, w = frames[0].shape[:2]
    wr = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), fps, (w, h))
    assert wr.isOpened()
    for f in frames:
        wr.write(f)
    wr.release()


def test_video_file_moving_patch(tmp_path):
    fps = 20.0
    face = (150, 10, 24, 30)
    xs = [40] * 10 + [40 + 20 * i for i in range(1, 6)] + [140] * 10
    _write_video(tmp_path / "hand.avi", [_frame([face, (x, 150, 30, 30)]) for x in xs], fps)
    clock = SessionClock(speed=25.0)
    src = open_live_source(camera=str(tmp_path / "hand.avi"), clock=clock, start_s=0.0,
                           motion_config=MotionConfig(refractory_s=0.0))
    try:
        assert _wait_for(src.finished, 10.0)
        cues = src.poll(1e9)
    finally:
        src.close()
    motion = [c for c in cues if c["type"] == "motion"]
    assert len(motion) == 5
    for k, m in enumerate(motion):  # frame 10 + k, the patch's new leading strip
        assert m["t"] == pytest.approx((10 + k) / fps)
        assert m["camera_px"][0] == pytest.approx(40 + 20 * (k + 1) + 19.5, abs=2.0)
        assert m["camera_px"][1] == pytest.approx(164.5, abs=2.0)
        assert m["amount"] == pytest.approx(600 / (320 * 240) * fps, rel=0.25)
    faces = [c for c in cues if c["type"] == "user_face"]
    assert faces and all(f["camera_px"] == pytest.approx([161.5, 24.5], abs=1.5) for f in faces)
    assert src.faults == [f"camera {tmp_path / 'hand.avi'}: end of file after 25 frames"]


# -- audio --------------------------------------------------------------------------------

def test_block_dbfs():
    assert block_dbfs(np.ones(160)) == pytest.approx(0.0)
    t = np.arange(1600) / 16000
    assert block_dbfs(np.sin(2 * np.pi * 1000 * t)) == pytest.approx(-3.0103, abs=0.01)
    assert block_dbfs(np.zeros(160)) == -120.0
    assert block_dbfs(0.01 * np.ones(160)) == pytest.approx(-40.0)


BURSTS = ((0.5, 0.9), (1.5, 2.05), (2.4, 2.6))


def _burst_wav(path, seed=0):
    import soundfile as sf
    rng = np.random.default_rng(seed)
    n = 16000 * 3
    x = rng.standard_normal(n) * 10 ** (-60 / 20)
    t = np.arange(n) / 16000
    for a, b in BURSTS:
        on = (t >= a) & (t < b)
        x[on] += 0.2 * np.sin(2 * np.pi * 440 * t[on])
    sf.write(str(path), x.astype(np.float32), 16000, subtype="PCM_16")


def test_level_detector_onsets_at_burst_times(tmp_path):
    _burst_wav(tmp_path / "bursts.wav")
    from gazeshare.sensors import load_wav_mono
    x = load_wav_mono(tmp_path / "bursts.wav")
    det = LevelDetector(LevelConfig())
    events = []
    for i in range(len(x) // 160):
        cue = det.process(x[i * 160:(i + 1) * 160], (i + 1) * 0.01)
        if "event" in cue:
            events.append((cue["event"], cue["t"], cue))
    onsets = [t for e, t, _ in events if e == "onset"]
    offsets = [c["quiet_since_t"] for e, _, c in events if e == "offset"]
    assert len(onsets) == 3 and len(offsets) == 3
    for (a, b), on, off in zip(BURSTS, onsets, offsets):
        assert a < on <= a + 0.01 + 1e-9  # the first block that holds the burst
        assert off == pytest.approx(b, abs=0.011)
    assert det.floor_dbfs == pytest.approx(-60.0, abs=2.0)
    assert events[0][2]["threshold_dbfs"] == pytest.approx(det.floor_dbfs + 12, abs=2.0)


def test_wav_replay_through_live_source(tmp_path):
    _burst_wav(tmp_path / "bursts.wav")
    clock = SessionClock(speed=30.0)
    src = open_live_source(mic=str(tmp_path / "bursts.wav"), asr=False, clock=clock, start_s=0.0)
    got = []
    try:
        assert _wait_for(src.finished, 10.0)
        got = src.poll(1e9)
    finally:
        src.close()
    levels = [c for c in got if c["type"] == "speech_level"]
    assert len(levels) == 300
    onsets = [c["t"] for c in levels if c.get("event") == "onset"]
    assert onsets == pytest.approx([0.51, 1.51, 2.41], abs=1e-6)
    assert any("end of file" in f for f in src.faults)


def test_vad_option_runs(tmp_path):
    from gazeshare.sensors import load_wav_mono
    from importlib import resources
    with resources.as_file(resources.files("gazeshare.sensors").joinpath(
            "assets", "excuse_me.wav")) as p:
        speech = load_wav_mono(p)
    x = np.concatenate([np.zeros(8000, np.float32) + 1e-4, speech])
    det = LevelDetector(LevelConfig(vad=2))
    onsets = [det.process(x[i:i + 160], i / 16000).get("event")
              for i in range(0, len(x) - 159, 160)]
    assert onsets.count("onset") >= 1


def test_no_audio_device_is_one_fault_line():
    sd = pytest.importorskip("sounddevice")
    try:
        has_input = any(d["max_input_channels"] > 0 for d in sd.query_devices())
    except Exception:
        has_input = False
    if has_input:
        pytest.skip("this machine has an audio input")
    src = open_live_source(mic="default")
    src.close()
    assert len(src.faults) == 1 and src.faults[0].startswith("mic default: no audio input")
    with pytest.raises(InputError, match="no audio input"):
        open_live_source(mic="default", strict=True)


# -- faults and the poll contract ---------------------------------------------------------------

def test_faults_leave_the_other_sensors_running(tmp_path):
    fps = 20.0
    _write_video(tmp_path / "short.avi", [_frame([(150, 10, 24, 30)])] * 4, fps)  # 0.2 s
    _burst_wav(tmp_path / "bursts.wav")
    clock = SessionClock(speed=10.0)
    # port 0: the receiver binds a free port itself (no probe-and-reuse race under xdist)
    src = open_live_source(head_tracker="opentrack://127.0.0.1:0?silence_s=0.5",
                           camera=str(tmp_path / "short.avi"), mic=str(tmp_path / "bursts.wav"),
                           asr=False, clock=clock, start_s=0.0)
    bad_cam = open_live_source(camera=99, clock=clock)  # no such camera: a fault, not a crash
    try:
        assert _wait_for(lambda: src.workers[2].finished.is_set(), 10.0)
        cues = src.poll(1e9)
    finally:
        src.close()
        bad_cam.close()
    cam_eof = [f for f in src.faults if "camera" in f]
    silence = [f for f in src.faults if "no head pose" in f]
    assert len(cam_eof) == 1 and len(silence) == 1
    last_face = max(c["t"] for c in cues if c["type"] == "user_face")
    levels = [c for c in cues if c["type"] == "speech_level"]
    assert last_face < 0.25 and len(levels) == 300 and levels[-1]["t"] == pytest.approx(3.0)
    assert bad_cam.faults and "camera 99" in bad_cam.faults[0]
    with pytest.raises(InputError, match="no such video file"):
        open_live_source(camera=str(tmp_path / "missing.avi"))
    with pytest.raises(InputError, match="no such sound file"):
        open_live_source(mic=str(tmp_path / "missing.wav"))


def test_poll_window_contract_and_recording(tmp_path):
    log = tmp_path / "cues.jsonl"
    src = LiveSource(clock=SessionClock(), record_cues=log)
    q = src.queue
    q.put({"t": 0.5, "type": "speech_level", "dbfs": -30.0})
    q.put({"t": 0.2, "type": "speech_level", "dbfs": -31.0})
    q.put({"t": 1.5, "type": "speech_level", "dbfs": -32.0})  # in the future of the poll
    first = src.poll(1.0)
    assert [c["t"] for c in first] == [0.2, 0.5]
    q.put({"t": 0.9, "type": "motion", "camera_px": [1, 2], "amount": 0.1})  # arrived late
    second = src.poll(2.0)
    assert [c["type"] for c in second] == ["motion", "speech_level"]
    assert second[0]["sensor_t"] == 0.9 and 1.0 < second[0]["t"] < 1.0 + 1e-9
    assert second[1]["t"] == 1.5
    assert not log.exists()  # written atomically at close
    src.close()
    lines = [json.loads(line) for line in log.read_text().splitlines()]
    assert lines == first + second
    ts = [c["t"] for c in lines]
    assert ts == sorted(ts)


def test_hatire_serial_over_pyserial_loopback():
    pytest.importorskip("serial")
    from gazeshare.sensors import HatireSerial
    clock, q, faults = SessionClock(), CueQueue(), Faults()
    sensor = HatireSerial(clock, q, faults, port="loop://", geometry=GEO, max_rate_hz=0)
    sensor._serial.write(b"\x00\x01" + hatire_frame(7, 0.0, 0.0, 0.0)
                         + hatire_frame(8, -math.degrees(math.atan(0.5)), 0.0, 0.0))
    sensor.start()
    try:
        assert _wait_for(lambda: sensor.poses >= 2)
    finally:
        sensor.close()
    cues = q.drain()
    assert [c["screen_px"] for c in cues] == [pytest.approx([1000.0, 750.0]),
                                              pytest.approx([2000.0, 750.0])]
    assert sensor.malformed == 1  # the two stray bytes before the first header


def test_gazeshare_run_with_live_inputs(tmp_path, capsys):
    from gazeshare.cli.main import main
    _burst_wav(tmp_path / "bursts.wav")
    log = tmp_path / "live.jsonl"
    rc = main(["run", "--mic", str(tmp_path / "bursts.wav"), "--seconds", "0.7",
               "--record-cues", str(log), "--trace", str(tmp_path / "trace.csv")])
    assert rc == 0
    cues = [json.loads(line) for line in log.read_text().splitlines()]
    onsets = [c for c in cues if c.get("event") == "onset"]
    assert len(onsets) == 1 and 0.5 < onsets[0]["t"] < 0.7  # burst 1 at 0.5 s of the file
    assert main(["run", "--head-tracker", "tcp://x"]) == 1
    assert "expected opentrack" in capsys.readouterr().err


def test_bad_sound_file_is_input_error_and_leaves_no_log(tmp_path):
    bad = tmp_path / "noise.wav"
    bad.write_bytes(b"RIFF not really a wav")
    log = tmp_path / "cues.jsonl"
    with pytest.raises(InputError, match="noise.wav: not a readable sound file"):
        open_live_source(mic=str(bad), record_cues=log)
    assert not log.exists() and not list(tmp_path.glob(".cues.jsonl*"))
