"""The runtime controller: scene, cues, conversation states, attention statistics, reflexes."""

import dataclasses
import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from gazeshare.errors import InputError
from gazeshare.model import paper_params
from gazeshare.runtime import (
    CONVERSATION_STATES,
    TARGET_KINDS,
    Controller,
    CueParser,
    default_scene,
    load_scene,
    parse_scene,
)

DATA = Path(__file__).parent / "data" / "runtime"
SCENE = default_scene()
IDLE, SPEAKING_START, SPEAKING, SPEAKING_END, LISTENING = range(5)
K = {name: i for i, name in enumerate(TARGET_KINDS)}


def with_settings(**changes):
    return dataclasses.replace(SCENE, controller=dataclasses.replace(SCENE.controller, **changes))


def run(cues=(), *, n=1, seconds=5.0, scene=SCENE, seed=0, reactive=True, animate=False,
        rate=60.0, dialogue=True, params=None):
    """Run a controller over cue dicts; per-tick arrays of what the trace records."""
    ctl = Controller(params or paper_params(), scene, n_characters=n, rate_hz=rate, seed=seed,
                     reactive=reactive, animate=animate, dialogue=dialogue, record_events=True)
    parser = CueParser(scene)
    parsed = [c for c in (parser.parse(d) for d in cues) if c is not None]
    out = {k: [] for k in ("t", "conv", "att", "kind", "target", "R", "L", "imp", "pose")}
    i = 0
    ticks = int(round(seconds * rate))
    for _ in range(ticks):
        t = ctl.k * ctl.dt
        batch = []
        while i < len(parsed) and parsed[i].t <= t:
            batch.append(parsed[i])
            i += 1
        ctl.tick(batch)
        out["t"].append(ctl.t)
        out["conv"].append(ctl.conversation_state)
        out["att"].append(ctl.attention_state.copy())
        out["kind"].append(ctl.target_kind.copy())
        out["target"].append(ctl.target_m.copy())
        out["R"].append(ctl.R)
        out["L"].append(ctl.L_s)
        out["imp"].append(ctl.importance.copy())
        out["pose"].append(ctl.pose.copy())
    res = {k: np.asarray(v) for k, v in out.items()}
    res["ctl"] = ctl
    res["parser"] = parser
    return res


def screen_px_of(point):
    vc, s = SCENE.virtual_camera_m, SCENE.screen
    d = np.subtract(point, vc)
    k = s.user_distance_m / -d[2]
    right, up = d[0] * k + s.user_offset_m, d[1] * k + s.user_eye_height_m
    return [(right / s.width_m + 0.5) * s.window_px[0],
            (s.top_height_m - up) / s.height_m * s.window_px[1]]


def gaze_cues(t0, t1, point, rate=30.0):
    px = screen_px_of(point)
    return [{"t": float(t), "type": "user_gaze", "screen_px": px}
            for t in np.arange(t0, t1, 1.0 / rate)]


def merge(*lists):
    return sorted((c for lst in lists for c in lst), key=lambda c: c["t"])


# -- import hygiene -----------------------------------------------------------------------

def test_runtime_imports_without_jax():
    code = ("import gazeshare.runtime, gazeshare.cli._run, sys; "
            "gazeshare.runtime.Controller().tick(); "
            "assert 'jax' not in sys.modules, 'jax imported'; "
            "assert 'matplotlib' not in sys.modules; assert 'pythonosc' not in sys.modules")
    subprocess.run([sys.executable, "-c", code], check=True)


# -- scene --------------------------------------------------------------------------------

