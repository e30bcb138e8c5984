"""Column maps (``gazeshare import FILE --columns MAP.json``) on files written here in
the layouts of the three worked maps of docs/importers.md: an eye-head .mat struct array
(scipy.io.savemat v5, and h5py in MATLAB's v7.3 layout), an SRanipal CSV (semicolons,
.NET ticks, gaze vectors in the head, Unity 0..360 helmet Euler angles) and an
OptiTrack-style CSV (multi-row header, two rigid bodies), plus HDF5 and Parquet."""

import json

import numpy as np
import pandas as pd
import pytest
from scipy.spatial.transform import Rotation

from gazeshare.cli.main import main
from gazeshare.importers import detect_format, read_recordings
from gazeshare.errors import InputError

RATE = 250.0


def _ramp(t, t0, dur):
    x = np.clip((t - t0) / dur, 0, 1)
    return x**3 * (10 - 15 * x + 6 * x * x)


def _trials(n=8, seed=0):
    """Per-trial vectors: time from target onset (s), eye-in-head, head and gaze (deg)."""
    rng = np.random.default_rng(seed)
    amp = rng.choice([-1, 1], n) * rng.uniform(15, 60, n)
    pitch = rng.uniform(-10, 10, n)
    out = []
    for k in range(n):
        t = np.arange(-0.2, 1.2, 1 / RATE)
        gaze = amp[k] * _ramp(t, 0.18, 0.1)
        head = 0.6 * amp[k] * _ramp(t, 0.23, 0.45)
        gp = pitch[k] * _ramp(t, 0.18, 0.1)
        hp = 0.5 * pitch[k] * _ramp(t, 0.23, 0.45)
        out.append({"time": t, "eye": gaze - head, "head": head, "gaze": gaze,
                    "eye_v": gp - hp, "head_v": hp, "amp": amp[k], "pitch": pitch[k]})
    return out


MAT_MAP = {"format": "gazeshare.columns", "time_s": "trials.time",
           "eye_yaw_deg": "trials.eye", "head_yaw_deg": "trials.head",
           "eye_pitch_deg": "trials.eye_v", "head_pitch_deg": "trials.head_v"}


def _write_map(path, obj):
    path.write_text(json.dumps(obj))
    return path


def _write_mat73(path, trials):
    """MATLAB's v7.3 layout: a 512-byte header, then HDF5; a struct array is a group whose
    fields are (n x 1) datasets of object references to per-trial (1 x m) vectors."""
    import h5py

    with h5py.File(path, "w", userblock_size=512) as f:
        refs = f.create_group("#refs#")
        g = f.create_group("trials")
        g.attrs["MATLAB_class"] = np.bytes_("struct")
        for field in ("time", "eye", "head", "gaze", "eye_v", "head_v"):
            r = []
            for k, tr in enumerate(trials):
                d = refs.create_dataset(f"{field}_{k}", data=tr[field][None, :])
                d.attrs["MATLAB_class"] = np.bytes_("double")
                r.append(d.ref)
            g.create_dataset(field, data=np.array(r, dtype=h5py.ref_dtype)[:, None])
    with open(path, "r+b") as fh:
        head = b"MATLAB 7.3 MAT-file, Platform: GLNXA64, Created on: Tue Dec 15 2026 HDF5 schema 1.00 ."
        fh.write(head.ljust(116, b" ") + b"\x00" * 8 + b"\x00\x02IM")


def _check_trials(e, trials):
    assert len(e) == len(trials)
    assert e["trial"].tolist() == list(range(len(trials)))
    np.testing.assert_allclose(e["target_yaw_deg"], [t["amp"] for t in trials], atol=1.0)
    np.testing.assert_allclose(e["head_yaw_deg"], [0.6 * t["amp"] for t in trials], atol=1.5)
    np.testing.assert_allclose(e["target_pitch_deg"], [t["pitch"] for t in trials], atol=1.0)
    # time_s runs from the target onset: the shift starts 0.18 s after it
    np.testing.assert_allclose(e["latency_s"], 0.18, atol=0.03)
    assert np.isfinite(e["head_latency_s"]).sum() >= len(trials) - 1
    assert (e["head_latency_s"].dropna() > 0.02).all()


def test_mat_v5_struct_array(tmp_path):
    import scipy.io

    trials = _trials()
    rec = np.zeros((1, len(trials)), dtype=[(f, object) for f in ("time", "eye", "head", "gaze",
                                                                   "eye_v", "head_v")])
    for k, tr in enumerate(trials):
        for f in rec.dtype.names:
            rec[0, k][f] = tr[f][None, :]
    scipy.io.savemat(tmp_path / "s01.mat", {"trials": rec})
    m = _write_map(tmp_path / "map.json", MAT_MAP)
    r, e, info = read_recordings(tmp_path / "s01.mat", columns=m)
    _check_trials(e, trials)
    assert info["sources"][0]["head_reference"] == "world"
    assert set(r["trial"]) == set(range(len(trials)))


