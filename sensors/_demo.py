"""The paper's weapon-shop scene (sec. 7.1) end to end, with and without reactive attention.

The user's recorded side (:mod:`._shop`: microphone WAV, webcam AVI, head-track
CSV) is played through the real adapters: the WAV through :class:`WavReplay`
(level detector and pocketsphinx), the AVI through OpenCV ``VideoCapture``
(:class:`CameraSensor`), the head track as OpenTrack UDP datagrams on loopback
into :class:`OpenTrackReceiver`. The runtime's :class:`Controller` ticks on the
same session clock, polling the live source each tick (``poll(tick time)``), and
writes the trace, BVH and timeline of each run.

Speed: the session clock may run ``speed`` times faster than the wall clock.
Everything scheduled (audio blocks, video frames, datagrams, ticks, hangovers,
reply delays) keeps its session time exactly; what costs wall time (pocketsphinx
decoding, thread hand-offs, UDP) is stretched by ``speed`` when expressed in
session seconds, so at ``speed > 1`` the measured latencies are upper bounds of
what a real-time run would show (``decode_s`` is also given in wall seconds).

Latency (the table): from each utterance's onset in the WAV (ground truth) to the
character's first visible response: the first tick at which attention turns to
the user (``attention_state`` other -> user, ``response_s``) and the first tick
at which the gaze then moves toward the user (``movement_s``: 0.5 deg closer
than the farthest it has been since, so a shift in flight away from the user
counts until it is reversed). When the gaze is already on the user nothing
visible can change; the table says "already looking" instead of a number.

Reflexes (fig. 12 A-1..A-4): for each cue event of a reflexive rule in a run's
events (``speech_onset``, ``motion``, ``joint_attention``, ``mutual_gaze``), the
first tick at or after it whose ``target_kind`` shows the rule's effect (``user``,
``motion``, ``joint``, ``aversion``), before the next such cue.
"""

from __future__ import annotations

import csv
import io
import json
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from gazeshare._io import atomic_write_text
from gazeshare.runtime import CUE_NAMES

from . import _shop
from ._base import CueQueue, Faults, SessionClock
from ._live import open_live_source

RUNS = (("reactive", True), ("recognition_only", False))
DEMO_SEED = 8
"""The demo's default seed: its attention draws have the character looking away at both
utterance onsets, so the reflex has a movement to show (with most seeds it is on the user at
one of them, and that row says "already looking")."""


@dataclass
class RunResult:
    name: str
    reactive: bool
    trace: dict = field(default_factory=dict)  # column -> array
    events: list = field(default_factory=list)
    asr: list = field(default_factory=list)
    onsets: list = field(default_factory=list)  # detected speech onsets (session s)
    offsets: list = field(default_factory=list)  # detected ends: quiet_since_t
    faults: list = field(default_factory=list)
    stats: dict = field(default_factory=dict)
    wall_s: float = 0.0
    late_ticks: int = 0


def _trace_arrays(path) -> dict:
    with open(path, encoding="utf-8", newline="") as fh:
        rows = list(csv.DictReader(fh))
    out = {}
    for key in rows[0]:
        vals = [r[key] for r in rows]
        try:
            out[key] = np.array([float(v) for v in vals])
        except ValueError:
            out[key] = np.array(vals)
    return out


class _Tap:
    """The live source as :func:`~gazeshare.runtime.run_session` polls it, noting on the way
    the recogniser's results and the sensor's onsets/offsets (measured stamps, ``sensor_t``,
    when the poll re-stamped a late cue)."""

    def __init__(self, source, res: RunResult):
        self.clock = source.clock
        self._source, self._res = source, res

    def poll(self, t):
        objs = self._source.poll(t)
        res = self._res
        for obj in objs:
            if obj["type"] == "asr":
                a = dict(obj)
                a["t"] = obj.get("sensor_t", obj["t"])
                res.asr.append(a)
            elif obj.get("event") == "onset":
                res.onsets.append(obj.get("sensor_t", obj["t"]))
            elif obj.get("event") == "offset":
                res.offsets.append(obj["quiet_since_t"])
        return objs


