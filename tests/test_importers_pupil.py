"""Pupil Labs readers: the real Invisible export as it is, hand-made Neon and Core
files with known angles, case-insensitive columns and malformed input."""

from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from gazeshare.importers import detect_format, read_neon, read_pupil_core
from gazeshare.errors import InputError

DATA = Path(__file__).parent / "data" / "importers" / "pupil_invisible_trampoline_01"


@pytest.fixture(scope="module")
def invisible():
    return read_neon(DATA)


def test_invisible_real_export(invisible):
    eye, head = invisible.streams
    assert (eye.name, head.name) == ("eye", "head")
    assert len(eye.time_s) == 8567 and len(head.time_s) == 8346
    assert eye.rate_hz == pytest.approx(249, abs=2) and head.rate_hz == pytest.approx(197, abs=2)
    # the IMU starts 0.86 s after the first gaze sample (both UTC ns)
    assert head.time_s[0] == pytest.approx(0.860258, abs=1e-6)
    assert invisible.head_reference == "world"
    g = pd.read_csv(DATA / "gaze.csv")
    in_blink = g["blink id"].notna().to_numpy()
    assert np.isnan(eye.angles["eye_yaw_deg"]).sum() == in_blink.sum() == 2376
    # azimuth is positive to the right in Pupil's convention, yaw positive left in ours
    ok = ~in_blink
    np.testing.assert_allclose(eye.angles["eye_yaw_deg"][ok], -g["azimuth [deg]"].to_numpy()[ok])
    np.testing.assert_allclose(eye.angles["eye_pitch_deg"][ok], g["elevation [deg]"].to_numpy()[ok])
    # the first sample: gaze x 284 px of a 1088 px image (left of centre) -> looks left
    assert eye.angles["eye_yaw_deg"][0] > 15
    # eye-in-head stays within the oculomotor range
    assert np.nanmax(np.abs(eye.angles["eye_yaw_deg"])) < 50
    # Invisible exports no yaw: head yaw comes from the gyro and the notes say so
    assert any("integrated from the gyro" in n for n in invisible.notes)
    assert np.isfinite(head.angles["head_yaw_deg"]).all()
    # somersaults: the IMU pitch runs over +-180; the head's forward axis stays within
    # +-90 and the head's tilt says when it was upside down (left out by the segmentation)
    hp = head.angles["head_pitch_deg"]
    assert np.nanmax(np.abs(hp)) <= 90.0
    raw_pitch = pd.read_csv(DATA / "imu.csv")["pitch [deg]"]
    inverted = np.abs(raw_pitch.to_numpy()) > 100
    assert inverted.any() and (head.angles["tilt_deg"][inverted] > 90).all()
    steps = np.abs(np.diff(hp))
    assert np.quantile(steps, 0.999) < 30


def _neon_files(tmp_path, *, n=500, upper=False, yaw=True, radians=False):
    t = 1_650_000_000_000_000_000 + (np.arange(n) * 4e6).astype(np.int64)
    az = 20 * np.sin(np.linspace(0, 6, n))
    el = 10 * np.cos(np.linspace(0, 6, n))
    if radians:
        az, el = np.radians(az), np.radians(el)
    gaze = pd.DataFrame(
        {
            "section id": "s",
            "recording id": "r",
            "timestamp [ns]": t,
            "gaze x [px]": 1.0,
            "gaze y [px]": 1.0,
            "worn": 1,
            "fixation id": "",
            "blink id": "",
            "azimuth [deg]": az,
            "elevation [deg]": el,
        }
    )
    ti = t[::2] + 1_000_000
    imu = pd.DataFrame(
        {
            "section id": "s",
            "recording id": "r",
            "timestamp [ns]": ti,
            "gyro x [deg/s]": 0.0,
            "gyro y [deg/s]": 0.0,
            "gyro z [deg/s]": 0.0,
            "roll [deg]": 0.0,
            "pitch [deg]": np.linspace(-5, 5, len(ti)),
            "yaw [deg]": (np.linspace(170, 200, len(ti)) + 180) % 360 - 180 if yaw else np.nan,
        }
    )
    if upper:
        gaze.columns = [c.title() for c in gaze.columns]
        imu.columns = [c.upper() for c in imu.columns]
    gaze.to_csv(tmp_path / "gaze.csv", index=False)
    imu.to_csv(tmp_path / "imu.csv", index=False)
    return az, el


