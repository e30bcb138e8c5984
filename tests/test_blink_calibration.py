"""Blink statistics from recordings with blink events (fitting/_blinks.py): the estimator
recovers the runtime's own blink parameters from a simulated session, and writes them to the
eyes section of calibrated parameter files."""

import json
import math

import numpy as np
import pytest

from gazeshare.fitting._blinks import (
    BANDS_DEG,
    BlinkEvents,
    estimate_blinks,
    estimate_from_arrays,
    write_blink_estimates,
)
from gazeshare.model import load_params, paper_params, save_params
from gazeshare.runtime import Controller, default_scene
from gazeshare.runtime._eyes import gaze_blink_probability

DATA = "/work/shared/data/pupil_invisible_trampoline_01"


@pytest.fixture(scope="module")
def simulated():
    """15 simulated minutes of the idle character: its gaze (the pose) and its blinks."""
    p = paper_params()
    ctl = Controller(p, default_scene(), seed=11, record_eyes=True)
    n = int(15 * 60 * 60)
    t = np.arange(n) / 60.0
    yaw, pitch = np.empty(n), np.empty(n)
    for k in range(n):
        ctl.tick()
        q = ctl.pose[0]
        yaw[k] = q[0] + q[2] + q[4] + q[6]
        pitch[k] = q[1] + q[3] + q[5]
    e = p.eyes
    length = e.blink_close_s + e.blink_closed_s + e.blink_open_s
    starts = np.array([t0 for t0, _, kind, _ in ctl.eye_log if kind == "blink"])
    events = BlinkEvents("sim", starts, starts + length)
    return ctl, t, yaw, pitch, events


def test_the_estimator_recovers_the_runtime_blink_parameters(simulated):
    ctl, t, yaw, pitch, events = simulated
    est = estimate_from_arrays("sim", "sim", t, yaw, pitch, events, bootstrap=50)
    e = ctl.params.eyes
    lo, hi = est.rate_ci95
    assert lo <= e.blink_rate_per_min.idle <= hi, est.rate_ci95
    assert est.rate_per_min == pytest.approx(17.0, rel=0.15)
    assert est.blinks == len(events.start_s) and est.shifts > 500
    # per band: the runtime's probability (a shift blinks when the lids are free)
    length = e.blink_close_s + e.blink_closed_s + e.blink_open_s
    last, expect = -math.inf, []
    for t0, _, kind, v in ctl.eye_log:
        if kind == "shift":
            expect.append((v, gaze_blink_probability(v, e) if t0 >= last + length else 0.0))
        elif kind == "blink":
            last = t0
    amp, prob = np.array(expect).T
    checked = 0
    for (a, b), band in zip(BANDS_DEG, est.bands):
        if band["shifts"] < 50:
            continue
        want = prob[(amp >= a) & (amp < b)].mean()
        assert band["ci95_low"] - 0.05 <= want <= band["ci95_high"] + 0.05, (band, want)
        checked += 1
    assert checked >= 2


def test_blink_estimates_go_to_the_eyes_section(tmp_path, simulated):
    ctl, t, yaw, pitch, events = simulated
    est = estimate_from_arrays("sim", "sim", t, yaw, pitch, events, bootstrap=20)
    save_params(tmp_path / "params.json", paper_params())
    lines = write_blink_estimates(tmp_path, [est], states=("idle", "listening"))
    pf = load_params(tmp_path / "params.json")
    assert pf.params.eyes.blink_rate_per_min.idle == pytest.approx(est.rate_per_min)
    assert pf.params.eyes.blink_rate_per_min.listening == pytest.approx(est.rate_per_min)
    assert pf.params.eyes.blink_rate_per_min.speaking == 26.0  # not this recording's state
    assert pf.ci95("eyes.blink_rate_per_min.idle") == pytest.approx(est.rate_ci95)
    counts = pf.provenance["extra"]["blinks"]
    assert counts["blinks"] == est.blinks and counts["spontaneous"] == est.spontaneous
    assert len(lines) == 1 and f"from {est.spontaneous} spontaneous of {est.blinks} blinks" \
        in lines[0]
    table = (tmp_path / "blinks.csv").read_text().splitlines()
    assert len(table) == 1 + len(BANDS_DEG)
    if est.curve is None:
        assert pf.identified("eyes.gaze_blink_max") is False
    else:
        lo, hi = pf.ci95("eyes.gaze_blink_half_deg")
        assert lo <= pf.params.eyes.gaze_blink_half_deg <= hi


def test_a_pupil_export_with_blinks_csv():
    pytest.importorskip("pandas")
    import os

    if not os.path.isdir(DATA):
        pytest.skip("shared recordings not here")
    (est,) = estimate_blinks([DATA])
    assert est.blinks == 37  # of the 38 in blinks.csv, one starts before the IMU's first sample
    lo, hi = est.rate_ci95
    assert lo < est.rate_per_min < hi and est.spontaneous <= est.blinks
    assert est.curve is None  # 4 gaze shifts in 42 s on a trampoline: not identified


