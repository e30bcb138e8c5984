"""``gazeshare run`` end to end (in-process through cli.main, and one real subprocess)."""

import csv
import json
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from gazeshare.cli.main import main

DATA = Path(__file__).parent / "data" / "runtime"
LOG = DATA / "weapon_shop_cues.jsonl"


def test_run_replay_end_to_end(tmp_path, capsys):
    trace, bvh, png = tmp_path / "t.csv", tmp_path / "m.bvh", tmp_path / "tl.png"
    rc = main(["run", "--cues", str(LOG), "--trace", str(trace), "--bvh", str(bvh),
               "--timeline", str(png), "--seed", "3"])
    out = capsys.readouterr()
    assert rc == 0, out.err
    line = out.out.strip()
    assert line.startswith("gazeshare run: ") and "\n" not in line
    # replays to 2 s after the last cue (18.9 s) at 60 Hz
    assert "1254 ticks (20.90 s at 60 Hz, 1 character)" in line
    assert "user_gaze 255" in line and "asr 2" in line and "bad cues skipped: 0" in line
    with open(trace, newline="") as fh:
        rows = list(csv.reader(fh))
    assert len(rows) == 1255 and rows[0][0] == "t" and rows[0][-1] == "lid_closed"
    assert bvh.read_text().count("\n") > 1254 and png.stat().st_size > 10_000


def test_run_counts_bad_cues_and_no_reactive(tmp_path, capsys):
    log = tmp_path / "bad.jsonl"
    good = LOG.read_text().splitlines()[:200]
    lines = good[:50] + ["{oops", '{"t": 0.0, "type": "asr", "text": "x"}',
                         '{"t": 3, "type": "teleport"}', '{"t": 3.1, "type": "motion", '
                         '"scene_m": [NaN, 0, 1], "amount": 1}'] + good[50:]
    log.write_text("\n".join(lines) + "\n")
    trace = tmp_path / "t.csv"
    rc = main(["run", "--cues", str(log), "--trace", str(trace), "--no-reactive",
               "--seconds", "4", "--rate", "30"])
    out = capsys.readouterr()
    assert rc == 0
    assert "120 ticks (4.00 s at 30 Hz" in out.out
    assert ("bad cues skipped: 4 (malformed_json 1, bad_value 1, unknown_type 1, "
            "time_backwards 1)") in out.out
    assert out.err.count("warning:") == 4
    with open(trace, newline="") as fh:
        rows = list(csv.DictReader(fh))
    # without the reflexive layer the user's voice never makes the character listen or turn;
    # only the recognised "Excuse me" (asr at 2.3 s) gets the reply "Welcome!" at 2.7 s
    states = [r["conversation_state"] for r in rows]
    assert "listening" not in states and "1.0000" not in {r["R"] for r in rows}
    first_reply = next(float(r["t"]) for r in rows if r["conversation_state"] != "idle")
    assert first_reply == pytest.approx(2.7, abs=1 / 30)


@pytest.mark.parametrize("setup, args, message", [
    pytest.param(lambda d: (d / "s.json").write_text("{}"), ["--scene", "{d}/s.json"],
                 "s.json: field 'format'", id="bad-scene"),
    pytest.param(lambda d: (d / "p.json").write_text('{"format": "nope"}'),
                 ["--params", "{d}/p.json"], "p.json", id="bad-params"),
    pytest.param(lambda d: None, ["--cues", "{d}/missing.jsonl"], "missing.jsonl",
                 id="missing-log"),
    pytest.param(lambda d: None, ["--record-cues", "{d}/r.jsonl"], "--record-cues",
                 id="record-without-live"),
])
def test_run_bad_input_is_one_line_exit_1(tmp_path, capsys, setup, args, message):
    setup(tmp_path)
    trace = tmp_path / "t.csv"
    rc = main(["run", *[a.format(d=tmp_path) for a in args], "--trace", str(trace)])
    err = capsys.readouterr().err
    assert rc == 1
    assert err.count("\n") == 1 and err.startswith("gazeshare run: error: ") and message in err
    assert not trace.exists()


def test_run_usage_errors_exit_2(capsys):
    for bad in (["--rate", "0"], ["--characters", "-1"], ["--vmc", "host:notaport"]):
        with pytest.raises(SystemExit) as exc:
            main(["run", *bad])
        assert exc.value.code == 2
    capsys.readouterr()


def test_run_many_characters_and_default_length(tmp_path, capsys):
    trace = tmp_path / "t.csv"
    rc = main(["run", "--characters", "20", "--trace", str(trace), "--rate", "20"])
    out = capsys.readouterr().out
    assert rc == 0 and "200 ticks (10.00 s at 20 Hz, 20 characters)" in out
    assert len(trace.read_text().splitlines()) == 200 * 20 + 1  # a row per character


