"""The weapon-shop demo end to end: real adapters, real recogniser, both runs, latency table."""

import contextlib
import csv
import io
import json
import math

import pytest

pytest.importorskip("cv2")
pytest.importorskip("pocketsphinx")

RUNS = ("reactive", "recognition_only")
TICK_S = 1 / 60
BLOCK_S = 0.01


@pytest.fixture(scope="module")
def demo(tmp_path_factory):
    from gazeshare.cli.main import main

    out = tmp_path_factory.mktemp("demo")
    # The CLI's default 2x wall clock. The file replays (WAV, AVI) are waited for tick by
    # tick, but the head track arrives as UDP datagrams stamped on receipt, as a live
    # tracker's are: a thread stalled on a loaded machine delays them by the stall times the
    # speed. At 10x a 50 ms stall is 0.5 s of session time, the gaze cue timeout, and the
    # spear dwell restarts: on a loaded 2-core machine joint attention then fired after the
    # second utterance's onset (measured: 7.5 and 9.2 s against 6.9 s unloaded), and once
    # in CI the character never looked at the spear. At 2x the same needs a 250 ms stall.
    stdout = io.StringIO()
    with contextlib.redirect_stdout(stdout):
        assert main(["demo", "-o", str(out), "--speed", "2"]) == 0
    return out, json.loads((out / "summary.json").read_text()), stdout.getvalue()


def test_outputs_exist(demo):
    out, _, _ = demo
    for name in ("latency.csv", "latency.md", "summary.json", "media/user.wav",
                 "media/user.avi", "media/head.csv"):
        assert (out / name).stat().st_size > 0, name
    for run in RUNS:
        for name in ("trace.csv", "motion.bvh", "cues.jsonl", "timeline.png"):
            assert (out / run / name).stat().st_size > 0, (run, name)
        bvh = (out / run / "motion.bvh").read_text()
        assert bvh.startswith("HIERARCHY") and "MOTION" in bvh
        frames = int(bvh.split("Frames:")[1].split()[0])
        with open(out / run / "trace.csv") as fh:
            assert frames == sum(1 for _ in fh) - 1


def test_latency_table_reactive_first(demo):
    out, summary, _ = demo
    with open(out / "latency.csv", newline="") as fh:
        rows = list(csv.DictReader(fh))
    assert len(rows) == 4
    by = {(r["utterance"], r["run"]): r for r in rows}
    moved = []
    for utt in ("Excuse me.", "How much is that spear?"):
        rea, rec = by[(utt, "reactive")], by[(utt, "recognition_only")]
        assert rea["cue"] == "speech_onset" and rec["cue"] == "asr"
        # the paper's claim: the reactive character responds before recognition finishes
        assert float(rea["response_latency_s"]) < float(rec["response_latency_s"])
        assert float(rea["response_latency_s"]) < float(rea["asr_latency_s"])
        # the reflex acts on the tick that sees the onset cue
        assert float(rea["response_latency_s"]) <= float(rea["cue_latency_s"]) + TICK_S + 1e-6
        # recognition-only waits for the recogniser: the whole utterance and the hangover
        assert float(rec["response_latency_s"]) >= float(rec["asr_latency_s"]) - 1e-6
        assert float(rec["asr_latency_s"]) > 1.0
        # the sensor's onset detector fires within one block of the true onset
        assert 0 < float(rea["detected_onset_s"]) - float(rea["onset_s"]) <= BLOCK_S + 1e-6
        # visible movement: the gaze starts toward the user within human orienting time
        # (150-250 ms), at least 5x earlier than after recognition (when it was elsewhere)
        if rea["movement_latency_s"]:
            moved.append(utt)
            assert float(rea["movement_latency_s"]) <= 0.25, rea
            # the recognition-only character moves after the result; where its idle gaze
            # already rests on the user then (seen under load: the result comes later), there
            # is no movement to time, and its response is the result itself
            later = rec["movement_latency_s"] or rec["response_latency_s"]
            assert 5 * float(rea["movement_latency_s"]) <= float(later), rec
        # (empty: attention or gaze already on the user at the onset, nothing to move)
    assert moved, "the character was on the user at both onsets: no movement measured"
    md = (out / "latency.md").read_text()
    assert "| Excuse me. | reactive |" in md and "recognition only" in md