def test_default_scene_geometry():
    s = SCENE
    # the character's face seen through the screen resolves to the face (origin)
    assert s.resolve_screen_px(*screen_px_of((0.0, 0.0, 0.0))) == (0.0, 0.0, 0.0)
    spear = s.points_of_interest["spear"].position_m
    assert s.resolve_screen_px(*screen_px_of(spear)) == spear
    # a sight line that misses everything ends on the backdrop plane
    p = s.resolve_screen_px(200.0, 900.0)
    assert p[2] == pytest.approx(s.backdrop_z_m)
    # head straight ahead: the initial gaze point of eq. 12 (x0 = P W_w / W_s from centre)
    x, y = s.screen_px_from_head(0.0, 0.0)
    g = s.screen
    assert x == pytest.approx(g.window_px[0] / 2 + g.user_offset_m * g.window_px[0] / g.width_m)
    assert y == pytest.approx((g.top_height_m - g.user_eye_height_m) / g.height_m * g.window_px[1])
    # turning the head left moves the gaze point left; up moves it up
    assert s.screen_px_from_head(10.0, 0.0)[0] < x
    assert s.screen_px_from_head(0.0, 5.0)[1] < y
    # the webcam image centre at the user's eye height maps to the user's eye
    cam = s.webcam
    f = 0.5 * cam.image_px[0] / math.tan(math.radians(cam.hfov_deg) / 2)
    y_eye = cam.image_px[1] / 2 + f * (cam.position_m[1] - g.user_eye_height_m) / g.user_distance_m
    assert s.resolve_camera_px(cam.image_px[0] / 2, y_eye) == pytest.approx(s.virtual_camera_m)
    # the user's left (image right, not mirrored) is the character's right (-x)
    assert s.resolve_camera_px(600.0, y_eye)[0] < 0


def _scene_doc():
    return json.loads((Path(__file__).parents[1] / "runtime" / "weapon_shop_scene.json")
                      .read_text())


@pytest.mark.parametrize("edit, field", [
    pytest.param(lambda d: d.update(format="other"), "format", id="format"),
    pytest.param(lambda d: d.update(colour=1), "colour", id="unknown-key"),
    pytest.param(lambda d: d["screen"].update(width_m=-1), "screen.width_m", id="negative"),
    pytest.param(lambda d: d["screen"].update(window_px=[1920]), "screen.window_px", id="shape"),
    pytest.param(lambda d: d["idle_targets"].append("sword"), "idle_targets[4]", id="idle"),
    pytest.param(lambda d: d["points_of_interest"]["spear"].update(importance="huge"),
                 "points_of_interest.spear.importance", id="importance"),
    pytest.param(lambda d: d["controller"].update(speaking_start_s="1"),
                 "controller.speaking_start_s", id="string-number"),
    pytest.param(lambda d: d["virtual_camera"].update(position_m=[0, 0, -1]),
                 "virtual_camera.position_m[2]", id="user-behind"),
    pytest.param(lambda d: d["dialogue"]["rules"][0].pop("reply"), "dialogue.rules[0].reply",
                 id="dialogue"),
])
def test_bad_scene_is_one_line(edit, field):
    doc = _scene_doc()
    edit(doc)
    with pytest.raises(InputError) as exc:
        parse_scene(doc, "shop.json")
    msg = str(exc.value)
    assert "\n" not in msg and msg.startswith("shop.json: field ") and f"'{field}'" in msg


def test_bad_scene_file(tmp_path):
    bad = tmp_path / "s.json"
    bad.write_text('{"format": "gazeshare.scene",\n "schema_version": 1,,}')
    with pytest.raises(InputError, match=r"s\.json: invalid JSON at line 2 column"):
        load_scene(bad)
    assert load_scene(Path(__file__).parents[1] / "runtime" / "weapon_shop_scene.json") == \
        dataclasses.replace(SCENE, source=str(Path(__file__).parents[1] / "runtime"
                                              / "weapon_shop_scene.json"))


# -- cues ---------------------------------------------------------------------------------

