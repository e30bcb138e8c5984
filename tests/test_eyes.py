"""Living eyes (docs/eyes.md): blinks, face saccades, microsaccades, vergence, lids, over long
simulated sessions of the numpy runtime."""

import dataclasses
import math

import numpy as np
import pytest

from gazeshare.model import BlinkRates, FaceScan, StateAttention, paper_params
from gazeshare.runtime import Controller, CueParser, default_scene
from gazeshare.runtime._eyes import (
    blink_closure,
    face_features_m,
    gaze_blink_probability,
)

SCENE = default_scene()
RATE = 60.0
MINUTES_30 = 30 * 60.0


def eyes_params(base=None, **changes):
    p = paper_params() if base is None else base
    return p.replace(eyes=dataclasses.replace(p.eyes, **changes))


def on_user_always(p, *states):
    """R = 1 in ``states``: the character stays on the user (no shift after the first)."""
    att = p.attention
    new = dict(att.states)
    for s in states:
        new[s] = StateAttention(1.0, new[s].L_s)
    return p.replace(attention=dataclasses.replace(att, states=new))


def simulate(params, seconds, cues=(), *, seed=0, n=1, every_tick=None, scene=SCENE):
    parser = CueParser(scene)
    parsed = [parser.parse(c) for c in cues]
    assert all(c is not None for c in parsed)
    ctl = Controller(params, scene, n_characters=n, rate_hz=RATE, seed=seed, record_eyes=True)
    j = 0
    for k in range(int(round(seconds * RATE))):
        t = k / RATE
        batch = []
        while j < len(parsed) and parsed[j].t <= t:
            batch.append(parsed[j])
            j += 1
        ctl.tick(batch)
        if every_tick is not None:
            every_tick(ctl)
    return ctl


def events(ctl, kind, i=0):
    return [(t, v) for t, c, k, v in ctl.eye_log if k == kind and c == i]


@pytest.fixture(scope="module")
def idle_session():
    """30 simulated minutes of an idle character with the paper's attention process."""
    lids, fixed = [], []

    def record(ctl):
        lids.append(float(ctl.lid_closed[0]))

    ctl = simulate(eyes_params(lid_per_deg_down=0.0), MINUTES_30, every_tick=record)
    return ctl, np.array(lids)


def test_spontaneous_blink_rate_per_state_over_30_minutes(idle_session):
    ctl, _ = idle_session
    rate = ctl.blink_counts[0, 0] / 30.0
    assert abs(rate / 17.0 - 1.0) < 0.15, rate
    # a state with its own rate: the character speaking for 30 minutes at 40/min
    p = eyes_params(blink_rate_per_min=BlinkRates(idle=17.0, speaking_start=40.0,
                                                  speaking=40.0, speaking_end=40.0,
                                                  listening=26.0))
    speech = [{"t": 0.0, "type": "character_speech", "state": "start",
               "duration_s": MINUTES_30}]
    c2 = simulate(p, MINUTES_30, speech, seed=1)
    rate2 = c2.blink_counts[0, 0] / 30.0
    assert abs(rate2 / 40.0 - 1.0) < 0.15, rate2
    # not a metronome: the intervals spread as the log-normal's cv (0.8)
    t = np.array([t for t, cause in events(c2, "blink") if cause == 0])
    gaps = np.diff(t)
    assert 0.6 < gaps.std() / gaps.mean() < 1.0


def test_gaze_evoked_blinks_follow_the_curve_by_amplitude(idle_session):
    ctl, _ = idle_session
    p = ctl.params.eyes
    blink_len = p.blink_close_s + p.blink_closed_s + p.blink_open_s
    last_blink = -math.inf
    amps, evoked = [], []
    pending = None
    for t, c, kind, v in ctl.eye_log:
        if kind == "shift":
            if pending is not None:
                amps.append(pending), evoked.append(False)
            pending = v if t >= last_blink + blink_len else None  # the lids were free
            shift_t = t
        elif kind == "blink":
            if v == 1 and pending is not None and t == shift_t:
                amps.append(pending), evoked.append(True)
                pending = None
            last_blink = t
    amps, evoked = np.array(amps), np.array(evoked)
    assert len(amps) > 500
    checked = 0
    for lo, hi in ((0, 20), (20, 40), (40, 80), (80, 360)):
        band = (amps >= lo) & (amps < hi)
        m = int(band.sum())
        if m < 40:
            continue
        expect = np.mean([gaze_blink_probability(a, p) for a in amps[band]])
        got = evoked[band].mean()
        sigma = math.sqrt(expect * (1 - expect) / m)
        assert abs(got - expect) <= 4 * sigma + 0.02, (lo, hi, got, expect, m)
        checked += 1
    assert checked >= 2


