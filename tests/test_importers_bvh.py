"""BVH reader: real files as they are, hand-made files with known angles (mixed
channel orders checked against scipy), skeleton mappings and malformed input."""

from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from gazeshare.importers import bvh_angles, read_bvh, read_bvh_motion
from gazeshare.errors import InputError
from gazeshare.model import share_angles
from gazeshare.model import BvhJoint, BvhSkeleton, bvh_text

DATA = Path(__file__).parent / "data" / "importers" / "bvh"
CMU = DATA / "cmu_12_01_walk.bvh"
LEFT = DATA / "bandai2_walk-turn-left_exhausted_038.bvh"
RIGHT = DATA / "bandai2_walk-turn-right_exhausted_027.bvh"


def _yaw_pitch_of_forward(r):
    """Reference: yaw/pitch of R @ (0, 0, 1) in a Y-up frame facing +Z with +X left."""
    f = r.apply([0.0, 0.0, 1.0])
    return np.degrees(np.arctan2(f[:, 0], f[:, 2])), np.degrees(np.arcsin(np.clip(f[:, 1], -1, 1)))


# --- real files ---------------------------------------------------------------


def test_cmu_walk_reads_with_cmu_mapping():
    m = read_bvh_motion(CMU)
    assert m.n_frames == 524
    assert m.frame_time_s == pytest.approx(1 / 120, rel=1e-3)
    assert m.motion.shape == (524, m.skeleton.n_channels)
    a = bvh_angles(m)
    assert a["mapping"] == "cmu"
    assert a["joints"] == {"pelvis": "Hips", "chest": "Spine1", "head": "Head"}
    # CMU characters are in a T-pose at rest: Y up, +X left, facing +Z
    assert a["axes"]["chest"][:, 2].tolist() == [0, 1, 0]  # up = +y
    assert a["axes"]["chest"][:, 1].tolist() == [1, 0, 0]  # left = +x
    # a straight walk: joints move within anatomical ranges, the body keeps its heading
    for k in ("head_yaw_deg", "head_pitch_deg", "torso_yaw_deg", "torso_pitch_deg"):
        assert np.all(np.abs(a[k]) < 45), k
    assert np.ptp(a["root_yaw_deg"]) < 20


@pytest.mark.parametrize("path,sign", [(LEFT, 1), (RIGHT, -1)])
def test_bandai_walk_turns_turn_the_right_way(path, sign):
    r = read_bvh(path)
    (body,) = r.streams
    assert len(body.time_s) == 95 and body.rate_hz == pytest.approx(30, rel=1e-3)
    assert r.head_reference == "torso"
    root = body.angles["root_yaw_deg"]
    # yaw is positive to the LEFT: a left turn raises the root yaw by ~90-100 degrees
    assert sign * (root[-1] - root[0]) > 60
    assert np.all(np.abs(np.diff(root)) < 20)  # unwrapped, no 360 jumps
    for k in ("head_yaw_deg", "torso_yaw_deg"):
        assert np.all(np.abs(body.angles[k]) < 45), k


def test_bandai_bone_local_axes_are_found():
    a = bvh_angles(read_bvh_motion(LEFT))
    assert a["mapping"] == "hips-spine-chest"
    # Bandai bones point along local +x; shoulders at +-z of the chest, legs at -+y of the hips
    assert a["axes"]["chest"][:, 2].tolist() == [1, 0, 0]
    assert a["axes"]["chest"][:, 1].tolist() == [0, 0, 1]
    assert a["axes"]["pelvis"][:, 1].tolist() == [0, -1, 0]


# --- hand-made files with known angles ------------------------------------------


def _mixed_skeleton():
    return BvhSkeleton(
        (
            BvhJoint(
                "Hips",
                (0, 0, 0),
                None,
                ("Xposition", "Yposition", "Zposition", "Yrotation", "Xrotation", "Zrotation"),
            ),
            BvhJoint("Spine", (0, 10, 0), "Hips", ("Zrotation", "Xrotation", "Yrotation")),
            BvhJoint("Chest", (0, 15, 0), "Spine", ("Xrotation", "Yrotation", "Zrotation")),
            BvhJoint("Neck", (0, 20, 0), "Chest", ("Yrotation", "Zrotation", "Xrotation")),
            BvhJoint(
                "Head",
                (0, 8, 0),
                "Neck",
                ("Xrotation", "Zrotation", "Yrotation"),
                end_site=(0, 12, 0),
            ),
        )
    )


