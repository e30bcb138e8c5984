"""The eye-range share model: eq. 3-8 at its reduction point, the start, the head gain and
the eye's motor range; the smooth JAX twin of the exact numpy model."""

import dataclasses

import numpy as np
import pytest

from gazeshare.model import ShareParams, share_angles

PAPER_POINT = ShareParams(model="eye_range")


def _grid(seed=0, n=4000):
    rng = np.random.default_rng(seed)
    yaw = rng.uniform(-180.0, 180.0, n)
    pitch = rng.uniform(-90.0, 90.0, n)
    # eye and head starts anywhere a person's can be
    starts = dict(eye_start_yaw_deg=rng.uniform(-55, 55, n),
                  eye_start_pitch_deg=rng.uniform(-40, 40, n),
                  head_start_yaw_deg=rng.uniform(-80, 80, n))
    return yaw, pitch, starts


def _fitted_like(**changes):
    base = ShareParams((9.0, 33.0, 61.0, 120.0), (7.0, 24.0), 0.83, 0.91)
    return dataclasses.replace(base, **changes)


@pytest.mark.parametrize("share", [ShareParams(), _fitted_like()])
def test_paper_point_is_eq_3_8_exactly(share):
    yaw, pitch, starts = _grid()
    paper = share_angles(yaw, pitch, share, importance="medium")
    ext = share_angles(yaw, pitch, dataclasses.replace(share, model="eye_range"),
                       importance="medium", **starts)
    for a, b in zip(paper, ext):
        assert np.max(np.abs(np.asarray(a) - np.asarray(b))) <= 1e-9


def test_smooth_paper_point_is_smooth_eq_3_8():
    from gazeshare.model import smooth_share_angles

    yaw, pitch, starts = _grid(1, 2000)
    share = _fitted_like()
    paper = smooth_share_angles(yaw, pitch, share, temperature_deg=0.5)
    ext = smooth_share_angles(yaw, pitch, dataclasses.replace(share, model="eye_range"),
                              temperature_deg=0.5, **starts)
    for a, b in zip(paper, ext):
        assert np.max(np.abs(np.asarray(a) - np.asarray(b))) <= 1e-9


def test_smooth_converges_to_exact():
    from gazeshare.model import smooth_share_angles

    yaw, pitch, starts = _grid(2, 2000)
    share = _fitted_like(model="eye_range", eye_start_gain=0.6, head_gain=0.7,
                         eye_range_deg=40.0, head_start_gain=0.3)
    exact = share_angles(yaw, pitch, share, **starts)
    for t, tol in ((0.5, 3.0), (0.01, 0.06)):
        smooth = smooth_share_angles(yaw, pitch, share, temperature_deg=t, **starts)
        err = max(float(np.max(np.abs(np.asarray(a) - b))) for a, b in zip(smooth, exact))
        assert err <= tol, (t, err)


def test_sums_to_the_shift_and_respects_the_motor_range():
    yaw, pitch, starts = _grid(3)
    share = _fitted_like(model="eye_range", eye_start_gain=0.8, head_gain=0.7,
                         eye_range_deg=45.0)
    a = share_angles(yaw, pitch, share, **starts)
    np.testing.assert_allclose(a.eye_yaw_deg + a.head_yaw_deg + a.torso_yaw_deg + a.root_yaw_deg,
                               yaw, atol=1e-9)
    np.testing.assert_allclose(a.eye_pitch_deg + a.head_pitch_deg + a.torso_pitch_deg, pitch,
                               atol=1e-9)
    end = starts["eye_start_yaw_deg"] + a.eye_yaw_deg
    # an eye that starts within its range ends within it
    inside = np.abs(starts["eye_start_yaw_deg"]) <= 45.0
    assert np.all(np.abs(end[inside]) <= 45.0 + 1e-9)