def test_blink_duration_and_fast_close_slow_open(idle_session):
    ctl, lids = idle_session
    p = ctl.params.eyes
    # isolated blinks: from an open lid back to an open lid, shut once
    t_close, t_open = [], []
    k = 1
    while k < len(lids) - 1:
        if lids[k - 1] == 0.0 and lids[k] > 0.0:
            j = k
            while j < len(lids) and lids[j] > 0.0:
                j += 1
            seg = lids[k - 1:j + 1]
            if seg.max() == 1.0 and j < len(lids):
                shut = np.flatnonzero(seg == 1.0)
                t_close.append(shut[0] / RATE)
                t_open.append((len(seg) - 1 - shut[-1]) / RATE)
            k = j
        k += 1
    t_close, t_open = np.array(t_close), np.array(t_open)
    assert len(t_close) > 200
    tick = 1 / RATE
    assert np.median(t_close) == pytest.approx(p.blink_close_s, abs=tick)
    assert np.median(t_open) == pytest.approx(p.blink_open_s, abs=tick)
    assert np.median(t_open) > 1.5 * np.median(t_close)
    # the profile itself: closes monotonically, holds, opens monotonically
    taus = np.linspace(0, p.blink_close_s + p.blink_closed_s + p.blink_open_s + 0.05, 400)
    c = np.array([blink_closure(x, p.blink_close_s, p.blink_closed_s, p.blink_open_s)
                  for x in taus])
    peak = np.flatnonzero(c == 1.0)
    assert np.all(np.diff(c[:peak[0] + 1]) >= 0) and np.all(np.diff(c[peak[-1]:]) <= 0)
    assert c[0] == 0.0 and c[-1] == 0.0


def test_microsaccade_rate_and_amplitudes(idle_session):
    ctl, _ = idle_session
    p = ctl.params.eyes
    amps = np.array([v for _, v in events(ctl, "microsaccade")])
    rate = len(amps) / MINUTES_30
    assert abs(rate / p.microsaccade_rate_hz - 1.0) < 0.05, rate
    assert 1.0 <= rate <= 2.0 and amps.max() <= p.microsaccade_max_deg < 1.0 + 1e-12
    # the amplitude distribution: a log-normal of mean 0.35 deg, cv 0.5, capped at 1 deg
    s2 = math.log(1 + p.microsaccade_cv ** 2)
    mu = math.log(p.microsaccade_mean_deg) - s2 / 2
    ref = np.minimum(np.random.default_rng(0).lognormal(mu, math.sqrt(s2), 200_000),
                     p.microsaccade_max_deg)
    assert amps.mean() == pytest.approx(ref.mean(), rel=0.05)
    for q in (0.1, 0.5, 0.9):
        assert np.quantile(amps, q) == pytest.approx(np.quantile(ref, q), rel=0.08)


def test_microsaccades_move_the_eyes_on_a_still_pose():
    p = on_user_always(eyes_params(face_talking=FaceScan(60.0, 0.0),
                                   face_listening=FaceScan(60.0, 0.0)), "idle")
    rows = []
    ctl = simulate(p, 60.0, every_tick=lambda c: rows.append(
        np.concatenate([c.pose[0], c.eye_angles_deg[0]])))
    rows = np.array(rows)[120:]  # settled on the user after the first shift
    assert np.ptp(rows[:, :7], axis=0).max() < 1e-9  # the pose holds: no head movement
    left = rows[:, 7]
    jumps = np.abs(np.diff(left))
    assert 0.2 < left.std() < 1.0 and jumps.max() < 1.0  # small, and never a big jump
    n_micro = len(events(ctl, "microsaccade"))
    assert 60 <= n_micro <= 120


