"""Salient360 reader: the real dynamic and static files as they are, a hand-made
file with known angles (run-together fields included) and malformed input."""

from pathlib import Path

import numpy as np
import pytest

from gazeshare.importers import align_streams, detect_format, read_salient360
from gazeshare.errors import InputError

DATA = Path(__file__).parent / "data" / "importers" / "salient360"
DYN = DATA / "rawDataDyn1.csv"
STATIC = DATA / "rawDataStatic1.csv"


@pytest.fixture(scope="module")
def dyn():
    return read_salient360(DYN)


def test_dynamic_real_file(dyn):
    assert detect_format(DYN) == ("salient360", "file")
    eye, head = dyn.streams
    assert (
        len(eye.time_s) == 5150
    )  # every data row, although each has one field fewer than the header
    assert eye.rate_hz == pytest.approx(250, abs=1)
    # the head repeats between render updates: ~89 updates per second of Unity time
    assert 1700 < len(head.time_s) < 1900
    assert dyn.head_reference == "world"
    assert eye.time_s[-1] == pytest.approx(20.584, abs=0.01)  # oculoTS in ns
    hy = head.angles["head_yaw_deg"]
    assert np.all(np.abs(np.diff(hy)) < 30)  # 0..360 wraps removed
    assert np.ptp(hy) > 180  # 360-degree viewing: the head turns a lot
    assert np.nanmax(np.abs(eye.angles["eye_yaw_deg"])) < 60
    assert np.nanmax(np.abs(head.angles["head_pitch_deg"])) < 60
    # rows where both eyes are invalid are lost
    assert 0 < np.isnan(eye.angles["eye_yaw_deg"]).sum() < 300


def test_dynamic_signs_agree_with_the_vor(dyn):
    """With the signs right, the eye counter-rotates against the head (VOR) at ~zero lag."""
    _, alignment = align_streams(dyn)
    assert alignment.residual_correlation > 0.5
    assert abs(alignment.residual_lag_s) < 0.015


def test_static_real_file():
    rec = read_salient360(STATIC)
    eye, head = rec.streams
    assert len(eye.time_s) == 1412
    assert eye.rate_hz == pytest.approx(120, abs=1)  # OcutimeStamp is in microseconds here
    assert eye.time_s[-1] == pytest.approx(11.756, abs=0.01)
    assert np.isnan(eye.angles["eye_yaw_deg"]).sum() == 0  # one eye valid is enough
    assert np.all(np.abs(np.diff(head.angles["head_yaw_deg"])) < 30)
    _, alignment = align_streams(rec)
    assert alignment.residual_correlation > 0.5


HEADER = (
    "oculoTS,unityTS,currFrame,LeftPosX,LeftPosY,RightPosX,RightPosY,cam_pitch,cam_yaw,cam_roll,"
    "sphere_yaw,meanGazeDir.x,meanGazeDir.y,meanGazeDir.z,leftBasePt.x,leftBasePt.y,leftBasePt.z,"
    "rightBasePt.x,rightBasePt.y,rightBasePt.z,leftGazeDir.x,leftGazeDir.y,leftGazeDir.z,"
    "rightGazeDir.x,rightGazeDir.y,rightGazeDir.z,binPor.x,binPor.y,Lval,Rval"
)


def _row(ts_ns, unity_ms, cam_pitch, cam_yaw, gaze, valid="True", glued=True):
    g = ",".join(f"{v:.6f}" for v in gaze)
    tail = f"666.5{valid},{valid}" if glued else f"666.5,{valid},{valid}"
    return (
        f"{ts_ns},{unity_ms},0,1,1,1,1,{cam_pitch},{cam_yaw},0,0,{g},0,0,0,0,0,0,"
        f"{g},{g},1310.9,{tail}"
    )