def test_mixed_channel_orders_match_scipy(tmp_path):
    sk = _mixed_skeleton()
    rng = np.random.default_rng(3)
    n = 40
    ang = {
        name: rng.uniform(-35, 35, (n, 3)) for name in ("Hips", "Spine", "Chest", "Neck", "Head")
    }
    frames = {"Hips": np.c_[np.zeros((n, 3)), ang["Hips"]]}
    frames.update({k: ang[k] for k in ("Spine", "Chest", "Neck", "Head")})
    path = tmp_path / "mixed.bvh"
    path.write_text(bvh_text(sk, frames, 1 / 60, decimals=6))
    a = bvh_angles(read_bvh_motion(path), "hips-spine-chest")

    def rot(name):
        order = "".join(c[0] for c in sk.joint(name).channels if c.endswith("rotation"))
        return Rotation.from_euler(order.upper(), ang[name], degrees=True)  # intrinsic

    torso = rot("Spine") * rot("Chest")
    head = rot("Neck") * rot("Head")
    ty, tp = _yaw_pitch_of_forward(torso)
    hy, hp = _yaw_pitch_of_forward(head)
    np.testing.assert_allclose(a["torso_yaw_deg"], ty, atol=1e-4)
    np.testing.assert_allclose(a["torso_pitch_deg"], tp, atol=1e-4)
    np.testing.assert_allclose(a["head_yaw_deg"], hy, atol=1e-4)
    np.testing.assert_allclose(a["head_pitch_deg"], hp, atol=1e-4)
    ry, _ = _yaw_pitch_of_forward(rot("Hips"))
    np.testing.assert_allclose(a["root_yaw_deg"], np.degrees(np.unwrap(np.radians(ry))), atol=1e-4)


def test_reads_back_the_synthetic_lab_skeleton(tmp_path):
    """The synthetic-data BVH (data_synthetic._lab.SKELETON, documented mapping) reads back exactly."""
    from gazeshare.data_synthetic._lab import SKELETON

    yaw = np.array([5.0, 25.0, 40.0, 90.0, -120.0, -20.0])
    pitch = np.array([3.0, -12.0, 15.0, 25.0, -30.0, 8.0])
    s = share_angles(yaw, pitch)
    z = np.zeros(len(yaw))
    frames = np.stack(
        [
            z,
            z + 100,
            z,
            z,
            z,
            s.root_yaw_deg,
            z,
            z,
            s.torso_yaw_deg,
            z,
            -s.torso_pitch_deg,
            z,
            z,
            z,
            s.head_yaw_deg,
            z,
            -s.head_pitch_deg,
            z,
        ],
        axis=1,
    )
    path = tmp_path / "mocap.bvh"
    path.write_text(bvh_text(SKELETON, frames, 1 / 120, decimals=6))
    (body,) = read_bvh(path).streams
    for k in ("head_yaw_deg", "head_pitch_deg", "torso_yaw_deg", "torso_pitch_deg", "root_yaw_deg"):
        np.testing.assert_allclose(body.angles[k], getattr(s, k), atol=1e-4, err_msg=k)


def test_user_mapping_and_prefixes(tmp_path):
    sk = BvhSkeleton(
        (
            BvhJoint(
                "joint_Root",
                (0, 0, 0),
                None,
                ("Xposition", "Yposition", "Zposition", "Zrotation", "Xrotation", "Yrotation"),
            ),
            BvhJoint("Pelvis_jnt", (0, 90, 0), "joint_Root"),
            BvhJoint("Torso_jnt", (0, 30, 0), "Pelvis_jnt"),
            BvhJoint("Skull_jnt", (0, 30, 0), "Torso_jnt", end_site=(0, 10, 0)),
        )
    )
    n = 5
    frames = {"Skull_jnt": np.c_[np.zeros(n), np.zeros(n), np.linspace(0, 40, n)]}  # Yrotation last
    path = tmp_path / "custom.bvh"
    path.write_text(bvh_text(sk, frames, 0.01))
    with pytest.raises(InputError, match="no shipped skeleton mapping fits"):
        read_bvh(path)
    mapping = tmp_path / "map.json"
    mapping.write_text('{"pelvis": "Pelvis_jnt", "chest": "Torso_jnt", "head": "Skull_jnt"}')
    (body,) = read_bvh(path, skeleton=mapping).streams
    np.testing.assert_allclose(body.angles["head_yaw_deg"], np.linspace(0, 40, n), atol=1e-3)
    bad = tmp_path / "bad.json"
    bad.write_text('{"pelvis": "Pelvis_jnt", "chest": "Torso_jnt", "head": "Head"}')
    with pytest.raises(InputError, match="missing head joint 'Head'"):
        read_bvh(path, skeleton=bad)


