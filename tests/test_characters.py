"""N characters out: the trace's character column, one BVH file per character, and one VMC
stream per character with the Hips bone receivers expect."""

import csv
import math
import socket
import threading
from pathlib import Path

import numpy as np
import pytest

from gazeshare.cli.main import main
from gazeshare.runtime import VMC_BONES, TRACE_COLUMNS

LOG = Path(__file__).parent / "data" / "runtime" / "weapon_shop_cues.jsonl"
N = 3


def _udp_socket():
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    # --no-realtime sends 6 s of bundles in well under a second: a receive buffer of the
    # default size (about 200 kB) overflows before the draining thread gets the GIL
    s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 8 << 20)
    return s


def _receivers(n):
    socks = []
    for _ in range(64):  # n consecutive free UDP ports on loopback
        first = _udp_socket()
        first.bind(("127.0.0.1", 0))
        port = first.getsockname()[1]
        socks = [first]
        try:
            for i in range(1, n):
                s = _udp_socket()
                s.bind(("127.0.0.1", port + i))
                socks.append(s)
            return port, socks
        except OSError:
            for s in socks:
                s.close()
    pytest.skip("no consecutive free UDP ports")


def _drain(sock, into, stop):
    sock.settimeout(0.05)
    while not stop.is_set():
        try:
            into.append(sock.recv(65536))
        except socket.timeout:
            continue
        except OSError:
            return


@pytest.fixture(scope="module")
def outputs(tmp_path_factory):
    out = tmp_path_factory.mktemp("chars")
    port, socks = _receivers(N)
    got = [[] for _ in socks]
    stop = threading.Event()
    threads = [threading.Thread(target=_drain, args=(s, g, stop), daemon=True)
               for s, g in zip(socks, got)]
    for t in threads:
        t.start()
    try:
        rc = main(["run", "--cues", str(LOG), "--characters", str(N), "--seconds", "6",
                   "--trace", str(out / "trace.csv"), "--bvh", str(out / "motion.bvh"),
                   "--vmc", f"127.0.0.1:{port}", "--seed", "2", "--no-realtime"])
        assert rc == 0
        import time
        time.sleep(0.3)
    finally:
        stop.set()
        for t in threads:
            t.join(2)
        for s in socks:
            s.close()
    with open(out / "trace.csv", newline="") as fh:
        rows = list(csv.DictReader(fh))
    return out, rows, got


def test_trace_has_a_character_column_and_a_row_per_character_per_tick(outputs):
    out, rows, _ = outputs
    header = (out / "trace.csv").read_text().splitlines()[0].split(",")
    assert header == ["character", *TRACE_COLUMNS]
    ticks = 6 * 60
    assert len(rows) == ticks * N
    assert [int(r["character"]) for r in rows[:2 * N]] == list(range(N)) * 2
    # within a tick the shared state is the same, the characters' own processes differ
    for k in range(0, ticks, 30):
        tick = rows[k * N:(k + 1) * N]
        assert len({r["t"] for r in tick}) == 1 and len({r["conversation_state"] for r in tick}) == 1
    by = {i: [r for r in rows if int(r["character"]) == i] for i in range(N)}
    states = {i: "".join(r["attention_state"][0] for r in by[i]) for i in range(N)}
    assert len(set(states.values())) > 1, "all characters identical"


def _bvh_frames(path):
    text = Path(path).read_text()
    motion = text.split("MOTION", 1)[1].splitlines()
    return np.array([[float(v) for v in line.split()] for line in motion[3:] if line.strip()])


def test_one_bvh_file_per_character_with_its_own_motion(outputs):
    out, rows, _ = outputs
    assert not (out / "motion.bvh").exists()
    for i in range(N):
        frames = _bvh_frames(out / f"motion_{i}.bvh")
        mine = [r for r in rows if int(r["character"]) == i]
        assert len(frames) == len(mine)
        # Hips: position (3) then Yrotation = the whole-body yaw; Head's yaw is 60 % of head
        root = np.array([float(r["root_yaw_deg"]) for r in mine])
        np.testing.assert_allclose(frames[:, 3], root, atol=1e-4)
        head = np.array([float(r["head_yaw_deg"]) for r in mine])
        np.testing.assert_allclose(frames[:, 3 + 3 * 4], 0.6 * head, atol=2e-4)