def test_a_mat_with_a_variable_twice_or_cut_short_is_refused(tmp_path):
    """loadmat keeps the last of two variables of one name, and reads a last variable that
    declares more bytes than follow as far as it goes: both are refused, naming the byte."""
    import scipy.io

    m = _write_map(tmp_path / "map.json", {"format": "gazeshare.columns", "time_s": "time",
                                           "eye_yaw_deg": "eye", "head_yaw_deg": "head"})
    t = np.arange(0, 2, 0.01)
    scipy.io.savemat(tmp_path / "a.mat", {"time": t, "eye": np.sin(t) * 10, "head": t * 0})
    scipy.io.savemat(tmp_path / "b.mat", {"time": t * 0.5})
    a = (tmp_path / "a.mat").read_bytes()
    (tmp_path / "dup.mat").write_bytes(a + (tmp_path / "b.mat").read_bytes()[128:])
    with pytest.raises(InputError, match=r"dup.mat: .*the variable 'time' appears twice \(at "
                       r"bytes 128 and \d+\)"):
        read_recordings(tmp_path / "dup.mat", columns=m)
    (tmp_path / "cut.mat").write_bytes(a[:-40])
    with pytest.raises(InputError, match=r"cut.mat: .*declares \d+ bytes but \d+ follow: the "
                       "file is cut short"):
        read_recordings(tmp_path / "cut.mat", columns=m)


def test_mat_v73_struct_array(tmp_path):
    trials = _trials(seed=1)
    _write_mat73(tmp_path / "s02.mat", trials)
    m = _write_map(tmp_path / "map.json", MAT_MAP)
    _, e, _ = read_recordings(tmp_path / "s02.mat", columns=m)
    _check_trials(e, trials)


def test_cell_array_and_scale_unit(tmp_path):
    """A cell array of per-trial vectors, milliseconds and radians converted by the map."""
    import scipy.io

    trials = _trials(n=5, seed=2)
    cell_t = np.empty((1, 5), dtype=object)
    cell_e = np.empty((1, 5), dtype=object)
    cell_h = np.empty((1, 5), dtype=object)
    for k, tr in enumerate(trials):
        cell_t[0, k] = tr["time"] * 1000
        cell_e[0, k] = np.radians(tr["eye"])
        cell_h[0, k] = tr["head"]
    scipy.io.savemat(tmp_path / "c.mat", {"data": {"t_ms": cell_t, "eye": cell_e,
                                                   "head": cell_h}})
    m = _write_map(tmp_path / "map.json", {
        "format": "gazeshare.columns", "time_s": {"column": "data.t_ms", "scale": 0.001},
        "eye_yaw_deg": {"column": "data.eye", "unit": "rad"}, "head_yaw_deg": "data.head"})
    _, e, _ = read_recordings(tmp_path / "c.mat", columns=m)
    assert len(e) == 5
    np.testing.assert_allclose(e["target_yaw_deg"], [t["amp"] for t in trials], atol=1.0)


def test_csv_trial_column_with_time_from_each_onset(tmp_path, capsys):
    """A flat CSV whose trial column cuts it into trials, each trial's time_s counted from
    its own onset: time restarts at each new trial id (only a step back within a trial is
    refused, with the two times as plain numbers)."""
    trials = _trials(n=4)
    df = pd.concat([pd.DataFrame({"t": tr["time"], "eye": tr["eye"], "head": tr["head"],
                                  "tr": k}) for k, tr in enumerate(trials)])
    df.to_csv(tmp_path / "s.csv", index=False)
    m = _write_map(tmp_path / "map.json", {"format": "gazeshare.columns", "time_s": "t",
                                           "eye_yaw_deg": "eye", "head_yaw_deg": "head",
                                           "trial": "tr"})
    _, e, _ = read_recordings(tmp_path / "s.csv", columns=m)
    assert sorted(e["trial"]) == [0, 1, 2, 3]
    np.testing.assert_allclose(e["target_yaw_deg"], [tr["amp"] for tr in trials], atol=1.0)
    df.iloc[10, 0] = -1.0  # back in time inside trial 0 (CSV line 12)
    df.to_csv(tmp_path / "s.csv", index=False)
    code = main(["import", str(tmp_path / "s.csv"), "--columns", str(m), "-o",
                 str(tmp_path / "o.csv"), "--quiet"])
    err = capsys.readouterr().err
    assert code == 1 and len(err.strip().splitlines()) == 1
    assert "line 12: time goes backwards (" in err and "np.float64" not in err


@pytest.mark.parametrize("time_scale, extra, message", [
    (1e-9, [], "samples 4e-12 s apart (2.5e+11 Hz, beyond 100000 Hz)"),
    (1.0, ["--rate", "1e12"], "a common rate of 1e+12 Hz (--rate) makes"),
], ids=["time-in-ns-read-as-s", "rate-beyond-the-samples"])
def test_absurd_sample_rates_are_one_line(tmp_path, capsys, time_scale, extra, message):
    """A time column whose samples are picoseconds apart, or a --rate far beyond the
    recording's samples: one line (was a numpy MemoryError traceback: the smoothing window
    or the common grid had billions of samples)."""
    tr = _trials(n=1)[0]
    pd.DataFrame({"t": tr["time"] * time_scale, "eye": tr["eye"], "head": tr["head"]}).to_csv(
        tmp_path / "s.csv", index=False)
    m = _write_map(tmp_path / "map.json", {"format": "gazeshare.columns", "time_s": "t",
                                           "eye_yaw_deg": "eye", "head_yaw_deg": "head"})
    code = main(["import", str(tmp_path / "s.csv"), "--columns", str(m), "-o",
                 str(tmp_path / "o.csv"), "--quiet", *extra])
    err = capsys.readouterr().err
    assert code == 1 and message in err and "Traceback" not in err
    assert len(err.strip().splitlines()) == 1 and not (tmp_path / "o.csv").exists()


