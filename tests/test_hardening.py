"""Every reader as strict as the parameter-file loader: one line and exit 1, or skip and count."""

import json
import os
import tempfile
import wave
from pathlib import Path

import numpy as np
import pytest

from gazeshare.cli.main import main
from gazeshare.errors import InputError
from gazeshare.runtime import CueParser, default_scene

ROOT = Path(__file__).parents[1]
SCENE_FILE = ROOT / "runtime" / "weapon_shop_scene.json"


def _run(capsys, *argv):
    argv = list(argv)
    if argv[0] == "run" and "--trace" not in argv:  # a run needs an output
        argv += ["--trace", os.path.join(tempfile.mkdtemp(), "trace.csv")]
    rc = main(argv)
    out, err = capsys.readouterr()
    assert "Traceback" not in err
    return rc, out, err


def _one_error_line(err, name):
    lines = [ln for ln in err.splitlines() if ": error: " in ln]
    assert len(lines) == 1 and str(name).replace("\n", "\\n") in lines[0], err
    return lines[0]


# -- the JSON readers ----------------------------------------------------------------------

@pytest.mark.parametrize("edit, needle", [
    (lambda t: "\ufeff" + t, None),  # a BOM: accepted, as for parameter files
    (lambda t: t.replace('"name"', '"name": "x", "name"', 1), "name: duplicate key"),
    (lambda t: "[" * 100_000, "nested too deeply"),
    (lambda t: t.replace('"schema_version": 1', '"schema_version": true'), "schema_version"),
    (lambda t: t.replace('"schema_version": 1', '"schema_version": ' + "9" * 5000),
     "an integer too large"),
])
def test_scene_file(tmp_path, capsys, edit, needle):
    path = tmp_path / "scene.json"
    path.write_text(edit(SCENE_FILE.read_text("utf-8")), encoding="utf-8")
    rc, out, err = _run(capsys, "run", "--scene", str(path), "--seconds", "0.1")
    if needle is None:
        assert rc == 0, err
    else:
        assert rc == 1 and needle in _one_error_line(err, path)


def test_skeleton_map_fields_checked(tmp_path):
    from gazeshare.importers._bvh import load_skeleton_map

    path = tmp_path / "map.json"
    for doc, needle in (({"pelvis": "Hips", "chest": "Chest", "head": "Head", "axes": 5},
                         "axes: must be an object, got 5"),
                        ({"pelvis": "Hips", "chest": "Chest", "head": 3}, "head: must be a string"),
                        ({"pelvis": "Hips", "chest": "Chest", "head": "Head",
                          "axes": {"head": {"up": "+w"}}}, "axes.head.up: axis must be one of")):
        path.write_text(json.dumps(doc))
        with pytest.raises(InputError, match=needle):
            load_skeleton_map(path)


@pytest.mark.parametrize("text, needle", [
    ('{"gaze_timestamp_ns_at_bvh_frame0": 1, "bvh": {"rate_hz": true}}', "bvh.rate_hz: must be a"),
    ('{"gaze_timestamp_ns_at_bvh_frame0": Infinity}', "must be an integer, got Infinity"),
    ('{"gaze_timestamp_ns_at_bvh_frame0": 1, "gaze_timestamp_ns_at_bvh_frame0": 2}',
     "duplicate key"),
])
def test_clocks_fields_checked(tmp_path, text, needle):
    from gazeshare.importers._read import load_clocks

    path = tmp_path / "clocks.json"
    path.write_text(text)
    with pytest.raises(InputError, match=needle):
        load_clocks(path)


# -- the shell -----------------------------------------------------------------------------

def test_special_files_and_odd_names_are_one_line(tmp_path, capsys):
    loop = tmp_path / "loop.json"
    loop.symlink_to(loop)
    fifo = tmp_path / "fifo.json"
    os.mkfifo(fifo)
    zero = tmp_path / "zero.json"
    zero.symlink_to("/dev/zero")
    odd = tmp_path / "two\nlines.json"
    odd.write_text("{")
    for path in (loop, fifo, zero, odd):
        for flag in ("--params", "--scene", "--cues"):
            rc, _, err = _run(capsys, "run", flag, str(path), "--seconds", "0.1")
            assert len(err.strip().splitlines()) == 1, err
            if path is odd and flag == "--cues":  # its only line is bad: not a cue log
                assert rc == 1 and "two\\nlines.json: no valid cue in it" in err, err
            else:
                assert rc == 1
                _one_error_line(err, path)


# -- cue logs --------------------------------------------------------------------------------