def test_missing_joint_is_named(tmp_path):
    sk = BvhSkeleton(
        (
            BvhJoint("Hips", (0, 0, 0), None, ("Zrotation", "Xrotation", "Yrotation")),
            BvhJoint("Spine", (0, 10, 0), "Hips"),
            BvhJoint("Chest", (0, 10, 0), "Spine"),
            BvhJoint("Neck", (0, 10, 0), "Chest"),
        )
    )
    path = tmp_path / "nohead.bvh"
    path.write_text(bvh_text(sk, np.zeros((3, 12)), 0.01))
    with pytest.raises(InputError, match="head joint 'Head'"):
        read_bvh(path)
    with pytest.raises(InputError, match=r"missing head joint 'Head'"):
        read_bvh(path, skeleton="hips-spine-chest")


# --- malformed input --------------------------------------------------------------


def _good_text():
    return CMU.read_text()


def _join_lines(text, line):
    """``text`` with line ``line`` (1-based) and the next one on one line."""
    lines = text.split("\n")
    lines[line - 1:line + 1] = [lines[line - 1] + " " + lines[line]]
    return "\n".join(lines)


def _to_radians(text):
    """The CMU file with every rotation value divided by 57.3 (positions kept)."""
    m = read_bvh_motion(CMU)
    rot = np.zeros(m.motion.shape[1], bool)
    rot[[c for n in m.skeleton.order for c in m.skeleton.rotation_columns(n)]] = True
    motion = np.where(rot, np.radians(m.motion), m.motion)
    head = text[: text.index("MOTION")]
    rows = "\n".join(" ".join(f"{v:.6f}" for v in r) for r in motion)
    return head + f"MOTION\nFrames: {len(motion)}\nFrame Time: .0083333\n{rows}\n"