def test_bad_cues_counted_and_warned_once_per_kind():
    warnings = []
    p = CueParser(SCENE, warn=warnings.append, source="log.jsonl")
    lines = [
        '{"t": 0.0, "type": "speech_level", "dbfs": -50}',
        '{"t": 0.1, "type": "speech_level", "dbfs": -50',       # malformed
        '{"t": 0.2, "type": "speech_level", "dbfs": -50',       # malformed again
        '[1, 2]',                                               # not an object
        '{"t": 0.3, "type": "smell"}',                          # unknown type
        '{"t": 0.4, "type": "motion", "amount": 1}',            # missing location
        '{"type": "asr", "text": "hi"}',                        # missing t
        '{"t": 0.5, "type": "user_gaze", "scene_m": [NaN, 0, 1]}',  # NaN position
        '{"t": 0.6, "type": "user_gaze", "scene_m": [0, 0, 1]}',
        '{"t": 0.55, "type": "asr", "text": "late"}',          # time backwards
        '{"t": 0.7, "type": "character_speech", "state": "maybe"}',  # bad value
        '',
        '{"t": 0.8, "type": "asr", "text": "hello", "extra": 1}',
    ]
    got = [p.parse_line(line, i) for i, line in enumerate(lines, 1)]
    assert [c is not None for c in got] == [True] + [False] * 7 + [True, False, False, False, True]
    assert p.bad == {"malformed_json": 2, "not_an_object": 1, "missing_field": 2,
                     "bad_value": 2, "unknown_type": 1, "time_backwards": 1, "time_jump": 0}
    assert p.counts["user_gaze"] == 1 and p.counts["asr"] == 1
    assert len(warnings) == 6 and all("\n" not in w for w in warnings)
    assert warnings[0].startswith("log.jsonl:2: skipped bad cue (malformed_json)")


# -- conversation states and the attention process ----------------------------------------

STATE_SETUPS = {
    "idle": ({}, []),
    "speaking_start": ({"speaking_start_s": 1e9},
                       [{"t": 0.0, "type": "character_speech", "state": "start"}]),
    "speaking": ({"speaking_start_s": 0.0},
                 [{"t": 0.0, "type": "character_speech", "state": "start"}]),
    "speaking_end": ({"speaking_start_s": 0.0, "speaking_end_s": 1e12},
                     [{"t": 0.0, "type": "character_speech", "state": "start",
                       "duration_s": 500.0}]),
    "listening": ({"speech_offset_hold_s": 1e9, "speech_onset_threshold_dbfs": 20.0},
                  [{"t": 0.0, "type": "speech_level", "dbfs": -20.0}]),
}


@pytest.mark.parametrize("state", list(STATE_SETUPS))
def test_attention_process_reproduces_R_and_L(state):
    """Table 1 per state: share of time on the user is R, a user episode lasts L on average,
    within 5 standard errors of a run of this length (binomial over decision intervals for R,
    geometric episode counts for L)."""
    settings, cues = STATE_SETUPS[state]
    n, seconds, burn = 300, 40.0, 2.0
    r = run(cues, n=n, seconds=seconds, scene=with_settings(**settings), seed=7)
    assert set(r["conv"][1:]) == {CONVERSATION_STATES.index(state)}
    R_true = paper_params().attention.states[state].R
    L_true = paper_params().attention.states[state].L_s
    dt = 1 / 60
    att = r["att"][int(burn * 60):].astype(int)  # (ticks, n)
    window = att.shape[0] * dt
    period = (1 - R_true) * L_true
    frac = att.mean()
    n_dec = n * window / period
    assert abs(frac - R_true) < 5 * math.sqrt(R_true * (1 - R_true) / n_dec) + 0.002
    starts = ((att[1:] == 1) & (att[:-1] == 0)).sum()
    L_hat = att[1:].sum() * dt / starts  # renewal estimate: time on user / episodes
    se = period * math.sqrt(R_true) / (1 - R_true) / math.sqrt(starts)
    assert abs(L_hat - L_true) < 5 * se + dt
    assert np.all(r["R"][1:] == R_true) and np.all(r["L"][1:] == L_true)


