"""Segmentation on motion like real mocap: walking turns in BVH files written here with
other skeletons, frame rates (24-240 fps) and rotation orders, the real walking BVHs,
the continuous table, and head-after-eye latency kept apart from clock offsets."""

import json
import sys
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from scipy.spatial.transform import Rotation

from gazeshare.cli.main import main
from gazeshare.importers import align_streams, read_recordings, segment_gaze_shifts

sys.path.insert(0, str(Path(__file__).parent))
from test_importers_segment import continuous_session  # noqa: E402

REAL_BVH = Path(__file__).parent / "data" / "importers" / "bvh"

# name -> (pelvis, spine joints up to the chest, neck, head); the mapping is found by name
SKELETONS = {
    "hips-spine-chest": ("Hips", ["Spine", "Chest"], "Neck", "Head"),
    "cmu": ("Hips", ["LowerBack", "Spine", "Spine1"], "Neck1", "Head"),
    "mixamo": ("mixamorig:Hips", ["mixamorig:Spine", "mixamorig:Spine1", "mixamorig:Spine2"],
               "mixamorig:Neck", "mixamorig:Head"),
}


def _ramp(t, t0, dur):
    x = np.clip((t - t0) / dur, 0, 1)
    return x**3 * (10 - 15 * x + 6 * x * x)


def _euler(yaw_deg, pitch_deg, order):
    """Channel values (degrees, in ``order``) of a yaw about +Y (left) then a pitch about +X
    (the character faces +Z, +X is its left: pitch up is a rotation about -X)."""
    r = Rotation.from_euler("YX", np.stack([yaw_deg, -np.asarray(pitch_deg)], axis=1), degrees=True)
    return r.as_euler(order, degrees=True)


def write_walk_bvh(path, *, skeleton="hips-spine-chest", fps=30, order="ZXY", walk=True,
                   turn_deg=90.0, head_deg=0.0, seconds=4.0, seed=0):
    """A character that walks forward (1.2 m/s, a 1.1 s stride with the pelvis' yaw sway and
    the chest's counter-sway) and turns by ``turn_deg`` over 0.7 s at t = 1.6 s, the head
    leading by ``head_deg``; or, with ``walk=False``, stands and turns the head only."""
    rng = np.random.default_rng(seed)
    pelvis, spine, neck, head = SKELETONS[skeleton]
    ch = {"X": "Xrotation", "Y": "Yrotation", "Z": "Zrotation"}
    rot = " ".join(ch[a] for a in order)
    prefix = "mixamorig:" if skeleton == "mixamo" else ""
    lines = ["HIERARCHY", f"ROOT {pelvis}", "{", "  OFFSET 0 0 0",
             f"  CHANNELS 6 Xposition Yposition Zposition {rot}"]
    depth = 1

    def joint(name, off, end=None):
        nonlocal depth
        ind = "  " * depth
        lines.extend([f"{ind}JOINT {name}", f"{ind}{{", f"{ind}  OFFSET {off[0]} {off[1]} {off[2]}",
                      f"{ind}  CHANNELS 3 {rot}"])
        depth += 1
        if end is not None:
            ind2 = "  " * depth
            lines.extend([f"{ind2}End Site", f"{ind2}{{", f"{ind2}  OFFSET {end[0]} {end[1]} {end[2]}",
                          f"{ind2}}}"])

    def close(n=1):
        nonlocal depth
        for _ in range(n):
            depth -= 1
            lines.append("  " * depth + "}")

    for side, x in (("Left", 9.0), ("Right", -9.0)):  # legs: 90 cm, +X is the left
        joint(f"{prefix}{side}UpLeg", (x, -5, 0))
        joint(f"{prefix}{side}Leg", (0, -42, 0))
        joint(f"{prefix}{side}Foot", (0, -40, 0), end=(0, -3, 12))
        close(3)
    for k, name in enumerate(spine):
        joint(name, (0, 12 if k else 8, 0))
    for side, x in (("Left", 15.0), ("Right", -15.0)):
        joint(f"{prefix}{side}Shoulder", (x, 10, 0), end=(25, 0, 0))
        close(1)
    joint(neck, (0, 14, 0))
    joint(head, (0, 10, 0), end=(0, 18, 0))
    close(2 + len(spine))
    lines.append("}")
    n = int(round(seconds * fps))
    t = np.arange(n) / fps
    stride = 1.1
    sway = 6.0 * np.sin(2 * np.pi * t / stride) if walk else 0 * t
    heading = turn_deg * _ramp(t, 1.6, 0.7) if walk else 0 * t
    head_yaw = (head_deg * _ramp(t, 1.4, 0.4) * (1 - _ramp(t, 2.3, 0.5)) if walk
                else turn_deg * _ramp(t, 1.6, 0.4))
    speed = 120.0 if walk else 0.0  # cm/s
    h = np.radians(heading)
    x = np.cumsum(np.sin(h)) * speed / fps
    z = np.cumsum(np.cos(h)) * speed / fps
    y = 95 + (1.5 * np.cos(4 * np.pi * t / stride) if walk else 0 * t)
    cols = [x, y, z, *_euler(heading + sway, 0 * t, order).T]
    zero = np.zeros((n, 3))
    for _ in range(6):  # legs
        cols.extend(zero.T)
    for k in range(len(spine)):  # the chest counter-sways against the pelvis
        cols.extend(_euler(-sway / len(spine), 0 * t, order).T)
    for _ in range(2):
        cols.extend(zero.T)
    cols.extend(zero.T)  # neck
    cols.extend(_euler(head_yaw + 0.05 * rng.standard_normal(n), 0 * t, order).T)
    motion = np.stack(cols, axis=1)
    lines += ["MOTION", f"Frames: {n}", f"Frame Time: {1 / fps:.8f}"]
    lines += [" ".join(f"{v:.5f}" for v in row) for row in motion]
    Path(path).write_text("\n".join(lines) + "\n")
    return path