def test_bad_cue_lines_are_skipped_and_counted():
    p = CueParser(default_scene())
    lines = ['{"t": 0.0, "type": "asr", "text": "a"}',
             '{"t": [' + "[" * 100_000 + "]}",            # deep nesting
             '{"t": 1e300, "type": "asr", "text": "far"}',  # a time jump
             '{"t": 0.5, "type": "asr", "text": "b", "text": "c"}',  # duplicate key
             '{"t": 0.6, "type": "speech_level", "dbfs": -Infinity}',  # digital silence
             b'{"t": 0.7, "type": "asr", "text": "\xff"}',  # not UTF-8
             '{"t": 1.0, "type": "asr", "text": "d"}']
    good = [p.parse_line(line, i) for i, line in enumerate(lines, 1)]
    assert [c is not None for c in good] == [True, False, False, False, True, False, True]
    assert p.bad["malformed_json"] == 3 and p.bad["time_jump"] == 1


def test_cue_log_drops_after_seconds_are_counted(tmp_path, capsys):
    log = tmp_path / "cues.jsonl"
    lines = [json.dumps({"t": 0.1 * i, "type": "asr", "text": "hi"}) for i in range(50)]
    lines.insert(3, "[" * 50_000)
    lines.insert(5, "x" * 100_000)  # longer than a cue line may be
    log.write_text("\n".join(lines) + "\n")
    rc, out, err = _run(capsys, "run", "--cues", str(log), "--seconds", "2")
    assert rc == 0, err
    assert "bad cues skipped: 2 (malformed_json 2)" in out
    assert "dropped: cues after the end 30" in out  # cues at 2.0 .. 4.9 s


# -- head track and sound files ----------------------------------------------------------

@pytest.mark.parametrize("body, needle", [
    (b"time_s,yaw_deg,pitch_deg\n0,1,2\nnan,1,2\n", "line 3: time_s: 'nan' is not a number"),
    (b"time_s,yaw_deg,pitch_deg\n0,1,2\n1e300,1,2\n", "line 3: time_s: must be in [0, 3600]"),
    (b"time_s,yaw_deg,pitch_deg\n0,1,2\n61,1,2\n", "line 3: time_s jumps 61 s"),
    (b"time_s,yaw_deg,pitch_deg\n0,1,2\n1,1_0,2\n", "line 3: yaw_deg: '1_0' is not a number"),
    (b"time_s,yaw_deg,yaw_deg\n0,1,2\n", "column 'yaw_deg' appears more than once"),
    (b"time_s,yaw_deg,pitch_deg\n0,1,\xff\n", "not UTF-8"),
    (b"time_s,yaw_deg,pitch_deg\n", "no poses"),
    (b"time_s,yaw_deg,pitch_deg\n0,1,\"2\n", "not a valid CSV row"),
])
def test_head_track_csv_refused(tmp_path, capsys, body, needle):
    path = tmp_path / "head.csv"
    path.write_bytes(body)
    rc, _, err = _run(capsys, "run", "--head-tracker", str(path), "--seconds", "0.2")
    assert rc == 1 and needle in _one_error_line(err, path)


def _wav(path, rate, samples):
    with wave.open(str(path), "wb") as w:
        w.setnchannels(1)
        w.setsampwidth(2)
        w.setframerate(rate)
        w.writeframes(np.asarray(samples, dtype="<i2").tobytes())


@pytest.mark.parametrize("make, needle", [
    (lambda p: p.write_bytes(b""), "not a readable sound file"),
    (lambda p: _wav(p, 16000, []), "holds no audio"),
    (lambda p: _wav(p, 1, np.zeros(100)), "sample rate 1 Hz"),
])
def test_bad_sound_files_exit_1(tmp_path, capsys, make, needle):
    path = tmp_path / "mic.wav"
    make(path)
    rc, _, err = _run(capsys, "run", "--mic", str(path), "--seconds", "0.2")
    assert rc == 1 and needle in _one_error_line(err, path)


def test_bad_udp_datagrams_are_counted_in_the_summary(tmp_path, capsys):
    """Real OpenTrack datagrams on loopback: the malformed ones appear in the summary."""
    import socket
    import threading

    from gazeshare.sensors import opentrack_datagram

    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as probe:
        probe.bind(("127.0.0.1", 0))
        port = probe.getsockname()[1]
    stop = threading.Event()

    def send():
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
            while not stop.is_set():
                s.sendto(opentrack_datagram(0, 0, 0, 5.0, 1.0, 0), ("127.0.0.1", port))
                s.sendto(b"\x00" * 13, ("127.0.0.1", port))  # not 48 bytes
                stop.wait(0.02)

    sender = threading.Thread(target=send, daemon=True)
    sender.start()
    try:
        rc, out, err = _run(capsys, "run", "--head-tracker", f"opentrack://127.0.0.1:{port}",
                            "--seconds", "1.0")
    finally:
        stop.set()
        sender.join()
    assert rc == 0, err
    dropped = out.rsplit("dropped: ", 1)[1]
    assert "datagrams" in dropped and "malformed datagrams" in err
    n = int(dropped.split("datagrams ", 1)[1].split(",")[0].split()[0])
    assert n >= 5