def test_edge_rates_R_one_and_zero():
    params = paper_params()
    att = dataclasses.replace(params.attention, states={
        **params.attention.states, "idle": dataclasses.replace(params.attention.states["idle"],
                                                                R=1.0)})
    ctl = Controller(params.replace(attention=att), SCENE, n_characters=20, animate=False)
    for _ in range(300):
        ctl.tick()
        assert ctl.attention_state.all()
    att0 = dataclasses.replace(att, states={**att.states, "idle": dataclasses.replace(
        att.states["idle"], R=0.0)})
    ctl = Controller(params.replace(attention=att0), SCENE, n_characters=20, animate=False)
    for _ in range(300):
        ctl.tick()
        assert not ctl.attention_state.any()


def test_conversation_states_from_speech():
    cues = [
        {"t": 1.0, "type": "character_speech", "state": "start", "duration_s": 3.0},
        {"t": 4.0, "type": "character_speech", "state": "end"},
        {"t": 6.0, "type": "character_speech", "state": "start"},  # end unknown in advance
        {"t": 7.5, "type": "character_speech", "state": "end"},
        {"t": 10.0, "type": "speech_level", "dbfs": -30.0},
        {"t": 10.2, "type": "speech_level", "dbfs": -30.0},
        {"t": 10.3, "type": "speech_level", "dbfs": -70.0},
    ]
    r = run(cues, seconds=12.0)
    t, conv = r["t"], r["conv"]

    def at(x):
        return CONVERSATION_STATES[conv[np.searchsorted(t, x - 1e-9)]]

    assert at(0.5) == "idle"
    assert at(1.0) == at(1.9) == "speaking_start"
    assert at(2.1) == at(2.9) == "speaking"
    assert at(3.1) == at(3.9) == "speaking_end"
    assert at(4.05) == "idle"
    assert at(6.5) == "speaking_start" and at(7.2) == "speaking"
    assert at(7.6) == at(8.4) == "speaking_end" and at(8.6) == "idle"
    assert at(10.0) == at(10.5) == "listening"  # offset hold 0.4 s after the last loud level
    assert at(10.7) == "idle"


def test_dialogue_replies_without_blocking():
    cues = [{"t": 1.0, "type": "asr", "text": "Excuse me!"},
            {"t": 5.0, "type": "asr", "text": "How much is that spear?"},
            {"t": 9.0, "type": "asr", "text": "nice weather"}]
    r = run(cues, seconds=12.0)
    t, conv = r["t"], r["conv"]
    delay = SCENE.dialogue.reply_delay_s
    first = t[np.flatnonzero(conv == SPEAKING_START)[0]]
    assert first == pytest.approx(1.0 + delay, abs=1 / 60)
    replies = [e for e in r["ctl"].events if e[1] == "reply"]
    assert [e[2] for e in replies] == ["Welcome!", "This spear is fifteen thousand gold."]
    assert np.all(conv[(t > 9.0)] == IDLE)  # no rule matches: no reply
    # the dialogue off: asr changes nothing
    r2 = run(cues, seconds=12.0, dialogue=False)
    assert np.all(r2["conv"] == IDLE)


# -- reflexive rules ----------------------------------------------------------------------

def test_speech_onset_turns_to_user_on_the_next_tick():
    n = 64
    loud = [{"t": 2.0 + 0.05 * i, "type": "speech_level", "dbfs": -25.0} for i in range(40)]
    r = run(loud, n=n, seconds=6.0, animate=True)
    t = r["t"]
    k = np.flatnonzero(t >= 2.0)[0]
    assert not r["att"][k - 1].all()  # some looked elsewhere just before
    assert r["att"][k].all() and r["R"][k] == 1.0 and r["L"][k] == 1.5
    hold = paper_params().attention.speech_onset.L_s
    during = (t >= 2.0) & (t < 2.0 + hold - 1e-9)
    assert r["att"][during].all()
    after = np.flatnonzero(t >= 2.0 + hold + 1e-9)[0]
    assert r["R"][after] == 0.75  # back to the listening state's R
    # T_0 shortened by loudness: the eyes start sooner than for a quiet onset
    tp = paper_params().transition
    from gazeshare.model import attention_delay_s_np
    assert attention_delay_s_np(tp, cue="speech", dbfs=-25.0) < attention_delay_s_np(tp)