@pytest.mark.parametrize(
    "mutate,message",
    [
        pytest.param(
            lambda t: t[: len(t) // 2],
            r"line \d+: frame has \d+ values.*truncated",
            id="truncated-mid-frame",
        ),
        pytest.param(lambda t: t[: t.index("MOTION")], "no MOTION section", id="no-motion"),
        pytest.param(
            lambda t: t[: t.index("MOTION") // 2],
            "hierarchy ends inside a joint block|no MOTION",
            id="truncated-hierarchy",
        ),
        pytest.param(
            lambda t: t.replace("Frames: 524", "Frames: 530"),
            "header says 530 frames but the MOTION block has 524",
            id="frame-count",
        ),
        pytest.param(
            lambda t: t.replace("0.0265 16.2134", "0.0265 abc", 1),
            r"line 188: 'abc' is not a number",
            id="not-a-number",
        ),
        pytest.param(lambda t: "", "file is empty", id="empty"),
        pytest.param(lambda t: "hello\n", "not a BVH file", id="not-bvh"),
        pytest.param(
            lambda t: t.replace(
                "Zrotation Yrotation Xrotation", "Zrotation Yrotation Wrotation", 1
            ),
            "unknown channel 'wrotation'",
            id="bad-channel",
        ),
        pytest.param(
            lambda t: t.replace("Frame Time: .0083333", "Frame Time: 0"),
            "Frame Time must be positive",
            id="frame-time",
        ),
        pytest.param(
            lambda t: t[: t.index("Frames: 524")] + "Frames: 0\nFrame Time: .0083333\n",
            "no motion \\(empty stream\\)",
            id="empty-stream",
        ),
        pytest.param(_to_radians, "rotation channels look like radians", id="radians"),
        pytest.param(
            lambda t: t.replace("JOINT LeftUpLeg", "JOINT LHipJoint", 1),
            r"line 10: joint 'LHipJoint' is named twice \(first on line 6\)",
            id="joint-named-twice",
        ),
        pytest.param(
            lambda t: t.replace("CHANNELS 3 Zrotation Yrotation Xrotation",
                                "CHANNELS 3 Zrotation Zrotation Xrotation", 1),
            "line 9: joint LHipJoint names a channel twice",
            id="channel-twice",
        ),
    ] + [pytest.param(mutate, message, id=name) for name, mutate, message in (
        ("overflow", lambda t: t.replace("0.0265 16.2134", "0.0265 1e999", 1),
         r"line 188: '1e999' is not a motion value \(beyond"),
        ("two-frames-on-a-line", lambda t: _join_lines(t, 188),
         r"line 188: frame has \d+ values, the hierarchy declares \d+ channels"),
        ("frame-split-over-two-lines", lambda t: t.replace("0.0265 16.2134", "0.0265\n16.2134", 1),
         r"line 188: frame has 1 values, the hierarchy declares \d+ channels"),
        ("channels-twice", lambda t: t.replace(
            "\t\tCHANNELS 3 Zrotation Yrotation Xrotation\n",
            "\t\tCHANNELS 3 Zrotation Yrotation Xrotation\n"
            "\t\tCHANNELS 3 Xrotation Yrotation Zrotation\n", 1),
         r"line 10: joint 'LHipJoint' has a second CHANNELS line \(the first on line 9\)"),
        ("channels-in-end-site", lambda t: t.replace(
            "OFFSET 0.00000 -0.00000 1.01710",
            "OFFSET 0.00000 -0.00000 1.01710\nCHANNELS 1 Xrotation", 1),
         r"CHANNELS inside the End Site of joint 'LeftToeBase'"),
        ("offset-twice", lambda t: t.replace("\t\tOFFSET 0 0 0\n",
                                             "\t\tOFFSET 0 0 0\n\t\tOFFSET 1 0 0\n", 1),
         r"line 9: joint 'LHipJoint' has a second OFFSET"),
        ("no-offset", lambda t: t.replace("\t\tOFFSET 0 0 0\n", "", 1),
         r"joint 'LHipJoint' has no OFFSET"),
        ("end-foo", lambda t: t.replace("End Site", "End Foo", 1), "expected 'End Site {'"),
        ("end-site-and-children", lambda t: t.replace(
            "\t\tJOINT LeftUpLeg", "\t\tEnd Site\n{\nOFFSET 0 0 1\n}\n\t\tJOINT LeftUpLeg", 1),
         r"joint 'LHipJoint' has an End Site \(line 10\) and a child joint"),
        ("frame-time-trailing-text",
         lambda t: t.replace("Frame Time: .0083333", "Frame Time: .0083333 s"),
         r"line 186: expected 'Frames: N' and 'Frame Time: T'"),
        ("nested-too-deep",
         lambda t: "HIERARCHY\nROOT J0\n{\nOFFSET 0 0 0\nCHANNELS 3 Zrotation Xrotation "
         "Yrotation\n" + "".join(f"JOINT J{i}\n{{\nOFFSET 0 1 0\nCHANNELS 0\n"
                                  for i in range(1, 300))
         + "End Site\n{\nOFFSET 0 1 0\n}\n" + "}\n" * 300
         + "MOTION\nFrames: 1\nFrame Time: 0.01\n0 0 0\n",
         r"joints nested more than 256 deep"),
        ("no-channels-many-frames",
         lambda t: "HIERARCHY\nROOT Hips\n{\nOFFSET 0 0 0\nCHANNELS 0\nEnd Site\n{\n"
         "OFFSET 0 1 0\n}\n}\nMOTION\nFrames: 1000000000000\nFrame Time: 0.01\n",
         r"the hierarchy declares no channels"),
    )],
)
def test_malformed_bvh(tmp_path, mutate, message):
    path = tmp_path / "bad.bvh"
    path.write_text(mutate(_good_text()))
    with pytest.raises(InputError, match=message) as info:
        read_bvh(path)
    assert str(path) in str(info.value) and "\n" not in str(info.value)


def test_old_mac_line_ends_read_as_the_file(tmp_path):
    """A BVH with CR line ends (as old Mac tools wrote them) reads as its LF twin."""
    path = tmp_path / "cr.bvh"
    path.write_bytes(CMU.read_bytes().replace(b"\r\n", b"\n").replace(b"\n", b"\r"))
    a, b = read_bvh_motion(path), read_bvh_motion(CMU)
    assert a.skeleton.order == b.skeleton.order and np.array_equal(a.motion, b.motion)


def test_a_written_skeleton_reads_back_as_itself(tmp_path):
    """One BVH module (gazeshare.model) writes and reads: the skeleton read is the one
    written (names with a space, any channel order, no channels, End Sites), its channels
    in the same columns, the frames to the 4 written decimals."""
    sk = BvhSkeleton((
        BvhJoint("root", (0, 1.5, 0), None, ("Xposition", "Yposition", "Zposition",
                                             "Yrotation", "Xrotation", "Zrotation")),
        BvhJoint("Bip01 Spine", (0, 5, 0), "root", ("Xrotation", "Zrotation", "Yrotation")),
        BvhJoint("b", (1, 0, 0), "root", ("Zrotation",), end_site=(0, 0, 2)),
        BvhJoint("a2", (0, 3, 0), "Bip01 Spine", ()),
    ))
    frames = np.random.default_rng(0).uniform(-90, 90, (4, len(sk.channel_columns())))
    path = tmp_path / "x.bvh"
    path.write_text(bvh_text(sk, frames, 1 / 50))
    m = read_bvh_motion(path)
    assert m.skeleton.order == sk.order == ("root", "Bip01 Spine", "a2", "b")
    assert m.skeleton.channel_columns() == sk.channel_columns()
    for name in sk.order:
        want, got = sk.joint(name), m.skeleton.joint(name)
        assert (got.parent, got.channels, got.offset) == (want.parent, want.channels,
                                                          tuple(map(float, want.offset)))
    assert m.skeleton.joint("a2").end_site == (0.0, 3.0, 0.0)  # a leaf's own offset
    assert m.skeleton.joint("b").end_site == (0.0, 0.0, 2.0)
    assert [m.skeleton.rotation_order(n) for n in sk.order] == ["YXZ", "XZY", "", "Z"]
    assert m.skeleton.rotation_columns("b") == (9,)  # after root 6 and Bip01 Spine 3
    np.testing.assert_array_equal(m.motion, np.round(frames, 4) + 0.0)
    assert m.frame_time_s == pytest.approx(1 / 50, abs=1e-8)
    # a frame stores the joints depth first: CHANNELS after a child's would be misread
    path.write_text("HIERARCHY\nROOT A\n{\n OFFSET 0 0 0\n JOINT B\n {\n  OFFSET 0 1 0\n"
                    "  CHANNELS 1 Xrotation\n  End Site\n  {\n   OFFSET 0 1 0\n  }\n }\n"
                    " CHANNELS 1 Yrotation\n}\nMOTION\nFrames: 1\nFrame Time: 0.01\n1 2\n")
    with pytest.raises(InputError, match="line 8: the CHANNELS of joint 'B' come before "
                                         "those of 'A'"):
        read_bvh_motion(path)


def test_joint_prefixes_are_matched(tmp_path):
    text = LEFT.read_text()
    for name in ("Hips", "Spine", "Chest", "Neck", "Head"):
        text = text.replace(f"JOINT {name}\n", f"JOINT joint_{name}\n")
    path = tmp_path / "prefixed.bvh"
    path.write_text(text)
    a = bvh_angles(read_bvh_motion(path))
    assert a["joints"] == {"pelvis": "joint_Hips", "chest": "joint_Chest", "head": "joint_Head"}
    b = bvh_angles(read_bvh_motion(LEFT))
    np.testing.assert_allclose(a["head_yaw_deg"], b["head_yaw_deg"])


def test_bvh_head_turns_become_trials(tmp_path):
    """A mocap-only recording: head + torso turns with pauses are segmented into trials."""
    from gazeshare.data_synthetic._lab import SKELETON
    from gazeshare.importers import read_recordings

    rate = 120
    t = np.arange(0, 8, 1 / rate)
    targets = [40.0, -30.0, 70.0, -60.0]
    s = share_angles(np.array(targets), np.zeros(4))
    head = np.zeros_like(t)
    torso = np.zeros_like(t)
    prev_h = prev_t = 0.0
    for k, onset in enumerate([1.0, 3.0, 5.0, 6.5]):
        x = np.clip((t - onset) / 0.4, 0, 1)
        x = x * x * (3 - 2 * x)
        h, tr = s.head_yaw_deg[k] + 0.0, s.torso_yaw_deg[k] + 0.0
        head += (h - prev_h) * x
        torso += (tr - prev_t) * x
        prev_h, prev_t = h, tr
    z = np.zeros_like(t)
    frames = np.stack([z, z + 100, z, z, z, z, z, z, torso, z, z, z, z, z, head, z, z, z], axis=1)
    path = tmp_path / "turns.bvh"
    path.write_text(bvh_text(SKELETON, frames, 1 / rate))
    rec, end, info = read_recordings([path])
    assert info["head_reference"] == "torso" and info["torso_measured"]
    expected = np.diff(np.r_[0.0, s.head_yaw_deg + s.torso_yaw_deg])
    np.testing.assert_allclose(end["target_yaw_deg"], expected, atol=0.5)
    np.testing.assert_allclose(end["head_yaw_deg"], np.diff(np.r_[0.0, s.head_yaw_deg]), atol=0.5)
    assert "eye_yaw_deg" not in end.columns


def test_units_check_can_be_switched_off(tmp_path):
    path = tmp_path / "small.bvh"
    path.write_text(_to_radians(_good_text()))  # here: read as a capture that barely moves
    with pytest.raises(InputError, match="--no-units-check"):
        read_bvh(path)
    (body,) = read_bvh(path, check_units=False).streams
    assert np.nanmax(np.abs(body.angles["head_yaw_deg"])) < 3.2