def face_session(state_cues, seconds=600.0, **eyes):
    p = on_user_always(eyes_params(microsaccade_rate_hz=0.0, **eyes), "idle", "speaking",
                       "speaking_start", "speaking_end")
    fixations, talking = [], []

    def record(ctl):
        fixations.append(ctl.fixation_m[0].copy())

    ctl = simulate(p, seconds, state_cues, every_tick=record)
    return ctl, np.array(fixations)


@pytest.mark.parametrize("mode", ["listening", "talking"])
def test_face_saccades_stay_on_the_face_with_the_mode_statistics(mode):
    cues = [] if mode == "listening" else [
        {"t": 0.0, "type": "character_speech", "state": "start", "duration_s": 1000.0}]
    ctl, fix = face_session(cues)
    p = ctl.params.eyes
    scan = p.face_listening if mode == "listening" else p.face_talking
    user = np.array(SCENE.virtual_camera_m)
    features = np.array(face_features_m(tuple(user), p.interpupillary_distance_m,
                                        p.mouth_below_eyes_m))
    # every fixation lies on the segment hull of the user's eyes and mouth (on the face)
    lo, hi = features.min(axis=0) - 1e-9, features.max(axis=0) + 1e-9
    assert np.all((fix >= lo) & (fix <= hi))
    assert np.linalg.norm(fix - user, axis=1).max() <= max(p.mouth_below_eyes_m,
                                                           p.interpupillary_distance_m)
    draws = events(ctl, "face_saccade")
    t = np.array([t for t, _ in draws])
    gaps = np.diff(t[t > 2.0])  # after the first second's speaking_start
    assert gaps.mean() == pytest.approx(scan.interval_mean_s, rel=0.1)
    mouth = np.mean([f == 3 for _, f in draws])
    m = len(draws)
    assert abs(mouth - scan.mouth_probability) < 4 * math.sqrt(
        scan.mouth_probability * (1 - scan.mouth_probability) / m) + 0.01
    # the eyes really go there: the fixation sits on each feature for a while
    for f in features:
        assert (np.linalg.norm(fix - f, axis=1) < 1e-9).mean() > 0.05 or \
            scan.mouth_probability == 0.0


def gaze_total(ctl):
    """Per-eye gaze in the character frame: eye-in-head + head + torso (+ root yaw)."""
    p, e = ctl.pose[0], ctl.eye_angles_deg[0]
    yaw = p[2] + p[4] + p[6]
    pitch = p[3] + p[5]
    return (e[0] + yaw, e[1] + pitch), (e[2] + yaw, e[3] + pitch), yaw


def eye_directions(point, psi_deg, ipd):
    """Geometry: each eye's yaw/pitch toward ``point``, the eyes at +-ipd/2 on the head's
    left axis."""
    psi = math.radians(psi_deg)
    h = ipd / 2
    out = []
    for s in (1.0, -1.0):
        ex, ez = s * h * math.cos(psi), -s * h * math.sin(psi)
        dx, dy, dz = point[0] - ex, point[1], point[2] - ez
        out.append((math.degrees(math.atan2(dx, dz)),
                    math.degrees(math.atan2(dy, math.hypot(dx, dz)))))
    return out


@pytest.mark.parametrize("point", [(0.0, 0.0, 0.4), (0.0, 0.0, 0.6), (0.0, 0.0, 3.0),
                                   (0.15, -0.1, 0.4), (-0.4, 0.2, 0.6)])
def test_vergence_against_the_geometry(point):
    p = on_user_always(eyes_params(microsaccade_rate_hz=0.0,
                                   face_talking=FaceScan(60.0, 0.0),
                                   face_listening=FaceScan(60.0, 0.0)), "idle")
    cues = [{"t": 0.0, "type": "user_face", "scene_m": list(point)}]
    ctl = simulate(p, 4.0, cues)
    assert np.allclose(ctl.fixation_m[0], point)
    (ly, lp), (ry, rp), psi = gaze_total(ctl)
    (gly, glp), (gry, grp) = eye_directions(point, psi, p.eyes.interpupillary_distance_m)
    for got, want in ((ly, gly), (lp, glp), (ry, gry), (rp, grp)):
        assert abs(got - want) < 0.05, (got, want)
    if point[0] == 0.0:  # straight ahead: the vergence angle 2 atan(ipd / 2 / d)
        want = 2 * math.degrees(math.atan(p.eyes.interpupillary_distance_m / 2 / point[2]))
        assert (ry - ly) == pytest.approx(want, abs=0.05)