def test_the_eye_keeps_part_of_a_large_shift_and_the_start_moves_the_range():
    share = _fitted_like(model="eye_range", alpha=1.0, beta=1.0, head_gain=0.7,
                         eye_start_gain=1.0)
    big = share_angles(100.0, 0.0, share)
    assert float(big.eye_yaw_deg) == pytest.approx(30.0)  # 1 - g of the shift
    assert float(share_angles(100.0, 0.0, ShareParams()).eye_yaw_deg) == 0.0  # eq. 3
    # 20 deg is eye-only from centre (b1 = 9 -> partly head); an eye 15 deg toward the
    # target moves the range down by 15 deg: more head, less eye; away: more eye
    centre = share_angles(20.0, 0.0, share)
    toward = share_angles(20.0, 0.0, share, eye_start_yaw_deg=15.0)
    away = share_angles(20.0, 0.0, share, eye_start_yaw_deg=-15.0)
    assert float(toward.head_yaw_deg) > float(centre.head_yaw_deg) > float(away.head_yaw_deg)
    # the same start toward a leftward target is away from a rightward one
    mirrored = share_angles(-20.0, 0.0, share, eye_start_yaw_deg=-15.0)
    assert float(mirrored.head_yaw_deg) == pytest.approx(-float(toward.head_yaw_deg))


def test_unknown_model_is_refused():
    with pytest.raises(ValueError, match="share model"):
        ShareParams(model="stahl")


def test_version_1_file_loads_as_the_paper_model(tmp_path):
    import json

    from gazeshare.model import load_params, params_to_dict, paper_params

    doc = params_to_dict(paper_params())
    assert doc["schema_version"] == 2 and doc["share"]["model"] == "paper"
    v1 = {**doc, "schema_version": 1,
          "share": {k: doc["share"][k] for k in ("yaw_breakpoints_deg",
                                                  "pitch_breakpoints_deg", "alpha", "beta")}}
    path = tmp_path / "v1.json"
    path.write_text(json.dumps(v1))
    share = load_params(path).params.share
    assert share == ShareParams()


def test_eye_range_file_round_trips_and_validate_shows_it(tmp_path, capsys):
    from gazeshare.cli.main import main
    from gazeshare.model import load_params, paper_params, save_params

    share = _fitted_like(model="eye_range", eye_start_gain=0.55, head_gain=0.72,
                         eye_range_deg=41.0)
    path = tmp_path / "p.json"
    prov = {"model_selection": {"selected": "eye_range", "rule": "test rule",
                                "candidates": {"paper": {"heldout_scale_deg": 9.0},
                                               "eye_range": {"heldout_scale_deg": 2.0}}}}
    save_params(path, paper_params().replace(share=share), provenance=prov)
    assert load_params(path).params.share == share
    assert main(["validate", str(path)]) == 0
    out = capsys.readouterr().out
    assert "share model: eye_range" in out
    assert "eye_range held-out residual scale 2 deg" in out
    row = next(line for line in out.splitlines() if line.startswith("share.head_gain"))
    assert row.split()[1:3] == ["0.72", "1"]


def test_transition_goals_start_from_the_pose_the_shift_starts_from():
    """The runtime's planner: each shift's goals are the pose it starts from plus the
    eye-range model's changes for the amplitude from there; the same target re-sent mid-way
    changes nothing; the paper's model plans as before (absolute goals)."""
    from gazeshare.model import paper_params, retarget_np, transition_segment_np

    share = _fitted_like(model="eye_range", alpha=1.0, beta=1.0, eye_start_gain=0.5,
                         head_gain=0.7, eye_range_deg=45.0)
    p = paper_params().replace(share=share)
    s1 = retarget_np(transition_segment_np(0.0, 0.0, p), 0.5, 60.0, 0.0, p)
    first = share_angles(60.0, 0.0, share)
    np.testing.assert_allclose(s1.goal_deg[2], first.head_yaw_deg, atol=1e-9)
    np.testing.assert_allclose(s1.goal_deg[4], first.torso_yaw_deg, atol=1e-9)
    again = retarget_np(s1, 0.6, 60.0, 0.0, p)
    np.testing.assert_allclose(again.goal_deg, s1.goal_deg, atol=1e-9)
    s2 = retarget_np(s1, 2.0, -20.0, 0.0, p)
    e0 = float(first.eye_yaw_deg)
    d = share_angles(-80.0, 0.0, share, eye_start_yaw_deg=e0,
                     head_start_yaw_deg=float(first.head_yaw_deg))
    np.testing.assert_allclose(s2.goal_deg[2], first.head_yaw_deg + d.head_yaw_deg, atol=1e-9)
    paper = paper_params()
    q = retarget_np(retarget_np(transition_segment_np(0.0, 0.0, paper), 0.5, 60.0, 0.0,
                                paper), 2.0, -20.0, 0.0, paper)
    assert q.goal_deg[2] == pytest.approx(float(share_angles(-20.0, 0.0).head_yaw_deg))