def test_a_recording_given_twice_is_refused(tmp_path, capsys):
    """One file twice: its trials would become two blocks of one subject."""
    tr = _trials(n=1)[0]
    pd.DataFrame({"t": tr["time"], "eye": tr["eye"], "head": tr["head"]}).to_csv(
        tmp_path / "s.csv", index=False)
    m = _write_map(tmp_path / "map.json", {"format": "gazeshare.columns", "time_s": "t",
                                           "eye_yaw_deg": "eye", "head_yaw_deg": "head"})
    code = main(["import", str(tmp_path / "s.csv"), str(tmp_path / "s.csv"), "--columns",
                 str(m), "--subject", "s1", "-o", str(tmp_path / "o.csv"), "--quiet"])
    err = capsys.readouterr().err
    assert code == 1 and "s.csv: given twice" in err and len(err.strip().splitlines()) == 1
    assert not (tmp_path / "o.csv").exists()


def test_hdf5_continuous_and_parquet(tmp_path):
    import h5py

    trials = _trials(n=6, seed=3)
    t = np.concatenate([tr["time"] + 1.4 * k for k, tr in enumerate(trials)])
    base = np.cumsum([0] + [tr["gaze"][-1] for tr in trials[:-1]])
    hb = np.cumsum([0] + [tr["head"][-1] for tr in trials[:-1]])
    eye = np.concatenate([tr["eye"] + (b - h) for tr, b, h in zip(trials, base, hb)])
    head = np.concatenate([tr["head"] + h for tr, h in zip(trials, hb)])
    with h5py.File(tmp_path / "rec.h5", "w") as f:
        g = f.create_group("session")
        g["t"], g["eye"], g["head"] = t, eye, head
    m = _write_map(tmp_path / "map.json", {"format": "gazeshare.columns", "time_s": "session.t",
                                           "eye_yaw_deg": "session.eye",
                                           "head_yaw_deg": "session.head"})
    _, e, _ = read_recordings(tmp_path / "rec.h5", columns=m)
    np.testing.assert_allclose(e["target_yaw_deg"], [tr["amp"] for tr in trials], atol=1.0)
    pd.DataFrame({"t": t, "eye": eye, "head": head}).to_parquet(tmp_path / "rec.parquet")
    m2 = _write_map(tmp_path / "map2.json", {"format": "gazeshare.columns", "time_s": "t",
                                             "eye_yaw_deg": "eye", "head_yaw_deg": "head"})
    _, e2, _ = read_recordings(tmp_path / "rec.parquet", columns=m2)
    np.testing.assert_allclose(e2["target_yaw_deg"], e["target_yaw_deg"], atol=1e-6)


SRANIPAL_MAP = {
    "format": "gazeshare.columns", "delimiter": ";",
    "time_s": {"column": "Timestamp", "scale": 1e-7},
    "eye_direction": {"x": "GazeDirection.x", "y": "GazeDirection.y", "z": "GazeDirection.z",
                      "axes": ["left", "up", "forward"]},
    "head_euler_deg": {"yaw": "HeadRot.y", "pitch": "HeadRot.x", "roll": "HeadRot.z",
                       "order": "YXZ", "yaw_positive": "right", "pitch_positive": "down",
                       "roll_positive": "left"},
}


def _sranipal(tmp_path, trials):
    t = np.concatenate([tr["time"] + 1.4 * k for k, tr in enumerate(trials)])
    gy = np.concatenate([tr["gaze"] + 0 for tr in trials])
    hy = np.concatenate([tr["head"] for tr in trials])
    hp = np.concatenate([tr["head_v"] for tr in trials])
    ey, ep = gy - hy, np.concatenate([tr["eye_v"] for tr in trials])
    # eye direction in the head: +x left (SRanipal), +y up, +z forward
    ey_r, ep_r = np.radians(ey), np.radians(ep)
    d = np.stack([np.cos(ep_r) * np.sin(ey_r), np.sin(ep_r), np.cos(ep_r) * np.cos(ey_r)], 1)
    # the helmet in Unity: left-handed, yaw positive right, pitch positive down, 0..360
    r = Rotation.from_euler("YX", np.stack([hy, -hp], 1), degrees=True)  # +Y up, +X left
    yxz = r.as_euler("YXZ", degrees=True)  # right-handed = Unity with yaw and roll negated
    unity = np.stack([yxz[:, 1], -yxz[:, 0], -yxz[:, 2]], 1) % 360.0  # Unity x, y, z
    ticks = 638_000_000_000_000_000 + np.round(t * 1e7).astype(np.int64)
    df = pd.DataFrame({"Timestamp": ticks, "GazeDirection.x": d[:, 0],
                       "GazeDirection.y": d[:, 1], "GazeDirection.z": d[:, 2],
                       "HeadRot.x": unity[:, 0], "HeadRot.y": unity[:, 1],
                       "HeadRot.z": unity[:, 2]})
    path = tmp_path / "vive.csv"
    df.to_csv(path, sep=";", index=False)
    return path, t, hy, hp