def run_once(out_dir, media: dict, scene, params, *, reactive: bool, seed: int, speed: float,
             rate_hz: float, lead_s: float = 0.5, name: str = "run",
             extra_sinks=(), utterances=None) -> RunResult:
    """One live session over the recorded media; writes trace.csv, motion.bvh, cues.jsonl,
    timeline.png under ``out_dir`` (``extra_sinks``: more session sinks, e.g. a browser view;
    ``utterances``: the user's lines as session-time spans, drawn in the timeline)."""
    import time

    from gazeshare.runtime import (BvhSink, Controller, CueParser, TimelineRecorder, TraceSink,
                                   run_session, timeline_figure)

    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    res = RunResult(name, reactive)
    clock = SessionClock(speed=speed)
    source = open_live_source(head_tracker="opentrack://127.0.0.1:0?silence_s=5",
                              camera=str(media["video"]), mic=str(media["audio"]), scene=scene,
                              record_cues=out_dir / "cues.jsonl", clock=clock, start_s=lead_s,
                              strict=True)
    receiver = next(w for w in source.workers if w.name.startswith("opentrack"))
    sender = _shop.OpenTrackSender(clock, CueQueue(16), Faults(),
                                   track=_shop.read_head_track(media["head"]),
                                   address=receiver.address, start_s=lead_s).start()
    ctl = Controller(params, scene, rate_hz=rate_hz, seed=seed, reactive=reactive,
                     record_events=True)
    parser = CueParser(scene, warn=lambda m: res.faults.append(m), source=f"{name} live")
    recorder = TimelineRecorder()
    sinks = [TraceSink(out_dir / "trace.csv"),
             BvhSink(out_dir / "motion.bvh", rate_hz, scene.character_eye_height_m), recorder,
             *extra_sinks]
    duration = lead_s + media["duration_s"]
    ok = False
    wall0 = time.monotonic()
    try:
        # the runtime's session loop, paced on the source's clock and polled at each tick;
        # _Tap keeps what the latency table needs from the raw cues on their way
        summary = run_session(ctl, parser=parser, live=_Tap(source, res), seconds=duration,
                              sinks=sinks)
        res.late_ticks = summary.late_ticks
        ok = True
    finally:
        sender.close()
        source.close()
        for s in sinks:
            s.close(ok)
    res.wall_s = time.monotonic() - wall0
    res.faults = source.faults + res.faults
    res.stats = source.stats()
    res.events = list(ctl.events)
    res.trace = _trace_arrays(out_dir / "trace.csv")
    label = "reactive attention" if reactive else "recognition only (no reactive attention)"
    # the user's lines from the recording itself, the same in both runs (the controller's
    # speech state ends with its hangover, and the recognition-only run has none)
    timeline_figure(out_dir / "timeline.png", recorder, list(ctl.events),
                    title=f"{scene.name}: {label} (seed {seed})", utterances=utterances)
    return res


def _first_on_user(trace, i0, end, *, rising: bool):
    att, kind = trace["attention_state"], trace["target_kind"]
    on_user = (att == "user") & (kind == "user")
    for i in range(i0, end):
        if on_user[i] and (not rising or (i > 0 and not on_user[i - 1])):
            return i
    return None


def _gaze_error_deg(trace):
    yaw = (trace["eye_yaw_deg"] + trace["head_yaw_deg"] + trace["torso_yaw_deg"]
           + trace["root_yaw_deg"])
    pitch = trace["eye_pitch_deg"] + trace["head_pitch_deg"] + trace["torso_pitch_deg"]
    return np.hypot(yaw - trace["attention_yaw_deg"], pitch - trace["attention_pitch_deg"])


_TRACE_T_TOL_S = 1e-6
"""Half-width of a trace time's rounding (1 us steps), with margin."""