def test_vor_holds_each_eye_on_the_target_while_the_head_turns():
    p = eyes_params(microsaccade_rate_hz=0.0, gaze_blink_max=0.0)
    target = (1.2, 0.0, 0.5)  # 67 deg to the left: eye, head and torso move
    cues = [{"t": 1.0, "type": "motion", "scene_m": list(target), "amount": 1.0}]
    rows = []

    def record(ctl):
        (ly, lp), (ry, rp), psi = gaze_total(ctl)
        (gly, glp), (gry, grp) = eye_directions(target, psi, p.eyes.interpupillary_distance_m)
        rows.append((ctl.t, ly - gly, ry - gry, lp - glp, rp - grp, ctl.pose[0][2],
                     ctl.target_kind[0]))

    simulate(p, 2.6, cues, every_tick=record)
    r = np.array(rows)
    on = (r[:, 0] > 1.0) & (r[:, 6] == 2)  # the motion target
    err = np.abs(r[on, 1:5]).max(axis=1)
    arrived = np.flatnonzero(err < 1.0)[0]
    held = err[arrived:]
    head = r[on, 5][arrived:]
    assert np.ptp(head) > 5.0  # the head keeps turning after the eyes arrived
    assert held.max() < 1.0


def test_one_and_many_characters_use_the_same_formulas():
    """The float path (one character) and the numpy path (several) agree on every row."""
    ctl = Controller(paper_params(), SCENE, n_characters=3, seed=4)
    layer = ctl._eyes
    worst, compared = 0.0, 0
    for k in range(60 * 20):
        ctl.tick()
        if k % 7:
            continue
        rows = np.arange(3)
        layer._pose_rows(ctl.t, ctl.pose)
        vec = layer.angles_deg.copy(), layer.lid_closed.copy(), layer.fixation_m.copy()
        for i in rows:
            e = layer._eyes[i]
            e.corr_key = None  # recompute, not the cache
            layer._pose_one(i, e, ctl.t, ctl.pose[i].tolist())
        worst = max(worst, np.abs(layer.angles_deg - vec[0]).max(),
                    np.abs(layer.lid_closed - vec[1]).max(),
                    np.abs(layer.fixation_m - vec[2]).max())
        compared += 1
    assert compared > 100 and worst < 1e-9


def test_eyes_never_move_the_head_or_change_the_cyclopean_pose():
    """The eyes ride on top: the pose (and so the demo's and latency.md's measures) is the
    same with the eyes busy or still."""
    still = eyes_params(microsaccade_rate_hz=0.0, gaze_blink_max=0.0,
                        blink_rate_per_min=BlinkRates(0.0, 0.0, 0.0, 0.0, 0.0),
                        face_talking=FaceScan(60.0, 0.0), face_listening=FaceScan(60.0, 0.0))
    a, b = [], []
    simulate(paper_params(), 30.0, every_tick=lambda c: a.append(c.pose[0].copy()))
    simulate(still, 30.0, every_tick=lambda c: b.append(c.pose[0].copy()))
    assert np.array_equal(np.array(a), np.array(b))


def test_a_parameter_file_without_the_eyes_section_loads_with_the_defaults():
    from gazeshare.errors import InputError
    from gazeshare.model import EyeParams, params_from_dict, params_to_dict

    doc = params_to_dict(paper_params())
    assert doc["eyes"]["interpupillary_distance_m"] == 0.063
    del doc["eyes"]
    assert params_from_dict(doc).params.eyes == EyeParams()
    doc = params_to_dict(paper_params())
    doc["eyes"]["blink_rate_per_min"]["listening"] = -3
    with pytest.raises(InputError, match=r"^p: eyes\.blink_rate_per_min\.listening: "):
        params_from_dict(doc, source="p")
    del doc["eyes"]["blink_open_s"]
    doc["eyes"]["blink_rate_per_min"]["listening"] = 26
    with pytest.raises(InputError, match=r"eyes\.blink_open_s: missing"):
        params_from_dict(doc, source="p")