def test_sranipal_csv(tmp_path):
    trials = _trials(n=6, seed=4)
    path, t, hy, hp = _sranipal(tmp_path, trials)
    m = _write_map(tmp_path / "sranipal.json", SRANIPAL_MAP)
    r, e, info = read_recordings(path, columns=m, segment=False)
    ts = r["time_s"].to_numpy() + t[0]
    np.testing.assert_allclose(r["head_yaw_deg"], np.interp(ts, t, hy), atol=0.05)
    np.testing.assert_allclose(r["head_pitch_deg"], np.interp(ts, t, hp), atol=0.05)
    assert r["time_s"].iloc[1] == pytest.approx(1 / RATE, abs=1e-6)  # ticks kept exact
    assert any("wrapped" in n for n in info["sources"][0]["notes"])
    _, e, _ = read_recordings(path, columns=m)
    # each shift out and, at the next trial's start, the jump back to straight ahead
    amp = np.array([tr["amp"] for tr in trials])
    np.testing.assert_allclose(e["target_yaw_deg"][::2], amp, atol=1.0)
    np.testing.assert_allclose(e["target_yaw_deg"][1::2], -amp[:-1], atol=1.0)
    np.testing.assert_allclose(e["head_yaw_deg"][::2], 0.6 * amp, atol=1.5)


def test_optitrack_csv_two_rigid_bodies(tmp_path):
    """OptiTrack-style export: metadata line, rigid-body names, 'Rotation', axis letters;
    Y up, Euler in degrees (order given in the map); head on torso from the two bodies."""
    n = 600
    t = np.arange(n) / 120.0
    torso_yaw = 20 * _ramp(t, 2.0, 0.6)
    head_yaw = torso_yaw + 30 * _ramp(t, 1.0, 0.4)
    head_pitch = 10 * _ramp(t, 1.0, 0.4)
    rt = Rotation.from_euler("YX", np.stack([torso_yaw, 0 * t], 1), degrees=True)
    rh = Rotation.from_euler("YX", np.stack([head_yaw, -head_pitch], 1), degrees=True)
    eh = rh.as_euler("YXZ", degrees=True)
    et = rt.as_euler("YXZ", degrees=True)
    lines = ["Format Version,1.23,Take Name,take1,Export Frame Rate,120", "",
             ",,Rigid Body,Rigid Body,Rigid Body,Rigid Body,Rigid Body,Rigid Body",
             ",,Head,,,Torso,,", ",,Rotation,,,Rotation,,",
             "Frame,Time (Seconds),X,Y,Z,X,Y,Z"]
    for k in range(n):
        lines.append(f"{k},{t[k]:.6f},{eh[k, 1]:.5f},{eh[k, 0]:.5f},{eh[k, 2]:.5f},"
                     f"{et[k, 1]:.5f},{et[k, 0]:.5f},{et[k, 2]:.5f}")
    path = tmp_path / "take1.csv"
    path.write_text("\n".join(lines) + "\n")
    m = _write_map(tmp_path / "optitrack.json", {
        "format": "gazeshare.columns", "header_rows": [4, 5, 6],
        "time_s": "Time (Seconds)",
        "head_euler_deg": {"yaw": "Head/Rotation/Y", "pitch": "Head/Rotation/X",
                           "roll": "Head/Rotation/Z", "order": "YXZ",
                           "yaw_positive": "left", "pitch_positive": "down"},
        "torso_euler_deg": {"yaw": "Torso/Rotation/Y", "pitch": "Torso/Rotation/X",
                            "roll": "Torso/Rotation/Z", "order": "YXZ",
                            "yaw_positive": "left", "pitch_positive": "down"}})
    r, _, info = read_recordings(path, columns=m, segment=False)
    np.testing.assert_allclose(r["head_yaw_deg"], head_yaw - torso_yaw, atol=0.3)
    np.testing.assert_allclose(r["torso_yaw_deg"], torso_yaw, atol=0.05)
    np.testing.assert_allclose(r["head_pitch_deg"], head_pitch, atol=0.3)
    assert info["head_reference"] == "torso"


@pytest.mark.parametrize("mutate, message", [
    (lambda m: m.update(eye_yaw_deg="trials.nope"), "map key 'eye_yaw_deg': no column or variable 'trials.nope'"),
    (lambda m: m.update(format="columns"), "format: must be \"gazeshare.columns\""),
    (lambda m: m.update(head_yaw="x"), "head_yaw: unknown key (did you mean head_yaw_deg?)"),
    (lambda m: m.update(eye_yaw_deg={"column": "trials.eye", "unit": "grad"}), "eye_yaw_deg.unit"),
    (lambda m: m.update(head_euler_deg={"yaw": "a", "pitch": "b", "order": "ZXZ"}), "head_euler_deg.order"),
    (lambda m: m.update(eye_yaw_deg={"column": "trials.eye", "scale": 0}),
     "eye_yaw_deg.scale: must not be 0"),
    (lambda m: m.update(head_yaw_deg="trials.eye"),
     "head_yaw_deg: reads the column 'trials.eye' that eye_yaw_deg reads"),
    (lambda m: m.update(eye_yaw_deg={"column": "trials.eye", "scale": 1e300}),
     "map key 'eye_yaw_deg': column 'trials.eye' gives"),
], ids=["missing-variable", "format", "unknown-key", "unit", "order", "scale-zero",
        "one-column-two-channels", "scale-beyond-angles"])