def measure_response(trace: dict, events: list, onset_t: float, until_t: float,
                     reactive: bool) -> dict:
    """What the character did after an utterance onset (see the module docstring)."""
    t = trace["t"]
    i0 = int(np.searchsorted(t, onset_t - _TRACE_T_TOL_S))
    end = min(int(np.searchsorted(t, until_t)), t.size)
    nan = math.nan
    out = {"state_at_onset": "", "first_turn_s": nan, "first_turn_cause": "",
           "cue": "", "cue_s": nan, "response_s": nan, "movement_s": nan}
    if i0 >= end:
        return out
    out["state_at_onset"] = "on_user" if trace["attention_state"][max(i0 - 1, 0)] == "user" \
        else "elsewhere"
    in_window = [(et, label) for et, label, _ in events if onset_t - 0.05 <= et < until_t]
    # the first turn toward the user, whatever caused it
    i = _first_on_user(trace, i0, end, rising=True)
    if i is not None:
        ti = t[i]
        out["first_turn_s"] = float(ti)
        if any(label == "speech_onset" and et <= ti + _TRACE_T_TOL_S for et, label in in_window):
            cause = "speech-onset reflex"
        elif trace["conversation_state"][i] == "listening":
            cause = "listening state (user speech level)"
        elif any(label == "asr" and et <= ti + _TRACE_T_TOL_S for et, label in in_window):
            cause = f"after recognition ({trace['conversation_state'][i]})"
        else:
            cause = f"chance (S_u draw at R={trace['R'][i]:g})"
        out["first_turn_cause"] = cause
    # the utterance-driven response: after the first cue this run reacts to
    label = "speech_onset" if reactive else "asr"
    cue_t = next((et for et, lab in in_window if lab == label), None)
    if cue_t is None:
        return out
    out["cue"], out["cue_s"] = label, float(cue_t)
    j0 = int(np.searchsorted(t, cue_t - _TRACE_T_TOL_S))
    j = _first_on_user(trace, j0, end, rising=False)
    if j is None:
        return out
    out["response_s"] = float(t[j])
    err = _gaze_error_deg(trace)
    if err[j] >= 1.0:  # not yet looking at the user: when does the gaze start to move?
        # toward the user: 0.5 deg closer than the farthest it has been since the response
        # tick (a shift in flight away from the user may carry it farther first)
        farthest = err[j]
        for k in range(j + 1, end):
            if err[k] < farthest - 0.5:
                out["movement_s"] = float(t[k - 1])
                break
            farthest = max(farthest, err[k])
    return out


def latency_rows(runs: list, lines: list, lead_s: float) -> list:
    """One row per utterance and run: onset -> first visible response, and the recogniser."""
    rows = []
    for u, line in enumerate(lines):
        onset = lead_s + line["onset_s"]
        nxt = lead_s + lines[u + 1]["onset_s"] if u + 1 < len(lines) else math.inf
        for r in runs:
            det = [t for t in r.onsets if onset - 0.05 <= t < nxt]
            asr = [a for a in r.asr if onset - 0.05 <= a["onset_t"] < nxt]
            m = measure_response(r.trace, r.events, onset, min(nxt, onset + 6.0), r.reactive)
            row = {"utterance": line["text"], "run": r.name, "onset_s": round(onset, 4),
                   "detected_onset_s": round(det[0], 4) if det else math.nan}
            row.update(state_at_onset=m["state_at_onset"],
                       first_turn_s=m["first_turn_s"],
                       first_turn_latency_s=m["first_turn_s"] - onset,
                       first_turn_cause=m["first_turn_cause"], cue=m["cue"],
                       cue_latency_s=m["cue_s"] - onset, response_s=m["response_s"],
                       response_latency_s=m["response_s"] - onset, movement_s=m["movement_s"],
                       movement_latency_s=m["movement_s"] - onset)
            if asr:
                a = asr[0]
                row.update(asr_text=a["text"], asr_result_s=a["t"],
                           asr_latency_s=a["t"] - onset, asr_decode_wall_s=a["decode_s"])
            else:
                row.update(asr_text="", asr_result_s=math.nan, asr_latency_s=math.nan,
                           asr_decode_wall_s=math.nan)
            rows.append({k: (round(v, 4) if isinstance(v, float) else v) for k, v in row.items()})
    return rows


# fig. 12: (paper label, name, the controller's cue event, the trace's target_kind it causes)
REFLEXES = tuple((paper, CUE_NAMES[cue], cue, kind) for paper, cue, kind in (
    ("A-1", "speech_onset", "user"), ("A-2", "motion", "motion"),
    ("A-3", "joint_attention", "joint"), ("A-4", "mutual_gaze", "aversion")))
"""Named as the timelines name their cues (one set of words)."""