def test_recogniser_and_reflexes(demo):
    _, summary, _ = demo
    for run in RUNS:
        r = summary["runs"][run]
        assert [a["text"] for a in r["asr"]] == ["excuse me", "how much is that spear"]
        assert all("end of file" in f for f in r["faults"]), r["faults"]
        labels = [e[1] for e in r["events"]]
        assert labels.count("reply") == 2
    rea = [e[1] for e in summary["runs"]["reactive"]["events"]]
    # fig. 12 A-1..A-4: speech onset, motion, joint attention (spear), mutual gaze
    for label in ("speech_onset", "motion", "joint_attention", "mutual_gaze"):
        assert label in rea, label
    joint = [e for e in summary["runs"]["reactive"]["events"] if e[1] == "joint_attention"]
    assert joint[0][2] == "spear"
    rec = [e[1] for e in summary["runs"]["recognition_only"]["events"]]
    assert not {"speech_onset", "motion", "joint_attention", "mutual_gaze"} & set(rec)


def _trace(out, run):
    with open(out / run / "trace.csv", newline="") as fh:
        return list(csv.DictReader(fh))


def test_fig12_reflexes_fire_in_the_reactive_run_only(demo):
    from gazeshare.sensors._shop import ShopTimeline

    out, summary, stdout = demo
    lead = summary["lead_s"]
    tl = ShopTimeline()
    rea = summary["runs"]["reactive"]
    trace = _trace(out, "reactive")
    t = [float(r["t"]) for r in trace]
    kinds = [r["target_kind"] for r in trace]
    # A-2, A-3, A-4: the trace shows the rules' targets
    for kind in ("motion", "joint", "aversion"):
        assert kind in kinds, kind
    ev = {}
    for et, label, _ in rea["events"]:
        ev.setdefault(label, []).append(et)
    # on the tick that sees each utterance's onset the character attends the user
    assert len(ev["speech_onset"]) == 2
    for et in ev["speech_onset"]:
        i = next(i for i, ti in enumerate(t) if ti >= et - 1e-4)
        assert trace[i]["attention_state"] == "user" and kinds[i] == "user", et
    # the scene's order: excuse me, hand motion, spear dwell, the question, the face dwell
    onset1, onset2 = ev["speech_onset"]
    assert onset1 < ev["motion"][0] < ev["joint_attention"][0] < onset2 < ev["mutual_gaze"][0]
    # A-4 comes after the speech-onset rule's hold (the rule ignores mutual gaze while it
    # holds), during the face dwell, and no aversion target appears before mutual gaze
    mutual = ev["mutual_gaze"][0]
    assert onset2 + 1.5 <= mutual <= lead + tl.look_face[0] + 1.5, ev
    averse = [ti for ti, k in zip(t, kinds) if k == "aversion"]
    # (event times in summary.json are rounded to 0.1 ms, the trace's to 1 us)
    after = [(r["t"], r["target_kind"]) for r in trace if float(r["t"]) > mutual][::15]
    assert averse and mutual <= averse[0] + 1e-4, (ev, after)
    # the summary lists each reflex with the tick it fired, matching the trace
    fired = {}
    for r in rea["reflexes"]:
        assert r["fired_s"] is not None and r["cue_s"] is not None, r
        assert r["cue_s"] - 1e-4 <= r["fired_s"], r
        i = next(i for i, ti in enumerate(t) if abs(ti - r["fired_s"]) < 1e-3)
        assert kinds[i] == r["target_kind"], r
        fired.setdefault(r["paper"], []).append(r["fired_s"])
    assert sorted(fired) == ["A-1", "A-2", "A-3", "A-4"]
    assert fired["A-4"][0] == pytest.approx(averse[0], abs=1e-3)
    assert fired["A-1"][0] <= onset1 + TICK_S + 1e-6  # the reflex acts on the onset's tick
    for paper in ("A-1", "A-2", "A-3", "A-4"):
        assert f"reactive {paper} " in stdout
    md = (out / "latency.md").read_text()
    assert "## Reflexes (fig. 12 A-1..A-4)" in md and "| reactive | A-4 |" in md
    # recognition only: none of the reflexive targets, no reflex cue, nothing listed as fired
    rec_kinds = {r["target_kind"] for r in _trace(out, "recognition_only")}
    assert not {"motion", "joint", "aversion"} & rec_kinds
    rec = summary["runs"]["recognition_only"]
    assert [r["paper"] for r in rec["reflexes"]] == ["A-1", "A-2", "A-3", "A-4"]
    assert all(r["fired_s"] is None and r["cue_s"] is None for r in rec["reflexes"])
    assert "recognition only: no reflex fired" in stdout