def test_map_errors_name_file_and_key(tmp_path, mutate, message, capsys):
    import scipy.io

    trials = _trials(n=2)
    rec = np.zeros((1, 2), dtype=[(f, object) for f in ("time", "eye", "head", "eye_v", "head_v")])
    for k, tr in enumerate(trials):
        for f in rec.dtype.names:
            rec[0, k][f] = tr[f]
    scipy.io.savemat(tmp_path / "s.mat", {"trials": rec})
    mp = dict(MAT_MAP)
    mutate(mp)
    m = _write_map(tmp_path / "map.json", mp)
    code = main(["import", str(tmp_path / "s.mat"), "--columns", str(m), "-o",
                 str(tmp_path / "o.csv")])
    err = capsys.readouterr().err
    assert code == 1 and message in err and "Traceback" not in err
    assert str(tmp_path) in err
    assert len(err.strip().splitlines()) == 1


def test_detection_message_is_deterministic_and_names_mat(tmp_path):
    import scipy.io

    scipy.io.savemat(tmp_path / "x.mat", {"a": np.zeros(3)})
    msgs = set()
    for _ in range(3):
        with pytest.raises(InputError) as exc:
            detect_format(tmp_path / "x.mat")
        msgs.add(str(exc.value))
    (msg,) = msgs
    assert "MATLAB .mat (v5)" in msg and "--columns MAP.json" in msg
    weird = tmp_path / "w.csv"
    weird.write_text("zeta,alpha,mid\n1,2,3\n")
    with pytest.raises(InputError, match=r"header zeta, alpha, mid, .*--columns MAP.json"):
        detect_format(weird)


def test_long_recording_is_segmented_in_pieces(tmp_path, monkeypatch):
    """Pieces (with margins) give the same trials as one pass over the whole recording."""
    from gazeshare.importers import _read

    trials = _trials(n=40, seed=5)
    t = np.concatenate([tr["time"] + 1.4 * k for k, tr in enumerate(trials)])
    eye = np.concatenate([tr["eye"] for tr in trials])
    head = np.concatenate([tr["head"] for tr in trials])
    pd.DataFrame({"t": t, "eye": eye, "head": head}).to_parquet(tmp_path / "long.parquet")
    m = _write_map(tmp_path / "m.json", {"format": "gazeshare.columns", "time_s": "t",
                                         "eye_yaw_deg": "eye", "head_yaw_deg": "head"})
    _, whole, _ = read_recordings(tmp_path / "long.parquet", columns=m)
    monkeypatch.setattr(_read, "_PIECE_S", 12.0)
    r, pieces, info = read_recordings(tmp_path / "long.parquet", columns=m)
    assert len(pieces) == len(whole) == 79  # 40 shifts out, 39 back
    assert pieces["trial"].tolist() == list(range(len(pieces)))
    np.testing.assert_allclose(pieces["onset_s"], whole["onset_s"], atol=1e-6)
    np.testing.assert_allclose(pieces["target_yaw_deg"], whole["target_yaw_deg"], atol=1e-6)
    assert sorted(r["trial"].unique()) == list(range(len(pieces)))
    assert info["sources"][0]["segmentation_used"]["trials"] == len(pieces)


def test_map_without_time_is_an_endpoint_table(tmp_path):
    """No time_s: one row per trial (tab-separated here); targets beyond +-90 pitch dropped."""
    pd.DataFrame({"id": ["p1", "p1", "p2"], "tgt": [40.0, -20.0, 10.0], "tgt_v": [5.0, 95.0, 0.0],
                  "eyeH": [20.0, -15.0, 10.0], "headH": [20.0, -5.0, 0.0]}).to_csv(
        tmp_path / "ends.tsv", sep="\t", index=False)
    m = _write_map(tmp_path / "m.json", {
        "format": "gazeshare.columns", "subject": "id", "target_yaw_deg": "tgt",
        "target_pitch_deg": "tgt_v", "eye_yaw_deg": "eyeH", "head_yaw_deg": "headH"})
    _, e, info = read_recordings(tmp_path / "ends.tsv", columns=m)
    assert e["subject"].tolist() == ["p1", "p2"] and e["target_yaw_deg"].tolist() == [40.0, 10.0]
    assert any("1 rows left out" in n for n in info["sources"][0]["notes"])
    bad = _write_map(tmp_path / "bad.json", {"format": "gazeshare.columns", "time_s": "t",
                                             "subject": "id", "eye_yaw_deg": "eyeH"})
    with pytest.raises(InputError, match="bad.json: subject: is read only from a map without"):
        read_recordings(tmp_path / "ends.tsv", columns=bad)