def reflex_rows(trace: dict, events: list) -> list:
    """When each reflex fired in one run (see the module docstring): one row per cue event,
    and one row with no times for a reflex whose cue never came."""
    t, kind, att = trace["t"], trace["target_kind"], trace["attention_state"]
    rows = []
    for paper, name, label, target in REFLEXES:
        cues = sorted((et, detail) for et, lab, detail in events if lab == label)
        if not cues:
            rows.append({"paper": paper, "reflex": name, "cue": label, "cue_detail": "",
                         "cue_s": math.nan, "target_kind": target, "fired_s": math.nan,
                         "latency_s": math.nan})
            continue
        hit = kind == target
        if target == "user":
            hit = hit & (att == "user")
        # the trace's times are rounded to 1 us, the events' are the ticks' exact times: a
        # tick at 11.3333333 is 11.333333 in the trace, so match within the rounding
        for n, (cue_t, detail) in enumerate(cues):
            i0 = int(np.searchsorted(t, cue_t - _TRACE_T_TOL_S))
            end = int(np.searchsorted(t, cues[n + 1][0] - _TRACE_T_TOL_S)) \
                if n + 1 < len(cues) else t.size
            idx = np.flatnonzero(hit[i0:end])
            fired = float(t[i0 + idx[0]]) if idx.size else math.nan
            rows.append({"paper": paper, "reflex": name, "cue": label, "cue_detail": detail,
                         "cue_s": round(float(cue_t), 4), "target_kind": target,
                         "fired_s": round(fired, 4),
                         "latency_s": round(fired - float(cue_t), 4)})
    return rows


LATENCY_COLUMNS = ("utterance", "run", "onset_s", "detected_onset_s", "state_at_onset",
                   "first_turn_s", "first_turn_latency_s", "first_turn_cause", "cue",
                   "cue_latency_s", "response_s", "response_latency_s", "movement_s",
                   "movement_latency_s", "asr_text", "asr_result_s", "asr_latency_s",
                   "asr_decode_wall_s")


def _fmt(v):
    if isinstance(v, float):
        return "" if math.isnan(v) else f"{v:.3f}"
    return str(v)


def write_latency_table(out_dir, rows, *, speed: float, seed: int, how: str,
                        reflexes: dict | None = None) -> None:
    """latency.csv and latency.md; ``reflexes`` (run name -> :func:`reflex_rows`) adds the
    fig. 12 reflex table to latency.md."""
    buf = io.StringIO()
    wr = csv.writer(buf, lineterminator="\n")
    wr.writerow(LATENCY_COLUMNS)
    for row in rows:
        wr.writerow([_fmt(row[c]) for c in LATENCY_COLUMNS])
    atomic_write_text(Path(out_dir) / "latency.csv", buf.getvalue())
    md = ["# Weapon shop: utterance onset -> the character's response", "",
          f"Session clock at {speed:g}x wall time: latencies are session seconds; what costs "
          f"wall time (decoding, thread hand-offs, UDP) is stretched {speed:g}x, so those parts "
          f"are upper bounds. Seed {seed}; user audio: {how}.", "",
          "| utterance | run | at onset | responds to | response (s) | gaze moves (s) | "
          "first turn to user (s) | its cause | recogniser (s) | decode (wall s) | recognised |",
          "|---|---|---|---|---|---|---|---|---|---|---|"]
    for row in rows:
        cue = {"speech_onset": "speech onset", "asr": "recognised words"}.get(row["cue"], "-")
        md.append("| " + " | ".join([
            row["utterance"], row["run"].replace("_", " "), row["state_at_onset"].replace("_", " "),
            cue, _fmt(row["response_latency_s"]) or "-",
            _fmt(row["movement_latency_s"]) or "already looking",
            _fmt(row["first_turn_latency_s"]) or "-", row["first_turn_cause"] or "-",
            _fmt(row["asr_latency_s"]) or "-", _fmt(row["asr_decode_wall_s"]) or "-",
            row["asr_text"] or "-"]) + " |")
    md += ["", "All times from the utterance's onset (its first sample above -50 dBFS in the "
           "WAV). 'response': the first tick, at or after the cue the run reacts to (reactive: "
           "the runtime's speech-onset reflex; recognition only: the recogniser's result), at "
           "which the character attends the user. 'gaze moves': the last tick before its gaze "
           "is 0.5 deg closer to the user than the farthest it has been since (T_0, the "
           "reversal of a shift in flight, the eye onset; 'already looking' when it was "
           "on the user). 'first turn to user': the first tick "
           "after the onset at which attention turns from elsewhere to the user, for any "
           "reason, with the reason. The recogniser's latency runs from the onset to its "
           "result: the utterance, the 0.3 s offset hangover, and the decoding.", ""]
    if reflexes:
        md += ["## Reflexes (fig. 12 A-1..A-4)", "",
               "| run | fig. 12 | reflex | cue | cue at (s) | fired at (s) | after the cue (s) | "
               "target_kind |", "|---|---|---|---|---|---|---|---|"]
        for run, rrows in reflexes.items():
            for r in rrows:
                cue = r["cue"] + (f": {r['cue_detail']}" if r["cue_detail"] else "")
                md.append("| " + " | ".join([
                    run.replace("_", " "), r["paper"], r["reflex"],
                    cue if not math.isnan(r["cue_s"]) else "never", _fmt(r["cue_s"]) or "-",
                    _fmt(r["fired_s"]) or "-", _fmt(r["latency_s"]) or "-",
                    r["target_kind"]]) + " |")
        md += ["", "Session seconds. 'fired at': the first tick at or after the rule's cue "
               "event whose target_kind shows its effect (the attention on the user, the "
               "motion location, the joint-attention region, an aversion target). Mutual gaze "
               "acts through the attention process (a draw at once for a character on the "
               "user, then P_uo raised while it lasts), so its aversion can come a few "
               "decisions after the cue. The recognition-only run has no reflexes.", ""]
    atomic_write_text(Path(out_dir) / "latency.md", "\n".join(md))


