"""Live runs over file inputs: they end on their own, run faster than real time with the same
result, and the recogniser's result for a shipped line comes out (`gazeshare run`)."""

import csv
import json
import math
from importlib import resources

import numpy as np
import pytest

from gazeshare.cli.main import main
from gazeshare.errors import InputError
from gazeshare.runtime import default_scene
from gazeshare.sensors import (
    LevelConfig,
    LevelDetector,
    SessionClock,
    load_wav_mono,
    open_live_source,
    parse_head_tracker,
    recording_floor_dbfs,
)
from gazeshare.sensors._shop import head_angles_deg

from test_sensors import _frame, _wait_for, _write_video

SCENE = default_scene()


def _excuse_me():
    return resources.as_file(resources.files("gazeshare.sensors").joinpath(
        "assets", "excuse_me.wav"))


def _head_csv(path, seconds=3.0, rate=60.0):
    """Looking at the spear from 0.5 s on (joint attention after 2 s of dwell)."""
    spear = head_angles_deg(SCENE.points_of_interest["spear"].position_m, SCENE)
    with open(path, "w", newline="") as fh:
        wr = csv.writer(fh)
        wr.writerow(["time_s", "yaw_deg", "pitch_deg"])
        for t in np.arange(0.0, seconds, 1.0 / rate):
            y, p = spear if t >= 0.5 else (0.0, -20.0)
            wr.writerow([f"{t:.4f}", f"{y:.3f}", f"{p:.3f}"])


def test_head_track_file_spec_and_errors(tmp_path):
    _head_csv(tmp_path / "head.csv", seconds=0.1)
    path = str(tmp_path / "head.csv")
    assert parse_head_tracker(path) == ("file", {"path": path})
    assert parse_head_tracker(f"file://{path}?yaw_sign=-1&model=eq9") == \
        ("file", {"path": path, "yaw_sign": -1.0, "model": "eq9"})
    with pytest.raises(InputError, match="no such head-track file"):
        parse_head_tracker(str(tmp_path / "missing.csv"))
    (tmp_path / "bad.csv").write_text("time_s,yaw_deg,pitch_deg\n0,1,x\n")
    with pytest.raises(InputError, match="bad.csv: line 2"):
        open_live_source(head_tracker=str(tmp_path / "bad.csv"))


def _wav(path, *, rate=16000, byte_rate=None, align=2, bits=16, data_bytes=None, riff=None,
         magic=b"RIFF", second_data=False, n=1600):
    """A mono 16-bit PCM WAV of ``n`` samples whose header fields may be set to lie."""
    import struct

    pcm = (np.sin(np.arange(n) / 5) * 8000).astype("<i2").tobytes()
    fmt = struct.pack("<HHIIHH", 1, 1, rate, rate * 2 if byte_rate is None else byte_rate,
                      align, bits)
    body = b"WAVE" + b"fmt " + struct.pack("<I", 16) + fmt + b"data" + struct.pack(
        "<I", len(pcm) if data_bytes is None else data_bytes) + pcm
    if second_data:
        body += b"data" + struct.pack("<I", len(pcm)) + pcm
    path.write_bytes(magic + struct.pack("<I", len(body) if riff is None else riff) + body)
    return path


@pytest.mark.parametrize("fields,message", [
    (dict(data_bytes=16000), "the data chunk declares 16000 bytes of audio but 3200 follow"),
    (dict(riff=0x7FFFFFFF), "the RIFF header declares 2147483655 bytes but the file has"),
    (dict(byte_rate=1), "the format chunk contradicts itself"),
    (dict(align=0), "the format chunk contradicts itself"),
    (dict(bits=7), "7 bits per sample is not a PCM or float sample size"),
    (dict(rate=0, byte_rate=0), "sample rate 0 Hz is not a recording's"),
    (dict(second_data=True), "a second data chunk"),
    (dict(magic=b"RF64"), "an RF64 file without its ds64 chunk"),
])
def test_a_wav_header_that_lies_is_refused(tmp_path, fields, message):
    path = _wav(tmp_path / "lie.wav", **fields)
    with pytest.raises(InputError, match=message) as info:
        load_wav_mono(path)
    assert str(path) in str(info.value) and "\n" not in str(info.value)


def test_a_streamed_wav_and_an_odd_rate_read(tmp_path):
    """A writer that streams leaves the sizes unknown (0xFFFFFFFF): the audio runs to the end
    of the file. A rate with no small ratio to 16 kHz resamples with a bounded filter."""
    x = load_wav_mono(_wav(tmp_path / "stream.wav", data_bytes=0xFFFFFFFF, riff=0xFFFFFFFF))
    assert len(x) == 1600
    y = load_wav_mono(_wav(tmp_path / "odd.wav", rate=383987, n=38399))
    assert abs(len(y) - 1600) <= 2