@pytest.mark.parametrize("levels, fires", [
    pytest.param([(2.0, -25.0)], True, id="loud"),
    pytest.param([(2.0, -40.0), (2.2, -40.0)], False, id="quiet-speech"),
    pytest.param([(2.0, -40.0), (2.2, -40.0), (2.4, -20.0)], False, id="loud-after-window"),
    pytest.param([(2.0, -40.0), (2.2, -25.0)], True, id="loud-within-window"),
    pytest.param([(2.0, -60.0)], False, id="silence"),
])
def test_speech_onset_fires_only_above_threshold_at_onset(levels, fires):
    cues = [{"t": t, "type": "speech_level", "dbfs": d} for t, d in levels]
    r = run(cues, n=16, seconds=3.0)
    assert (r["R"] == 1.0).any() == fires


def test_speech_onset_off_without_reactive():
    loud = [{"t": 1.0 + 0.05 * i, "type": "speech_level", "dbfs": -20.0} for i in range(20)]
    base = run([], n=32, seconds=4.0, reactive=False)
    r = run(loud, n=32, seconds=4.0, reactive=False)
    np.testing.assert_array_equal(r["att"], base["att"])
    assert np.all(r["conv"] == IDLE)


def test_motion_rule():
    point_px = [470.0, 210.0]
    motion = SCENE.resolve_camera_px(*point_px)
    cue = [{"t": 2.0, "type": "motion", "camera_px": point_px, "amount": 0.2}]
    r = run(cue, n=64, seconds=5.0)
    k = np.flatnonzero(r["t"] >= 2.0)[0]
    assert not r["att"][k].any()
    assert np.all(r["kind"][k] == K["motion"])
    np.testing.assert_allclose(r["target"][k], np.tile(motion, (64, 1)))
    assert r["R"][k] == 0.1 and r["L"][k] == 1.0
    assert r["imp"][k][0] == 0.5  # amount >= 2 x threshold: high importance
    after = np.flatnonzero(r["t"] >= 3.0 + 1e-9)[0]
    assert r["R"][after] == 0.5 and r["L"][after] == 1.0  # the rule held for motion.L_s
    # below the threshold nothing happens at all
    weak = [{"t": 2.0, "type": "motion", "camera_px": point_px, "amount": 0.01}]
    base, rw = run([], n=64, seconds=5.0), run(weak, n=64, seconds=5.0)
    np.testing.assert_array_equal(rw["att"], base["att"])
    np.testing.assert_array_equal(rw["kind"], base["kind"])


def test_mutual_gaze_aversion_after_one_second():
    n = 400
    face = (0.0, 0.0, 0.0)
    base = run([], n=n, seconds=4.0)
    short = run(gaze_cues(1.0, 1.9, face), n=n, seconds=4.0)  # 0.9 s: no rule
    np.testing.assert_array_equal(short["att"], base["att"])
    r = run(gaze_cues(1.0, 4.0, face), n=n, seconds=4.0)
    t = r["t"]
    before = t <= 2.0 + 1e-9
    np.testing.assert_array_equal(r["att"][before], base["att"][before])
    k = np.flatnonzero(t > 2.05)[0]  # the first gaze sample past 1 s is at 2.033 s
    p_avert = SCENE.controller.mutual_gaze_aversion_probability
    on_user = r["att"][k].mean()
    expected = base["att"][k - 1].mean() * (1 - p_avert)  # those on the user mostly look away
    assert on_user == pytest.approx(expected, abs=0.08)
    assert on_user < base["att"][k].mean() - 0.2
    # while it lasts, P_uu = 1 - p_avert and P_ou = R: the chain's stationary share on the user
    R = paper_params().attention.states["idle"].R
    late = t > 2.5
    assert r["att"][late].mean() == pytest.approx(R / (R + p_avert), abs=0.05)
    m = base["att"][k - 1].sum()  # those on the user when the rule fired
    assert abs((r["kind"][k] == K["aversion"]).sum() - m * p_avert) < 4 * math.sqrt(m * 0.16)