def run_demo(out_dir, *, speed: float = 2.0, seed: int = DEMO_SEED, rate_hz: float = 60.0,
             params=None, scene=None, use_espeak: bool | None = None, progress=None,
             view=None) -> dict:
    """Generate the user's media, run both sessions, write the latency table. Returns a summary.

    ``view``: a :class:`gazeshare.view.LiveView` with one stage per run (``view.sink(i)``)."""
    from gazeshare.model import paper_params
    from gazeshare.runtime import default_scene

    say = progress or (lambda msg: None)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    scene = default_scene() if scene is None else scene
    params = paper_params() if params is None else params
    timeline = _shop.ShopTimeline()
    media_dir = out / "media"
    media_dir.mkdir(exist_ok=True)
    say("generating the user's audio, video and head track")
    lines = _shop.write_user_audio(media_dir / "user.wav", timeline, seed=seed,
                                   use_espeak=use_espeak)
    truth = _shop.write_user_video(media_dir / "user.avi", timeline, seed=seed)
    _shop.write_head_track(media_dir / "head.csv", scene, timeline, seed=seed)
    media = {"audio": media_dir / "user.wav", "video": media_dir / "user.avi",
             "head": media_dir / "head.csv", "duration_s": timeline.duration_s}
    lead_s = 0.5
    runs = []
    for i, (name, reactive) in enumerate(RUNS):
        say(f"running the scene: {name.replace('_', ' ')}")
        runs.append(run_once(out / name, media, scene, params, reactive=reactive, seed=seed,
                             speed=speed, rate_hz=rate_hz, lead_s=lead_s, name=name,
                             extra_sinks=(view.sink(i),) if view is not None else (),
                             utterances=[(lead_s + u["onset_s"], lead_s + u["offset_s"])
                                         for u in lines]))
    rows = latency_rows(runs, lines, lead_s)
    reflexes = {r.name: reflex_rows(r.trace, r.events) for r in runs}
    write_latency_table(out, rows, speed=speed, seed=seed, how=lines[0]["how"],
                        reflexes=reflexes)
    summary = {"format": "gazeshare.demo_summary", "schema_version": 1,
               "speed": speed, "seed": seed, "rate_hz": rate_hz, "lead_s": lead_s,
               # session seconds, as latency.md and the traces (the media's own in media_*)
               "utterances": [dict(u, onset_s=round(lead_s + u["onset_s"], 4),
                                   offset_s=round(lead_s + u["offset_s"], 4),
                                   media_onset_s=u["onset_s"], media_offset_s=u["offset_s"])
                              for u in lines],
               "video_truth": truth,
               "runs": {r.name: {"wall_s": round(r.wall_s, 3), "late_ticks": r.late_ticks,
                                 "faults": r.faults, "stats": r.stats, "asr": r.asr,
                                 "detected_onsets": r.onsets, "reflexes": reflexes[r.name],
                                 "events": [[round(e[0], 4), e[1], e[2]] for e in r.events]}
                        for r in runs},
               "latency": rows}
    atomic_write_text(out / "summary.json", json.dumps(_no_nan(summary), indent=1,
                                                       default=_json_default) + "\n")
    return summary


def _no_nan(o):
    if isinstance(o, float) and math.isnan(o):
        return None
    if isinstance(o, dict):
        return {k: _no_nan(v) for k, v in o.items()}
    if isinstance(o, (list, tuple)):
        return [_no_nan(v) for v in o]
    return o


def _json_default(o):
    if isinstance(o, (np.floating, np.integer)):
        return o.item()
    if isinstance(o, Path):
        return str(o)
    return str(o)