@pytest.mark.parametrize(
    "skeleton, fps, order, turn",
    [
        ("hips-spine-chest", 30, "ZXY", 90.0),
        ("cmu", 120, "ZYX", -70.0),
        ("mixamo", 24, "XYZ", 120.0),
        ("hips-spine-chest", 240, "YXZ", -100.0),
        ("cmu", 60, "YZX", 60.0),
    ],
)
def test_walking_turn_is_cut_and_flagged(tmp_path, skeleton, fps, order, turn):
    f = write_walk_bvh(tmp_path / "walk.bvh", skeleton=skeleton, fps=fps, order=order,
                       turn_deg=turn, head_deg=0.3 * turn)
    _, e, info = read_recordings(f)
    assert len(e) == 1, e
    row = e.iloc[0]
    # gaze-in-world turned with the body (the heading over a stride, not the sway)
    assert row["target_yaw_deg"] == pytest.approx(turn, abs=6.0)
    assert "locomotion" in row["quality"].split(";")
    used = info["sources"][0]["segmentation_used"]
    assert used["walking_fraction"] > 0.9 and used["stride_s"] == pytest.approx(1.1, abs=0.12)
    assert used["offset_speed_deg_s"] == 15.0  # gait did not raise the thresholds
    assert row["head_start_yaw_deg"] == pytest.approx(0.0, abs=2.0)


def test_standing_head_turn_is_not_locomotion(tmp_path):
    f = write_walk_bvh(tmp_path / "stand.bvh", walk=False, turn_deg=40.0, fps=60, order="ZYX")
    _, e, _ = read_recordings(f)
    assert len(e) == 1
    assert e.iloc[0]["target_yaw_deg"] == pytest.approx(40.0, abs=1.0)
    assert e.iloc[0]["head_yaw_deg"] == pytest.approx(40.0, abs=1.0)
    assert "locomotion" not in e.iloc[0]["quality"]


@pytest.mark.parametrize("name, sign", [("bandai2_walk-turn-left_exhausted_038.bvh", 1),
                                        ("bandai2_walk-turn-right_exhausted_027.bvh", -1)])
def test_real_walking_turns_are_found(name, sign):
    _, e, info = read_recordings(REAL_BVH / name)
    assert len(e) == 1
    assert sign * e.iloc[0]["target_yaw_deg"] > 80  # the turn, with the body
    assert "locomotion" in e.iloc[0]["quality"]
    used = info["sources"][0]["segmentation_used"]
    assert used["onset_speed_deg_s"] == 40.0 and used["offset_speed_deg_s"] == 15.0


def test_cmu_straight_walk_has_no_turn_and_says_so(tmp_path, capsys):
    """CMU 12_01 walks straight: no gaze shift; the message gives the thresholds used."""
    code = main(["import", str(REAL_BVH / "cmu_12_01_walk.bvh"), "-o", str(tmp_path / "c.csv")])
    assert code == 1
    err = capsys.readouterr().err
    assert "no gaze shifts found" in err and "thresholds used 40/15 deg/s" in err
    assert "Traceback" not in err


def test_no_segment_writes_the_continuous_table(tmp_path, capsys):
    out = tmp_path / "cont.csv"
    code = main(["import", str(REAL_BVH / "cmu_12_01_walk.bvh"), "--no-segment", "-o", str(out)])
    assert code == 0
    df = pd.read_csv(out)
    assert {"subject", "time_s", "head_yaw_deg", "torso_yaw_deg", "root_yaw_deg",
            "walk_speed_leg_s", "tilt_deg"} <= set(df.columns)
    assert len(df) == 523  # the reference pose of frame 0 left out
    assert (df["walk_speed_leg_s"] > 0.3).mean() > 0.9
    side = json.loads((tmp_path / "cont.import.json").read_text())
    assert side["segmentation"] is None


def test_clock_offset_and_head_latency_are_told_apart():
    """A known clock offset between eye and head streams is found from the VOR; the
    physiological head-after-eye lag is measured per shift and does not move it."""
    lat = {}
    for lag in (0.03, 0.09):
        rec, _ = continuous_session(seed=1, head_clock_offset_s=0.12, head_lag_s=lag)
        _, alignment = align_streams(rec)
        assert alignment.residual_lag_s == pytest.approx(-0.12, abs=0.006)
        cont, _ = align_streams(rec, offsets_s={"head": -0.12})
        _, e = segment_gaze_shifts(cont)
        lat[lag] = e.attrs["segmentation"]["head_latency_s"]["median"]
        # onsets found at the foot of each speed profile: a slow-starting head reads late
        assert lag <= lat[lag] < lag + 0.025
    assert lat[0.09] - lat[0.03] == pytest.approx(0.06, abs=0.01)