def test_joint_attention_after_two_seconds_with_dwell_importance():
    n = 200
    spear = SCENE.points_of_interest["spear"].position_m
    base = run([], n=n, seconds=7.0)
    short = run(gaze_cues(1.0, 2.9, spear), n=n, seconds=7.0)
    np.testing.assert_array_equal(short["att"], base["att"])
    np.testing.assert_array_equal(short["kind"], base["kind"])
    r = run(gaze_cues(1.0, 6.5, spear), n=n, seconds=7.0)
    t = r["t"]
    before = t <= 3.0 + 1e-9
    np.testing.assert_array_equal(r["kind"][before], base["kind"][before])
    k = np.flatnonzero(t > 3.05)[0]
    other = r["att"][k] == 0
    assert np.all(r["kind"][k][other] == K["joint"])
    np.testing.assert_allclose(r["target"][k][other], np.tile(spear, (other.sum(), 1)))
    assert np.all(r["imp"][k][other] == 0.75)  # dwell 2-4 s: medium
    k5 = np.flatnonzero(t > 5.1)[0]
    joint = r["kind"][k5] == K["joint"]
    assert joint.any() and np.all(r["imp"][k5][joint] == 0.5)  # dwell > 4 s: high
    # the attention process itself is unchanged: only C_o moved
    np.testing.assert_array_equal(r["att"], base["att"])


def test_gaze_wandering_is_not_joint_attention():
    rng = np.random.default_rng(3)
    cues = [{"t": float(t), "type": "user_gaze",
             "screen_px": [float(rng.uniform(0, 1920)), float(rng.uniform(500, 1080))]}
            for t in np.arange(0.5, 6.0, 0.25)]
    base = run([], n=50, seconds=6.0)
    r = run(cues, n=50, seconds=6.0)
    assert not (r["kind"] == K["joint"]).any()
    np.testing.assert_array_equal(r["att"], base["att"])


# -- motion output ------------------------------------------------------------------------

def test_determinism_and_seed():
    cues = [json.loads(line) for line in (DATA / "weapon_shop_cues.jsonl").read_text().splitlines()]
    a = run(cues, n=3, seconds=8.0, seed=5, animate=True)
    b = run(cues, n=3, seconds=8.0, seed=5, animate=True)
    c = run(cues, n=3, seconds=8.0, seed=6, animate=True)
    for key in ("att", "kind", "pose", "R"):
        np.testing.assert_array_equal(a[key], b[key])
    assert not np.array_equal(a["att"], c["att"])


BOUNDS_DEG_PER_TICK = {"eye": 16.0, "head": 6.0, "torso": 4.0, "root": 3.0}


def _max_steps(pose):
    d = np.abs(np.diff(pose, axis=0))
    return {"eye": d[..., 0:2].max(), "head": d[..., 2:4].max(),
            "torso": d[..., 4:6].max(), "root": d[..., 6].max()}


def test_no_jumps_on_the_scene_log_and_under_retarget_storms():
    cues = [json.loads(line) for line in (DATA / "weapon_shop_cues.jsonl").read_text().splitlines()]
    r = run(cues, n=6, seconds=18.0, seed=2, animate=True)
    steps = _max_steps(r["pose"])
    assert all(steps[j] <= BOUNDS_DEG_PER_TICK[j] for j in steps), steps
    assert steps["head"] > 1.0  # it moved
    # a storm: sudden motion alternating far left/right every 80 ms, plus speech onsets
    storm = []
    for i in range(40):
        t = 0.5 + 0.08 * i
        x = 60.0 if i % 2 else 600.0
        storm.append({"t": t, "type": "motion", "camera_px": [x, 300.0], "amount": 0.3})
    storm += [{"t": 1.33, "type": "speech_level", "dbfs": -10.0},
              {"t": 3.0, "type": "user_gaze", "scene_m": [-1.5, 0.5, -1.0]}]
    r = run(merge(storm), n=6, seconds=6.0, seed=3, animate=True)
    steps = _max_steps(r["pose"])
    assert all(steps[j] <= BOUNDS_DEG_PER_TICK[j] for j in steps), steps