def test_recorded_cues_replay_to_the_same_trace(demo, tmp_path):
    out, summary, _ = demo
    from gazeshare.runtime import (Controller, CueParser, TraceSink, default_scene,
                                   iter_cue_file, run_session)

    scene = default_scene()
    for run, reactive in (("reactive", True), ("recognition_only", False)):
        with open(out / run / "trace.csv") as fh:
            live = fh.read().splitlines()
        ctl = Controller(None, scene, seed=summary["seed"], reactive=reactive)
        parser = CueParser(scene)
        sink = TraceSink(tmp_path / f"{run}.csv")
        run_session(ctl, iter_cue_file(out / run / "cues.jsonl", parser),
                    seconds=(len(live) - 1) / 60 - 1e-6, sinks=[sink])
        sink.close()
        assert parser.bad_total == 0
        replay = (tmp_path / f"{run}.csv").read_text().splitlines()
        assert replay == live
    ts = [json.loads(line)["t"] for line in (out / "reactive" / "cues.jsonl").open()]
    assert ts == sorted(ts) and not any(math.isnan(t) for t in ts)


def test_demo_force_replaces_the_whole_folder(tmp_path, capsys):
    """The overwrite rule: a folder with a file gazeshare did not write is refused; --force
    replaces the folder as a whole (atomic exchange), so the foreign file is gone, and the
    summary names the output folder, not the temporary one it was written in."""
    from gazeshare.cli.main import main

    out = tmp_path / "demo"
    out.mkdir()
    (out / "notes.txt").write_text("precious")
    assert main(["demo", "-o", str(out), "--speed", "10"]) == 1
    assert "notes.txt" in capsys.readouterr().err
    assert (out / "notes.txt").read_text() == "precious"
    with contextlib.redirect_stdout(io.StringIO()):
        assert main(["demo", "-o", str(out), "--speed", "10", "--force"]) == 0
    assert not (out / "notes.txt").exists() and (out / "latency.csv").is_file()
    text = (out / "summary.json").read_text()
    assert "gz-tmp" not in text and f"camera {out}/media/user.avi" in text
    # beside it only the overwrite rule's record: no temporary folder left
    assert sorted(p.name for p in tmp_path.iterdir()) == [".gazeshare-written.json", "demo"]


def test_onsets_agree_between_files(demo):
    """summary.json gives the utterances on the session clock, as latency.md and the traces
    do (the media's own times beside them), and the reflexes carry latency.md's words."""
    out, summary, _ = demo
    with open(out / "latency.csv", newline="") as fh:
        rows = list(csv.DictReader(fh))
    onsets = {r["utterance"]: float(r["onset_s"]) for r in rows}
    for u in summary["utterances"]:
        assert u["onset_s"] == pytest.approx(onsets[u["text"]])
        assert u["onset_s"] == pytest.approx(summary["lead_s"] + u["media_onset_s"])
    from gazeshare.runtime import CUE_NAMES

    md = (out / "latency.md").read_text()
    for r in summary["runs"]["reactive"]["reflexes"]:
        assert r["reflex"] == CUE_NAMES[r["cue"]] and r["reflex"] in md