def test_speech_at_the_start_of_a_file_is_an_onset():
    """The shipped line starts in its first 10 ms block: a replay knows the file's floor up
    front (a microphone calibrates on its first blocks), so the first block is the onset."""
    with _excuse_me() as p:
        x = load_wav_mono(p)
    floor = recording_floor_dbfs(x)
    assert floor == LevelConfig().floor_min_dbfs  # trimmed speech: the floor is the minimum
    det = LevelDetector(floor_dbfs=floor)
    first = det.process(x[:160], 0.01)
    assert first.get("event") == "onset"
    # calibrating instead (no floor given), the same block cannot be judged: no onset on it
    assert LevelDetector().process(x[:160], 0.01).get("event") is None
    # end of input inside the utterance closes it
    for i in range(1, len(x) // 160):
        det.process(x[i * 160:(i + 1) * 160], 0.01 * (i + 1))
    assert det.active
    end = det.finish(1.03)
    assert end["event"] == "offset" and end["end_of_input"] and not det.active
    assert det.finish(1.04) is None


def test_run_on_a_wav_ends_on_its_own_with_the_recognised_line(tmp_path, capsys):
    log, trace = tmp_path / "cues.jsonl", tmp_path / "t.csv"
    with _excuse_me() as p:
        rc = main(["run", "--mic", str(p), "--trace", str(trace), "--record-cues", str(log),
                   "--speed", "4"])
    assert rc == 0
    cues = [json.loads(line) for line in log.read_text().splitlines()]
    asr = [c for c in cues if c["type"] == "asr"]
    assert [c["line"] for c in asr] == ["excuse me"]
    onset = [c for c in cues if c.get("event") == "onset"]
    assert len(onset) == 1 and onset[0]["t"] == pytest.approx(0.01, abs=1e-9)
    rows = list(csv.DictReader(trace.open()))
    states = {r["conversation_state"] for r in rows}
    assert "listening" in states and "speaking_start" in states  # heard, then answered
    # it ended by itself: 2 s after the scripted reply ("Welcome!") was over
    rule = next(r for r in SCENE.dialogue.rules if "excuse me" in r.match)
    reply_end = asr[0]["t"] + SCENE.dialogue.reply_delay_s + rule.duration_s
    last_t = float(rows[-1]["t"])
    assert reply_end + 2.0 - 0.05 < last_t < reply_end + 2.0 + 0.05
    assert "end of file" in capsys.readouterr().err


def test_file_inputs_faster_than_real_time_give_the_same_trace(tmp_path):
    """Camera and head-track files at 8x: the ticks wait for the replays (never outrun
    them), so two runs give byte-identical traces and cue logs, and the run ends itself."""
    fps = 20.0
    face = (150, 10, 24, 30)
    xs = [40] * 30 + [40 + 20 * i for i in range(1, 6)] + [140] * 25
    _write_video(tmp_path / "hand.avi", [_frame([face, (x, 150, 30, 30)]) for x in xs], fps)
    _head_csv(tmp_path / "head.csv", seconds=3.0)
    outs = []
    for k in range(2):
        trace, log = tmp_path / f"t{k}.csv", tmp_path / f"c{k}.jsonl"
        assert main(["run", "--camera", str(tmp_path / "hand.avi"), "--head-tracker",
                     str(tmp_path / "head.csv"), "--speed", "8", "--trace", str(trace),
                     "--record-cues", str(log), "--timeline", str(tmp_path / "tl.png")]) == 0
        outs.append((trace.read_text(), log.read_text()))
    assert outs[0] == outs[1]
    cues = [json.loads(line) for line in outs[0][1].splitlines()]
    assert not any("sensor_t" in c for c in cues)  # nothing arrived late
    # every pose of the 60 Hz track (stamps rounded to 0.1 ms in the file) passes rate=60
    assert sum(c["type"] == "user_gaze" for c in cues) == 180
    types = {c["type"] for c in cues}
    assert {"user_gaze", "motion", "user_face"} <= types
    rows = list(csv.DictReader(outs[0][0].splitlines()))
    assert 3.0 + 2.0 - 0.05 < float(rows[-1]["t"]) < 3.0 + 2.0 + 0.1  # last file + tail
    kinds = {r["target_kind"] for r in rows}
    assert "motion" in kinds and "joint" in kinds  # the hand; then the spear, dwelt on


def test_speed_is_for_files_only(tmp_path, capsys):
    assert main(["run", "--speed", "2", "--seconds", "1"]) == 1
    assert "--speed" in capsys.readouterr().err
    assert main(["run", "--mic", "default", "--speed", "2", "--seconds", "1"]) == 1
    assert "every live input to be a file" in capsys.readouterr().err


def test_recogniser_thread_finishes_after_the_file(tmp_path):
    with _excuse_me() as p:
        src = open_live_source(mic=str(p), clock=SessionClock(speed=8.0), start_s=0.0)
        try:
            assert _wait_for(src.finished, 10.0)
            got = src.poll(math.inf)
        finally:
            src.close()
        assert [w.name for w in src.workers] == ["asr", f"mic {p}"]
    assert [c["text"] for c in got if c["type"] == "asr"] == ["excuse me"]