def test_an_endpoint_map_writes_one_checked_table(tmp_path, capsys):
    """A map without time_s gives one row per trial and no recording: ``-o`` is that
    endpoint table, checked as calibrate checks it before anything is written (an age of
    -5, a trial given twice, an empty subject: one line, no file)."""
    m = _write_map(tmp_path / "m.json", {
        "format": "gazeshare.columns", "subject": "S", "trial": "TR", "target_yaw_deg": "TY",
        "target_pitch_deg": "TP", "eye_yaw_deg": "EY", "head_yaw_deg": "HY",
        "age_years": "AGE"})
    good = pd.DataFrame({"S": ["a", "a", "b"], "TR": [1, 2, 1], "TY": [30, 40, 50],
                         "TP": [0, 0, 0], "EY": [20, 25, 28], "HY": [10, 15, 22],
                         "AGE": [25, 25, 30]})
    good.to_csv(tmp_path / "good.csv", index=False)
    out = tmp_path / "out.csv"
    assert main(["import", str(tmp_path / "good.csv"), "--columns", str(m), "-o", str(out),
                 "--quiet"]) == 0
    assert len(pd.read_csv(out)) == 3 and not (tmp_path / "out.endpoints.csv").exists()
    for bad, message in ((good.assign(AGE=[-5, 25, 30]), "column age_years: -5 is not an age"),
                         (good.assign(TR=[1, 1, 1]), "appears twice"),
                         (good.assign(S=["a", None, "b"]), "map key 'subject': row 2 is empty")):
        bad.to_csv(tmp_path / "bad.csv", index=False)
        assert main(["import", str(tmp_path / "bad.csv"), "--columns", str(m), "-o",
                     str(tmp_path / "bad_out.csv"), "--quiet"]) == 1
        err = capsys.readouterr().err.strip()
        assert message in err and "\n" not in err
        assert not list(tmp_path.glob("bad_out*"))


def test_a_target_mapped_in_a_continuous_recording_is_refused(tmp_path):
    """Without trials the targets come from the shifts found: a mapped target would be
    dropped unseen."""
    t = np.arange(0, 4, 0.01)
    pd.DataFrame({"t": t, "eye": np.sin(t) * 10, "head": t * 0, "tgt": 99.0}).to_csv(
        tmp_path / "rec.csv", index=False)
    m = _write_map(tmp_path / "m.json", {"format": "gazeshare.columns", "time_s": "t",
                                         "eye_yaw_deg": "eye", "head_yaw_deg": "head",
                                         "target_yaw_deg": "tgt"})
    with pytest.raises(InputError, match=r"rec.csv: map key 'target_yaw_deg': a continuous "
                       "recording .* has no targets of its own"):
        read_recordings(tmp_path / "rec.csv", columns=m)


def test_several_files_of_one_subject_are_blocks_with_unique_trials(tmp_path, capsys):
    """Six-block labs: one continuous file per block, the same subject; the trial ids run on
    across the files and each trial keeps its file in the ``block`` column."""
    m = _write_map(tmp_path / "map.json", {"format": "gazeshare.columns", "time_s": "t",
                                           "eye_yaw_deg": "eye", "head_yaw_deg": "head"})
    paths = []
    for b in range(2):
        trials = _trials(n=4, seed=10 + b)
        t = np.concatenate([tr["time"] + 1.4 * k for k, tr in enumerate(trials)])
        base = np.cumsum([0] + [tr["gaze"][-1] for tr in trials[:-1]])
        hb = np.cumsum([0] + [tr["head"][-1] for tr in trials[:-1]])
        eye = np.concatenate([tr["eye"] + (g - h) for tr, g, h in zip(trials, base, hb)])
        head = np.concatenate([tr["head"] + h for tr, h in zip(trials, hb)])
        paths.append(tmp_path / f"A{b + 1}.csv")
        pd.DataFrame({"t": t, "eye": eye, "head": head}).to_csv(paths[-1], index=False)
    out = tmp_path / "p1.csv"
    assert main(["import", *map(str, paths), "--columns", str(m), "--subject", "p1",
                 "-o", str(out)]) == 0
    ends = pd.read_csv(tmp_path / "p1.endpoints.csv")
    assert ends["trial"].is_unique and set(ends["block"]) == {"A1", "A2"}
    assert (ends.groupby("block")["trial"].min().sort_index().to_numpy()[1]
            > ends.loc[ends["block"] == "A1", "trial"].max())
    rec = pd.read_csv(out)
    assert set(rec["block"]) == {"A1", "A2"}
    assert set(zip(rec["block"], rec["trial"])) == set(zip(ends["block"], ends["trial"]))
    # what calibrate checks first: the table's trials are unique within the subject
    from gazeshare.fitting._tables import check_table

    clean, _ = check_table(ends, "p1.endpoints.csv")
    assert len(clean) == len(ends) and "block_trial" not in clean.columns


@pytest.mark.parametrize("layout", ["struct", "plain", "cell", "compressed", "v7.3",
                                    "hdf5", "parquet"])