def test_settled_pose_sums_to_the_attention_direction():
    """After a long hold, eye + head + torso + root equals the attention direction (eq. 1)."""
    spear = SCENE.points_of_interest["spear"].position_m
    yaw = math.degrees(math.atan2(spear[0], spear[2]))
    pitch = math.degrees(math.atan2(spear[1], math.hypot(spear[0], spear[2])))
    cue = [{"t": 0.5, "type": "motion", "scene_m": list(spear), "amount": 1.0}]
    scene = with_settings(motion_hold_s=30.0)
    r = run(cue, n=1, seconds=4.0, scene=scene, animate=True)
    p = r["pose"][-1, 0]
    assert r["kind"][-1, 0] == K["motion"]
    assert p[0] + p[2] + p[4] + p[6] == pytest.approx(yaw, abs=1e-6)
    assert p[1] + p[3] + p[5] == pytest.approx(pitch, abs=1e-6)
    assert p[6] == pytest.approx(max(abs(yaw) - 130.0, 0.0), abs=1e-6)  # beyond b4
    assert abs(p[4]) > 10.0  # the torso takes part beyond b3


def test_target_behind_turns_the_root_and_continues_from_it():
    behind = (-0.5, 0.0, -1.5)
    yaw = math.degrees(math.atan2(behind[0], behind[2]))  # about -161.6: beyond b4
    scene = with_settings(motion_hold_s=30.0)
    cues = [{"t": 0.5, "type": "motion", "scene_m": list(behind), "amount": 1.0}]
    r = run(cues, n=1, seconds=4.0, scene=scene, animate=True)
    p = r["pose"][-1, 0]
    assert p[6] == pytest.approx(yaw + 130.0, abs=1e-6)  # the feet turn right by |A| - b4
    assert p[0] + p[2] + p[4] + p[6] == pytest.approx(yaw, abs=1e-6)
    steps = _max_steps(r["pose"])
    assert all(steps[j] <= BOUNDS_DEG_PER_TICK[j] for j in steps), steps


def test_eye_range_model_keeps_the_eye_eccentric():
    """With an eye-range parameter file the controller applies its split: after a large
    shift the eye keeps its part of it (head gain below 1), where eq. 3-8 leaves it at 0."""
    from gazeshare.model import ShareParams, share_angles

    share = ShareParams((8.0, 30.0, 60.0, 170.0), (10.0, 20.0), 1.0, 1.0, model="eye_range",
                        eye_start_gain=0.5, head_gain=0.7, eye_range_deg=45.0)
    params = paper_params().replace(share=share)
    left = (1.2, 0.0, 1.0)
    yl = math.degrees(math.atan2(left[0], left[2]))
    cues = [{"t": 0.5, "type": "motion", "scene_m": list(left), "amount": 1.0}]
    r = run(cues, n=1, seconds=1.5, scene=with_settings(motion_hold_s=30.0), animate=True,
            params=params)
    p = r["pose"][-1, 0]
    assert p[0] + p[2] + p[4] + p[6] == pytest.approx(yl, abs=1e-6)
    imp = float(r["imp"][np.argmax(r["kind"][:, 0] == K["motion"]), 0])  # when planned
    want = share_angles(yl, 0.0, share, importance=imp)
    assert p[0] == pytest.approx(float(want.eye_yaw_deg), abs=1e-6) and p[0] > 5.0
    paper = run(cues, n=1, seconds=1.5, scene=with_settings(motion_hold_s=30.0),
                animate=True)["pose"][-1, 0]
    assert paper[0] == pytest.approx(0.0, abs=1e-9)  # eq. 3-8: no eye beyond b2
    steps = _max_steps(r["pose"])
    assert all(steps[j] <= BOUNDS_DEG_PER_TICK[j] for j in steps), steps