def _vmc_bundles(datagrams):
    """Per received bundle: {address or (address, bone): args}."""
    from pythonosc.osc_bundle import OscBundle

    out = []
    for dgram in datagrams:
        msgs = {}
        for item in OscBundle(dgram):
            args = list(item.params)
            key = (item.address, args[0]) if item.address == "/VMC/Ext/Bone/Pos" else item.address
            msgs[key] = args
        out.append(msgs)
    return out


def _yaw_of_unity_quat(q):
    qx, qy, qz, qw = q
    return -math.degrees(2 * math.atan2(qy, qw))  # a left yaw is -y in Unity


def test_vmc_one_stream_per_character_with_root_and_hips(outputs):
    _, rows, got = outputs
    for i in range(N):
        bundles = _vmc_bundles(got[i])
        assert len(bundles) > 300, f"character {i}: {len(bundles)} bundles"
        by_t = {round(float(r["t"]), 4): r for r in rows if int(r["character"]) == i}
        for b in bundles[::20]:
            assert b["/VMC/Ext/Root/Pos"][0] == "root"
            assert {bone for key in b if isinstance(key, tuple) for bone in key[1:]} == \
                set(VMC_BONES)
            hips = b[("/VMC/Ext/Bone/Pos", "Hips")]
            assert hips[2] > 0.5 and hips[1] == 0.0 and hips[3] == 0.0  # the hips' height
            row = by_t[round(b["/VMC/Ext/T"][0], 4)]
            # Hips turns with the whole body; Head carries 60 % of the head's yaw
            assert _yaw_of_unity_quat(hips[4:]) == pytest.approx(
                float(row["root_yaw_deg"]), abs=1e-3)
            head = b[("/VMC/Ext/Bone/Pos", "Head")]
            pitch = float(row["head_pitch_deg"])
            if abs(pitch) < 1e-3:  # yaw alone: the quaternion's angle is the yaw
                assert _yaw_of_unity_quat(head[4:]) == pytest.approx(
                    0.6 * float(row["head_yaw_deg"]), abs=2e-3)
    # the streams are the characters' own: their head yaws differ
    heads = [[_yaw_of_unity_quat(b[("/VMC/Ext/Bone/Pos", "Head")][4:])
              for b in _vmc_bundles(g)[:300]] for g in got]
    assert len({tuple(np.round(h, 3)) for h in heads}) > 1


def test_root_turn_reaches_the_hips_bone():
    """A target beyond the last yaw breakpoint turns the whole body: Hips carries it."""
    from gazeshare.runtime import Controller, CueParser, VmcSink, default_scene

    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind(("127.0.0.1", 0))
    sock.settimeout(2.0)
    scene = default_scene()
    ctl = Controller(scene=scene, seed=0)
    # a sudden motion behind the character, to its left: 169 deg
    cue = CueParser(scene).parse({"t": 0.1, "type": "motion", "scene_m": [0.3, 0.0, -1.5],
                                  "amount": 0.3})
    sink = VmcSink("127.0.0.1", sock.getsockname()[1], scene=scene)
    try:
        for k in range(60):
            ctl.tick([cue] if k == 6 else [])
        sink.write(ctl)
        bundle = _vmc_bundles([sock.recv(65536)])[0]
    finally:
        sink.close()
        sock.close()
    root = float(ctl.pose[0, 6])
    assert abs(root) > 10.0
    hips = bundle[("/VMC/Ext/Bone/Pos", "Hips")]
    assert _yaw_of_unity_quat(hips[4:]) == pytest.approx(root, abs=1e-3)