def test_boolean_angles_are_refused(tmp_path, layout, capsys):
    """Angles must be numbers: a MATLAB logical array (loadmat reads it as uint8 0/1, the
    file's array flags say logical), an HDF5 or Parquet boolean column: one line each."""
    import h5py
    import scipy.io

    trials = _trials(n=3)
    out = tmp_path / "f.parquet" if layout == "parquet" else tmp_path / "f.mat"
    mp = {"format": "gazeshare.columns", "time_s": "t", "eye_yaw_deg": "eye",
          "head_yaw_deg": "head"}
    flat = {"t": np.concatenate([tr["time"] + 1.4 * k for k, tr in enumerate(trials)]),
            "eye": np.concatenate([tr["eye"] for tr in trials]) > 0,
            "head": np.concatenate([tr["head"] for tr in trials])}
    if layout == "struct":
        rec = np.zeros((1, 3), dtype=[(f, object) for f in ("time", "eye", "head")])
        for k, tr in enumerate(trials):
            rec[0, k]["time"], rec[0, k]["eye"] = tr["time"], tr["eye"] > 0
            rec[0, k]["head"] = tr["head"]
        scipy.io.savemat(out, {"trials": rec})
        mp = {"format": "gazeshare.columns", "time_s": "trials.time",
              "eye_yaw_deg": "trials.eye", "head_yaw_deg": "trials.head"}
    elif layout == "cell":
        cells = {f: np.empty((1, 3), dtype=object) for f in ("t", "eye", "head")}
        for k, tr in enumerate(trials):
            cells["t"][0, k], cells["eye"][0, k] = tr["time"], tr["eye"]
            cells["head"][0, k] = tr["head"] > 0
        scipy.io.savemat(out, {"data": cells})
        mp = {"format": "gazeshare.columns", "time_s": "data.t", "eye_yaw_deg": "data.eye",
              "head_yaw_deg": "data.head"}
    elif layout in ("plain", "compressed"):
        scipy.io.savemat(out, flat, do_compression=layout == "compressed")
    elif layout == "parquet":
        pd.DataFrame(flat).to_parquet(out)
    else:
        with h5py.File(out, "w", userblock_size=512 if layout == "v7.3" else 0) as f:
            for name, v in flat.items():
                d = f.create_dataset(name, data=v.astype(np.uint8) if layout == "v7.3" and
                                     v.dtype == bool else v)
                if layout == "v7.3":
                    d.attrs["MATLAB_class"] = np.bytes_("logical" if v.dtype == bool
                                                        else "double")
    m = _write_map(tmp_path / "map.json", mp)
    code = main(["import", str(out), "--columns", str(m), "-o", str(tmp_path / "o.csv"),
                 "--quiet"])
    err = capsys.readouterr().err.strip()
    assert code == 1 and len(err.splitlines()) == 1, err
    assert "booleans" in err and ("eye" in err or "head" in err), err
    assert not (tmp_path / "o.csv").exists()


@pytest.mark.parametrize("compressed", [False, True])
@pytest.mark.parametrize("code", [0, 14, 25, 0x8000])
def test_number_array_of_a_non_number_type_is_refused(tmp_path, compressed, code, capsys):
    """A damaged .mat whose number array claims a data type that is not a number type (an
    array, an unused code) crashes scipy's reader outright; the import refuses it first, in
    one line naming the variable and the byte."""
    import struct
    import zlib

    import scipy.io

    trials = _trials(n=3)
    t = np.concatenate([tr["time"] + 1.4 * k for k, tr in enumerate(trials)])
    eye = np.concatenate([tr["eye"] for tr in trials])
    head = np.concatenate([tr["head"] for tr in trials])
    out = tmp_path / "d.mat"
    scipy.io.savemat(out, {"t": t, "eye": eye, "head": head}, do_compression=compressed)
    data = bytearray(out.read_bytes())
    if compressed:  # the variables are compressed one by one: find eye's, patch, re-pack
        pos = 128
        while True:
            size = struct.unpack_from("<I", data, pos + 4)[0]
            body = bytearray(zlib.decompress(bytes(data[pos + 8:pos + 8 + size])))
            at = body.find(eye.tobytes())
            if at >= 0:
                break
            pos += 8 + size
        struct.pack_into("<I", body, at - 8, code)
        packed = zlib.compress(bytes(body))
        data[pos:pos + 8 + size] = struct.pack("<II", 15, len(packed)) + packed
    else:
        struct.pack_into("<I", data, data.find(eye.tobytes()) - 8, code)
    out.write_bytes(bytes(data))
    m = _write_map(tmp_path / "map.json", {"format": "gazeshare.columns", "time_s": "t",
                                           "eye_yaw_deg": "eye", "head_yaw_deg": "head"})
    rc = main(["import", str(out), "--columns", str(m), "-o", str(tmp_path / "o.csv"),
               "--quiet"])
    err = capsys.readouterr().err.strip()
    assert rc == 1 and len(err.splitlines()) == 1, err
    assert "d.mat" in err and "'eye'" in err and f"type code {code}," in err, err
    assert "byte" in err and "not a number type" in err, err
    assert not (tmp_path / "o.csv").exists()