@pytest.mark.parametrize("upper", [False, True], ids=["lower-case", "other-case"])
def test_neon_hand_made_known_angles(tmp_path, upper):
    az, el = _neon_files(tmp_path, upper=upper)
    assert detect_format(tmp_path / "gaze.csv") == ("neon", "gaze")
    assert detect_format(tmp_path / "imu.csv") == ("neon", "imu")
    rec = read_neon(tmp_path / "gaze.csv")
    eye, head = rec.streams
    np.testing.assert_allclose(eye.angles["eye_yaw_deg"], -az)
    np.testing.assert_allclose(eye.angles["eye_pitch_deg"], el)
    # yaw column wraps through 180/-180 in the file and is unwrapped here
    np.testing.assert_allclose(
        head.angles["head_yaw_deg"], np.linspace(170, 200, len(head.time_s)), atol=1e-9
    )
    np.testing.assert_allclose(head.time_s[0], 0.001)


def test_neon_gyro_yaw_when_no_yaw_column(tmp_path):
    _neon_files(tmp_path, yaw=False)
    imu = pd.read_csv(tmp_path / "imu.csv")
    # turning LEFT: the IMU frame is x right, y down, z forward, so left is -y rotation
    imu["gyro y [deg/s]"] = -30.0
    imu["pitch [deg]"] = 0.0
    imu.to_csv(tmp_path / "imu.csv", index=False)
    head = read_neon(tmp_path).streams[1]
    t = head.time_s - head.time_s[0]
    np.testing.assert_allclose(head.angles["head_yaw_deg"], 30.0 * t, atol=1e-6)


def _core_files(tmp_path, yaw, pitch, head_yaw):
    n = len(yaw)
    t = 1000.0 + np.arange(n) / 120
    # camera frame x right, y down, z forward
    y_r, p_r = np.radians(yaw), np.radians(pitch)
    v = np.stack([-np.sin(y_r) * np.cos(p_r), -np.sin(p_r), np.cos(y_r) * np.cos(p_r)], 1)
    gaze = pd.DataFrame(
        {
            "gaze_timestamp": t,
            "world_index": np.arange(n),
            "confidence": 0.95,
            "norm_pos_x": 0.5,
            "norm_pos_y": 0.5,
            **{f"gaze_normal0_{a}": v[:, i] for i, a in enumerate("xyz")},
            **{f"gaze_normal1_{a}": v[:, i] for i, a in enumerate("xyz")},
        }
    )
    gaze.loc[3, "confidence"] = 0.2
    gaze.to_csv(tmp_path / "gaze_positions.csv", index=False)
    # a head turn to the left is a rotation about the camera's -y (up) axis
    rot = np.zeros((n, 3))
    rot[:, 1] = -np.radians(head_yaw)
    pd.DataFrame(
        {
            "timestamp": t,
            "rotation_x": rot[:, 0],
            "rotation_y": rot[:, 1],
            "rotation_z": rot[:, 2],
            "translation_x": 0.0,
            "translation_y": 0.0,
            "translation_z": 0.0,
        }
    ).to_csv(tmp_path / "head_pose_tracker_poses.csv", index=False)


def test_pupil_core_hand_made_known_angles(tmp_path):
    yaw = np.linspace(-20, 25, 50)
    pitch = np.linspace(10, -15, 50)
    head_yaw = np.linspace(0, 30, 50)
    _core_files(tmp_path, yaw, pitch, head_yaw)
    assert detect_format(tmp_path) == ("pupil-core", "folder")
    rec = read_pupil_core(tmp_path)
    eye, head = rec.streams
    ok = np.ones(50, bool)
    ok[3] = False  # low confidence
    assert np.isnan(eye.angles["eye_yaw_deg"][3])
    np.testing.assert_allclose(eye.angles["eye_yaw_deg"][ok], yaw[ok], atol=1e-9)
    np.testing.assert_allclose(eye.angles["eye_pitch_deg"][ok], pitch[ok], atol=1e-9)
    np.testing.assert_allclose(head.angles["head_yaw_deg"], head_yaw, atol=1e-9)
    np.testing.assert_allclose(head.angles["head_pitch_deg"], 0, atol=1e-9)