def test_run_live_without_sensors_is_one_line(monkeypatch, capsys):
    import gazeshare.sensors

    monkeypatch.delattr(gazeshare.sensors, "open_live_source", raising=False)
    rc = main(["run", "--mic", "default", "--seconds", "1"])
    err = capsys.readouterr().err
    assert rc == 1 and err.count("\n") == 1 and "open_live_source" in err


def test_run_as_a_subprocess(tmp_path):
    exe = shutil.which("gazeshare")
    cmd = [exe] if exe else [sys.executable, "-m", "gazeshare.cli.main"]
    res = subprocess.run([*cmd, "run", "--cues", str(LOG), "--seconds", "3", "--trace",
                          str(tmp_path / "t.csv")], capture_output=True, text=True)
    assert res.returncode == 0, res.stderr
    assert res.stdout.startswith("gazeshare run: 180 ticks")


def test_example_logs_parse_cleanly():
    from gazeshare.runtime import CueParser, default_scene, iter_cue_file

    p = CueParser(default_scene())
    cues = list(iter_cue_file(LOG, p))
    assert p.bad_total == 0 and len(cues) == sum(1 for _ in LOG.open())
    assert all(json.loads(line)["type"] for line in LOG.open())


def test_run_with_a_custom_scene_in_real_time(tmp_path, capsys):
    import time

    from gazeshare.runtime import Controller, load_scene

    # a seed whose first draw is S_u (R = 0.5 at idle), so that the half second shows C_u
    scene = load_scene(DATA / "minimal_scene.json")
    seed = next(s for s in range(100) if Controller(scene=scene, seed=s).tick()
                .attention_state[0] == 1)
    trace = tmp_path / "t.csv"
    t0 = time.monotonic()
    rc = main(["run", "--scene", str(DATA / "minimal_scene.json"), "--seconds", "0.5",
               "--realtime", "--trace", str(trace), "--seed", str(seed)])
    wall = time.monotonic() - t0
    assert rc == 0 and "30 ticks (0.50 s" in capsys.readouterr().out
    assert wall >= 0.45  # paced by the clock, not as fast as possible
    with open(trace, newline="") as fh:
        rows = list(csv.DictReader(fh))
    # no idle targets in this scene: S_o uses the built-in ones; C_u is this scene's user
    first_user = next(r for r in rows if r["target_kind"] == "user")
    assert [float(first_user[k]) for k in ("target_x_m", "target_y_m", "target_z_m")] == \
        [0.3, -0.1, 1.0]


def test_run_uses_the_parameter_file(tmp_path, capsys):
    import dataclasses

    from gazeshare.model import paper_params, save_params

    p = paper_params()
    states = dict(p.attention.states)
    states["idle"] = dataclasses.replace(states["idle"], R=0.9, L_s=2.0)
    path = save_params(tmp_path / "params.json",
                       p.replace(attention=dataclasses.replace(p.attention, states=states)))
    trace = tmp_path / "t.csv"
    assert main(["run", "--params", str(path), "--seconds", "2", "--trace", str(trace)]) == 0
    capsys.readouterr()
    with open(trace, newline="") as fh:
        rows = list(csv.DictReader(fh))
    assert {(r["R"], r["L_s"]) for r in rows} == {("0.9000", "2.0000")}


def test_a_cue_log_without_one_valid_cue_is_refused(tmp_path, capsys):
    """Every line bad: one line naming the file and the first problem, exit 1, nothing
    written; one valid line among them: replayed, the early warnings still printed."""
    log = tmp_path / "allbad.jsonl"
    log.write_text('{oops\n{"t": 1, "type": "teleport"}\n')
    trace = tmp_path / "t.csv"
    rc = main(["run", "--cues", str(log), "--trace", str(trace), "--seconds", "1"])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 1 and len(err) == 1, err
    assert "allbad.jsonl: no valid cue in it (2 bad line(s), the first on line 1: " \
           "malformed_json" in err[0]
    assert not trace.exists() and list(tmp_path.iterdir()) == [log]
    good = LOG.read_text().splitlines()[0]
    log.write_text('{oops\n' + good + "\n")
    rc = main(["run", "--cues", str(log), "--trace", str(trace), "--seconds", "1"])
    out = capsys.readouterr()
    assert rc == 0 and trace.exists()
    assert out.err.count("warning:") == 1 and ":1: skipped bad cue (malformed_json)" in out.err


def test_vmc_paces_a_replay_by_default(tmp_path):
    """A VMC receiver gets the motion in real time (1 s of session in about 1 s), as --view
    does; --no-realtime sends it as fast as it is computed."""
    pytest.importorskip("pythonosc")
    import socket
    import time

    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind(("127.0.0.1", 0))
    port = sock.getsockname()[1]
    try:
        walls = {}
        for extra in ([], ["--no-realtime"]):
            t0 = time.monotonic()
            assert main(["run", "--cues", str(LOG), "--seconds", "1", "--vmc",
                         f"127.0.0.1:{port}", *extra]) == 0
            walls[bool(extra)] = time.monotonic() - t0
    finally:
        sock.close()
    assert walls[False] >= 0.9 and walls[True] < walls[False]