def test_blink_markers_of_an_xdf_file(tmp_path):
    from test_importers_xdf import write_xdf

    rate = 250
    te = np.arange(0, 20.0, 1 / rate)
    # gaze shifts of 20 deg every 2 s (a fast ramp), the head still
    phase = te % 4.0
    ramp = np.clip((te % 2.0) / 0.05, 0, 1)
    yaw = np.where(phase < 2.0, 20.0 * (1 - ramp), 20.0 * ramp)
    yaw[te < 2.0] = 0.0
    shifts = np.arange(2.0, 20.0, 2.0)
    evoked = shifts[::2] + 0.02  # half the shifts start with a blink
    spont = np.array([3.1, 7.4, 11.2, 16.6])  # mid-fixation
    marks = np.sort(np.r_[evoked, spont])
    times = np.sort(np.r_[marks, marks + 0.15])
    labels = ["blink_start" if t in marks else "blink_end" for t in times]
    path = write_xdf(tmp_path / "blinks.xdf", [
        {"name": "Gaze", "type": "Gaze", "labels": ["eye_yaw_deg", "eye_pitch_deg"],
         "rate": rate, "time_s": te + 50.0, "data": np.c_[yaw, np.zeros_like(te)]},
        {"name": "Events", "type": "Markers", "labels": ["label"], "rate": 0,
         "time_s": times + 50.0, "data": labels},
    ])
    (est,) = estimate_blinks([path])
    assert est.blinks == len(marks)
    assert est.spontaneous == len(spont)
    assert est.shifts == len(shifts)
    band = est.bands[1]  # 15-30 deg: every shift
    assert band["shifts"] == len(shifts) and band["with_blink"] == len(evoked)


def test_pooled_estimates_keep_the_callers_window(tmp_path, simulated):
    """Two recordings pooled with a 0.3 s window: the chance level and the file's
    provenance are the 0.3 s window's, not the 0.2 s default's."""
    ctl, t, yaw, pitch, events = simulated
    half = len(t) // 2
    first = BlinkEvents("a", events.start_s[events.start_s < t[half]],
                        events.end_s[events.start_s < t[half]])
    second = BlinkEvents("b", events.start_s[events.start_s >= t[half]],
                         events.end_s[events.start_s >= t[half]])
    ests = [estimate_from_arrays("sim", "a", t[:half], yaw[:half], pitch[:half], first,
                                 window_s=0.3, bootstrap=5),
            estimate_from_arrays("sim", "b", t[half:], yaw[half:], pitch[half:], second,
                                 window_s=0.3, bootstrap=5)]
    save_params(tmp_path / "params.json", paper_params())
    write_blink_estimates(tmp_path, ests)
    blinks = load_params(tmp_path / "params.json").provenance["extra"]["blinks"]
    assert blinks["window_s"] == 0.3
    rate = sum(e.spontaneous for e in ests) / sum(e.spontaneous / e.rate_per_min for e in ests)
    want = 1.0 - math.exp(-rate / 60.0 * 2.0 * 0.3)
    from gazeshare.fitting._blinks import _pooled

    assert _pooled(ests).chance == pytest.approx(want)


def test_a_bad_blinks_csv_is_refused_before_anything_is_written(tmp_path, capsys):
    """A blinks.csv that is not one (a word for a time, a blink ending before it starts) is
    one line, and an earlier calibration in the output
    folder stays as it was: the events are read before the output is replaced."""
    import shutil

    from gazeshare.cli.main import main

    assert main(["synth", "-o", str(tmp_path / "syn"), "--subjects", "1", "--trials", "4",
                 "--lab-subjects", "1", "--format", "csv", "--quiet"]) == 0
    lab = tmp_path / "lab"
    shutil.copytree(tmp_path / "syn" / "lab" / "s0000", lab)
    out = tmp_path / "cal"
    assert main(["calibrate", str(lab), "-o", str(out), "--no-figures", "--quiet"]) == 0
    before = {p.name: p.read_bytes() for p in (out / "params").iterdir()}
    rows = (lab / "blinks.csv").read_text().splitlines()
    head, first = rows[0], rows[1].split(",")
    cases = {"word": (head, 3, "abc", r"line 2: column 'start timestamp \[ns\]': 'abc' is not "
                                        "a number"),
             "order": (head, 4, "1", r"line 2: the blink ends before it starts")}
    for name, (header, k, value, message) in cases.items():
        bad = tmp_path / f"lab_{name}"
        shutil.copytree(lab, bad)
        cells = list(first)
        if value is not None:
            cells[k] = value
        (bad / "blinks.csv").write_text("\n".join([header, ",".join(cells)] + rows[2:]) + "\n")
        capsys.readouterr()
        assert main(["calibrate", str(bad), "-o", str(out), "--no-figures", "--quiet"]) == 1
        err = capsys.readouterr().err.strip()
        assert "\n" not in err and "blinks.csv" in err, err
        import re

        assert re.search(message, err), err
        assert {p.name: p.read_bytes() for p in (out / "params").iterdir()} == before