def test_uint8_angles_are_numbers(tmp_path):
    """A uint8 vector that is not logical is read as the numbers it holds."""
    import scipy.io

    trials = _trials(n=3)
    t = np.concatenate([tr["time"] + 1.4 * k for k, tr in enumerate(trials)])
    head = np.concatenate([tr["head"] for tr in trials])
    eye = np.concatenate([tr["eye"] for tr in trials])
    scipy.io.savemat(tmp_path / "u.mat", {"t": t, "eye": eye,
                                          "head": np.clip(head + 100, 0, 255).astype(np.uint8)})
    m = _write_map(tmp_path / "map.json", {
        "format": "gazeshare.columns", "time_s": "t", "eye_yaw_deg": "eye",
        "head_yaw_deg": {"column": "head", "offset": -100}})
    r, _, _ = read_recordings(tmp_path / "u.mat", columns=m, segment=False)
    assert r["head_yaw_deg"].round().nunique() > 10


def test_text_angles_in_a_mat_are_refused(tmp_path, capsys):
    """A MATLAB char matrix of number-like rows is text, not numbers (a typed file says
    what it holds; only CSV cells are parsed)."""
    import scipy.io

    trials = _trials(n=3)
    t = np.concatenate([tr["time"] + 1.4 * k for k, tr in enumerate(trials)])
    eye = np.concatenate([tr["eye"] for tr in trials])
    head = np.char.mod("%8.3f", np.concatenate([tr["head"] for tr in trials]))
    scipy.io.savemat(tmp_path / "c.mat", {"t": t, "eye": eye, "head": head})
    m = _write_map(tmp_path / "map.json", {"format": "gazeshare.columns", "time_s": "t",
                                           "eye_yaw_deg": "eye", "head_yaw_deg": "head"})
    assert main(["import", str(tmp_path / "c.mat"), "--columns", str(m), "-o",
                 str(tmp_path / "o.csv"), "--quiet"]) == 1
    assert "'head' holds text (a MATLAB char array), expected numbers" in \
        capsys.readouterr().err


def test_an_infinite_value_is_named_as_a_plain_number():
    """The message shows ``inf``, not numpy's ``np.float64(inf)``."""
    from gazeshare._io import numeric_values

    with pytest.raises(InputError, match=r"^x: value 2 is -inf, expected finite numbers$"):
        numeric_values(np.array([1.0, -np.inf]), "x")


def test_a_header_of_millions_of_cells_is_read_in_linear_time(tmp_path, capsys):
    """A header line of 2 million cells (was quadratic: a hang of hours)."""
    import time

    (tmp_path / "r.csv").write_text("t,e,h" + ",x" * 2_000_000 + "\n0,1,2\n")
    m = _write_map(tmp_path / "map.json", {"format": "gazeshare.columns", "time_s": "t",
                                           "eye_yaw_deg": "e", "head_yaw_deg": "h"})
    t0 = time.monotonic()
    code = main(["import", str(tmp_path / "r.csv"), "--columns", str(m), "-o",
                 str(tmp_path / "o.csv"), "--quiet"])
    assert time.monotonic() - t0 < 30
    err = capsys.readouterr().err
    assert code == 1 and "fewer than 2 samples" in err and len(err.strip().splitlines()) == 1


@pytest.mark.parametrize("special", ["fifo", "device"])
def test_a_special_file_read_through_a_map_is_named_for_what_it_is(tmp_path, capsys, special):
    import os

    target = tmp_path / "r.csv"
    os.mkfifo(target) if special == "fifo" else target.symlink_to("/dev/zero")
    m = _write_map(tmp_path / "map.json", {"format": "gazeshare.columns", "time_s": "t",
                                           "eye_yaw_deg": "e", "head_yaw_deg": "h"})
    code = main(["import", str(target), "--columns", str(m), "-o", str(tmp_path / "o.csv"),
                 "--quiet"])
    err = capsys.readouterr().err
    said = "a FIFO (named pipe)" if special == "fifo" else "a character device"
    assert code == 1 and f"r.csv: cannot read: is {said}" in err and "no such file" not in err


def test_a_trial_id_in_two_runs_is_refused(tmp_path, capsys):
    """Trial ids 0, 1, 0 in a flat CSV: each run is cut as a trial, so trial 0 was
    written twice to the endpoint table (exit 0)."""
    trials = _trials(n=3)
    df = pd.concat([pd.DataFrame({"t": tr["time"], "eye": tr["eye"], "head": tr["head"],
                                  "tr": k % 2}) for k, tr in enumerate(trials)])
    df.to_csv(tmp_path / "s.csv", index=False)
    m = _write_map(tmp_path / "map.json", {"format": "gazeshare.columns", "time_s": "t",
                                           "eye_yaw_deg": "eye", "head_yaw_deg": "head",
                                           "trial": "tr"})
    code = main(["import", str(tmp_path / "s.csv"), "--columns", str(m), "-o",
                 str(tmp_path / "o.csv"), "--quiet"])
    err = capsys.readouterr().err
    n = len(trials[0]["time"])
    assert code == 1 and len(err.strip().splitlines()) == 1
    assert f"map key 'trial': lines 2 and {2 + 2 * n}: trial 0 starts twice" in err
    assert not (tmp_path / "o.csv").exists()