def test_hand_made_dynamic_known_angles(tmp_path):
    rows = []
    expected = []
    for k in range(60):
        yaw, pitch = 10.0 - k * 0.5, 5.0
        # Unity: x right, y up, z forward; looking LEFT is -x
        y, p = np.radians(yaw), np.radians(pitch)
        gaze = (-np.sin(y) * np.cos(p), np.sin(p), np.cos(y) * np.cos(p))
        cam_yaw = (350 + 4 * (k // 3)) % 360  # turning right through 0, updated every 3rd row
        rows.append(
            _row(
                1_000_000_000 + k * 4_000_000, 5000 + 4 * k, 355.0, cam_yaw, gaze, glued=k % 2 == 0
            )
        )
        expected.append((yaw, pitch))
    path = tmp_path / "raw.csv"
    path.write_text(HEADER + "\n" + "\n".join(rows) + "\n")
    eye, head = read_salient360(path).streams
    np.testing.assert_allclose(eye.angles["eye_yaw_deg"], [e[0] for e in expected], atol=1e-4)
    np.testing.assert_allclose(eye.angles["eye_pitch_deg"], 5.0, atol=1e-4)
    assert len(head.time_s) == 20
    # turning right = yaw decreasing in our convention; 350 -> 362 unwrapped -> -350 ... -426
    np.testing.assert_allclose(head.angles["head_yaw_deg"], -(350 + 4 * np.arange(20)), atol=1e-9)
    np.testing.assert_allclose(head.angles["head_pitch_deg"], 5.0)  # Unity pitch 355 = 5 up


@pytest.mark.parametrize(
    "damage,message",
    [
        pytest.param(
            "truncate",
            r"line 61: row has \d+ fields, header has 30 \(the file looks truncated\)",
            id="truncated",
        ),
        pytest.param("extra", r"line 5: row has 31 fields", id="extra-field"),
        pytest.param("semicolons", "fields are separated by semicolons", id="wrong-delimiter"),
        pytest.param("header-only", "no data rows", id="empty-stream"),
        pytest.param("bool", r"line 8: column 'Lval': 'Maybe' is not True/False", id="bad-bool"),
        pytest.param("radians", "looks like radians", id="radians"),
    ],
)
def test_malformed_salient360(tmp_path, damage, message):
    rad = damage == "radians"  # head angles written in radians: 0..1.2 instead of degrees
    rows = [
        _row(
            1_000_000_000 + k * 4_000_000,
            5000 + 4 * k,
            0.1 if rad else 355.0,
            0.02 * k if rad else (10 + k) % 360,
            (0.1, 0.0, 0.99),
        )
        for k in range(60)
    ]
    if damage == "truncate":
        rows[-1] = rows[-1][: len(rows[-1]) // 2]
    if damage == "extra":
        rows[3] = rows[3].replace("666.5True", "666.5,True") + ",1"
    if damage == "bool":
        rows[6] = rows[6].replace("666.5True,True", "666.5,Maybe,True")
    text = HEADER + "\n" + "\n".join(rows) + "\n"
    if damage == "semicolons":
        text = text.replace(",", ";")
    if damage == "header-only":
        text = HEADER + "\n"
    path = tmp_path / "bad.csv"
    path.write_text(text)
    with pytest.raises(InputError, match=message) as info:
        read_salient360(path)
    assert str(path) in str(info.value) and "\n" not in str(info.value)


@pytest.mark.parametrize("where", ["row", "glued-row", "tail", "header"])
def test_a_quoted_comma_is_one_line(tmp_path, where):
    """Salient360 files have no quoting: a quoted field (a comma inside it would split
    differently from the field count) is refused with its line, whatever row it is in."""
    rows = [_row(1_000_000_000 + k * 4_000_000, 5000 + 4 * k, 355.0, (10 + k) % 360,
                 (0.1, 0.0, 0.99), glued=where != "row") for k in range(60)]
    header = HEADER
    if where in ("row", "glued-row"):
        rows[5] = rows[5].replace(",0,0,0,0,0,0,", ',"0,5",0,0,0,0,0,', 1)
    elif where == "tail":
        rows[5] = rows[5].replace("666.5True,True", '"666.5True,True"')
    else:
        header = HEADER.replace("sphere_yaw", '"sphere,yaw"')
    path = tmp_path / "raw.csv"
    path.write_text(header + "\n" + "\n".join(rows) + "\n")
    with pytest.raises(InputError) as exc:
        read_salient360(path)
    line = str(exc.value)
    assert f"line {1 if where == 'header' else 7}: a quoted field" in line and "\n" not in line


def test_a_missing_validity_field_is_one_line(tmp_path):
    rows = [_row(1_000_000_000 + k * 4_000_000, 5000 + 4 * k, 355.0, (10 + k) % 360,
                 (0.1, 0.0, 0.99)) for k in range(60)]
    rows[5] = rows[5].replace("666.5True,True", "666.5True,")
    path = tmp_path / "raw.csv"
    path.write_text(HEADER + "\n" + "\n".join(rows) + "\n")
    with pytest.raises(InputError, match=r"line 7: column 'Rval': '' is not True/False"):
        read_salient360(path)