@pytest.mark.parametrize(
    "damage,message",
    [
        pytest.param(
            "semicolons", "line 1: fields are separated by semicolons", id="wrong-delimiter"
        ),
        pytest.param("truncate", r"line 501: row has \d+ of 10 fields.*truncated", id="truncated"),
        pytest.param("header-only", "no data rows", id="empty-stream"),
        pytest.param("empty", "file is empty", id="empty-file"),
        pytest.param(
            "text", r"line 12: column 'azimuth \[deg\]': 'oops' is not a number", id="not-a-number"
        ),
        pytest.param("no-azimuth", "no column 'azimuth", id="missing-column"),
        pytest.param(
            "backwards",
            "line 7: column 'timestamp \\[ns\\]': timestamp goes backwards",
            id="time-backwards",
        ),
        pytest.param("twin-column", r"line 1: columns 'azimuth \[deg\]' and 'AZIMUTH \[deg\]' "
                     "are one column", id="column-twice-in-another-case"),
        pytest.param("rad-unit", r"line 1: column 'azimuth \[rad\]' is in rad, expected deg",
                     id="unit-in-brackets"),
        pytest.param("beyond", r"line 12: column 'azimuth \[deg\]': '1e\+300' is beyond \+-180",
                     id="angle-beyond-range"),
        pytest.param("huge-integer", r"line 12: column 'timestamp \[ns\]': '1111.*is not a finite "
                     "number", id="integer-beyond-any-float"),
        pytest.param("short-row", r"line 12: the row has 8 of the header's 10 fields",
                     id="short-row"),
    ],
)
def test_neon_malformed(tmp_path, damage, message):
    _neon_files(tmp_path)
    path = tmp_path / "gaze.csv"
    text = path.read_text()
    lines = text.splitlines(keepends=True)
    if damage == "semicolons":
        text = text.replace(",", ";")
    elif damage == "truncate":
        text = "".join(lines[:-1]) + lines[-1][:30]
    elif damage == "header-only":
        text = lines[0]
    elif damage == "empty":
        text = ""
    elif damage == "text":
        parts = lines[11].rstrip("\n").split(",")
        parts[8] = "oops"
        lines[11] = ",".join(parts) + "\n"
        text = "".join(lines)
    elif damage == "no-azimuth":
        text = text.replace("azimuth [deg]", "azi [deg]", 1)
    elif damage == "backwards":
        lines[5], lines[6] = lines[6], lines[5]
        text = "".join(lines)
    elif damage == "twin-column":
        text = "".join([lines[0].rstrip("\n") + ",AZIMUTH [deg]\n"]
                       + [ln.rstrip("\n") + ",0\n" for ln in lines[1:]])
    elif damage == "rad-unit":
        text = text.replace("azimuth [deg]", "azimuth [rad]", 1)
    elif damage in ("huge-integer", "short-row"):
        parts = lines[11].rstrip("\n").split(",")
        if damage == "huge-integer":  # a column of integers read as Python ints
            parts[2] = "1" * 401
        else:
            parts = parts[:8]
        lines[11] = ",".join(parts) + "\n"
        text = "".join(lines)
    elif damage == "beyond":
        parts = lines[11].rstrip("\n").split(",")
        parts[8] = "1e300"
        lines[11] = ",".join(parts) + "\n"
        text = "".join(lines)
    path.write_text(text)
    with pytest.raises(InputError, match=message) as info:
        read_neon(path)
    assert str(path) in str(info.value) and "\n" not in str(info.value)


def test_neon_radians_are_refused(tmp_path):
    _neon_files(tmp_path, radians=True)
    with pytest.raises(InputError, match=r"'azimuth \[deg\]' looks like radians"):
        read_neon(tmp_path)


def test_imu_without_gaze_is_refused(tmp_path):
    from gazeshare.importers import read_recordings

    _neon_files(tmp_path)
    with pytest.raises(InputError, match="a head file without its gaze.csv"):
        read_recordings([tmp_path / "imu.csv"])


@pytest.mark.parametrize(
    "reader, missing", [(read_neon, "gaze.csv"), (read_pupil_core, "gaze_positions.csv")]
)
def test_folder_without_its_gaze_file_is_refused(tmp_path, reader, missing):
    (tmp_path / "notes.txt").write_text("nothing here\n")
    with pytest.raises(InputError, match=f"no {missing} in this folder") as info:
        reader(tmp_path)
    assert str(tmp_path) in str(info.value) and "\n" not in str(info.value)
