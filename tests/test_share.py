"""The share model: exact numbers as printed (eq. 1-8), the root rule, the smooth twin."""

import subprocess
import sys

import jax
import jax.flatten_util
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import gazeshare.model as gm
from gazeshare.model import ShareAngles, ShareParams, paper_params, share_angles, share_ratios


def printed_ratios(ax, ay, alpha=1.0, beta=1.0):
    """Eq. 3-8 transcribed case by case, scalar, paper breakpoints (the slow obvious reference)."""
    a = abs(ax)
    if a < 15:
        de = alpha
    elif a <= 30:
        de = alpha * (30 - a) / 15
    else:
        de = 0.0
    if a < 50:
        dh = beta * (1 - de)
    elif a <= 130:
        dh = beta * (1.0 - 0.5 * (a - 50) / 80)
    else:
        dh = 0.0
    db = 1 - de - dh
    b = abs(ay)
    if b < 10:
        dey = alpha
    elif b <= 20:
        dey = alpha * (20 - b) / 10
    else:
        dey = 0.0
    dhy = beta * (1 - dey)
    return de, dh, db, dey, dhy, 1 - dey - dhy


ANGLES = [0.0, 5.0, 14.9, 15.0, 20.0, 29.0, 30.0, 31.0, 45.0, 50.0, 51.0, 90.0, 129.0, 130.0]
WEIGHTS = [(1.0, 1.0), (0.5, 1.0), (1.0, 0.6), (0.3, 0.8), (0.0, 0.0)]


@pytest.mark.parametrize("alpha,beta", WEIGHTS)
@pytest.mark.parametrize("sign", [1.0, -1.0])
@pytest.mark.parametrize("angle", ANGLES)
def test_paper_numbers_within_b4(angle, sign, alpha, beta):
    yaw = sign * angle
    pitch = sign * min(angle, 80.0) / 2.0
    p = ShareParams(alpha=alpha, beta=beta)
    de, dh, db, dey, dhy, dby = printed_ratios(yaw, pitch, alpha, beta)
    got = share_angles(yaw, pitch, p)
    np.testing.assert_allclose(
        [got.eye_yaw_deg, got.head_yaw_deg, got.torso_yaw_deg, got.root_yaw_deg],
        [de * yaw, dh * yaw, db * yaw, 0.0],
        atol=1e-12,
    )
    np.testing.assert_allclose(
        [got.eye_pitch_deg, got.head_pitch_deg, got.torso_pitch_deg],
        [dey * pitch, dhy * pitch, dby * pitch],
        atol=1e-12,
    )


def test_worked_examples_of_fig5_and_fig6():
    # alpha = beta = 1 (fig. 5/6): values read off the printed equations.
    cases = {
        10.0: (10.0, 0.0, 0.0),
        20.0: (20.0 * 10 / 15, 20.0 * 5 / 15, 0.0),
        40.0: (0.0, 40.0, 0.0),
        90.0: (0.0, 90.0 * 0.75, 90.0 * 0.25),
        130.0: (0.0, 65.0, 65.0),  # "at 130 deg head and torso are about equal"
    }
    for yaw, (e, h, b) in cases.items():
        got = share_angles(yaw, 0.0)
        np.testing.assert_allclose([got.eye_yaw_deg, got.head_yaw_deg, got.torso_yaw_deg], [e, h, b], atol=1e-12)
    got = share_angles(0.0, [5.0, 15.0, 30.0])
    np.testing.assert_allclose(got.eye_pitch_deg, [5.0, 7.5, 0.0])
    np.testing.assert_allclose(got.head_pitch_deg, [0.0, 7.5, 30.0])
    np.testing.assert_allclose(got.torso_pitch_deg, 0.0, atol=1e-12)


def test_root_turn_beyond_b4():
    got = share_angles([150.0, -150.0, 180.0, -131.0], 0.0)
    np.testing.assert_allclose(got.root_yaw_deg, [20.0, -20.0, 50.0, -1.0])  # right turn for negative
    # The remainder is shared as at b4.
    np.testing.assert_allclose(got.head_yaw_deg, [65.0, -65.0, 65.0, -65.0])
    np.testing.assert_allclose(got.torso_yaw_deg, [65.0, -65.0, 65.0, -65.0])
    assert np.all(share_angles(np.linspace(-130, 130, 101), 0.0).root_yaw_deg == 0.0)


def _total(a):
    return (
        a.eye_yaw_deg + a.head_yaw_deg + a.torso_yaw_deg + a.root_yaw_deg,
        a.eye_pitch_deg + a.head_pitch_deg + a.torso_pitch_deg,
    )


params_st = st.builds(
    lambda gaps, pgaps, alpha, beta: ShareParams(
        tuple(np.cumsum(gaps) * 175.0 / max(np.sum(gaps), 175.0)),
        tuple(np.cumsum(pgaps) * 85.0 / max(np.sum(pgaps), 85.0)),
        alpha,
        beta,
    ),
    st.lists(st.floats(1.0, 60.0), min_size=4, max_size=4),
    st.lists(st.floats(1.0, 40.0), min_size=2, max_size=2),
    st.floats(0.0, 1.0),
    st.floats(0.0, 1.0),
)


@settings(max_examples=200, deadline=None)
@given(params_st, st.floats(-180, 180), st.floats(-90, 90), st.sampled_from(["low", "medium", "high"]))
def test_components_sum_to_attention_and_are_odd(p, yaw, pitch, importance):
    got = share_angles(yaw, pitch, p, importance=importance)
    total_yaw, total_pitch = _total(got)
    assert abs(total_yaw - yaw) < 1e-9 and abs(total_pitch - pitch) < 1e-9
    neg = share_angles(-yaw, -pitch, p, importance=importance)
    for a, b in zip(got, neg):
        assert abs(a + b) < 1e-9
    d = share_ratios(yaw, pitch, p, importance=importance)
    assert -1e-12 <= d.eye_yaw <= 1 and -1e-12 <= d.head_yaw <= 1 and d.torso_yaw >= -1e-12


@pytest.mark.parametrize("alpha,beta", WEIGHTS)
def test_continuity_at_every_breakpoint(alpha, beta):
    p = ShareParams(alpha=alpha, beta=beta)
    h = 1e-9
    for bp in (*p.yaw_breakpoints_deg, *p.pitch_breakpoints_deg):
        for s in (1, -1):
            lo = share_angles(s * (bp - h), s * (bp - h), p)
            hi = share_angles(s * (bp + h), s * (bp + h), p)
            for a, b in zip(lo, hi):
                assert abs(a - b) < 1e-6, bp


def test_importance_scales_alpha():
    for name, scale in gm.IMPORTANCE_SCALE.items():
        got = share_angles(10.0, 5.0, importance=name)
        assert got.eye_yaw_deg == pytest.approx(10.0 * scale)
        assert got.head_yaw_deg == pytest.approx(10.0 * (1 - scale))
    arr = share_angles([10.0, 10.0], 0.0, importance=np.array(["low", "high"]))
    np.testing.assert_allclose(arr.eye_yaw_deg, [10.0, 5.0])
    # names in an object array, as a pandas string column's .to_numpy() gives them
    obj = share_angles([10.0, 10.0], 0.0, importance=np.array(["low", "high"], dtype=object))
    np.testing.assert_allclose(obj.eye_yaw_deg, [10.0, 5.0])
    with pytest.raises(ValueError, match="importance"):
        share_angles(10.0, 0.0, importance=np.array(["low", "huge"], dtype=object))
    with pytest.raises(ValueError, match="importance"):
        share_angles(10.0, 0.0, importance="huge")


def test_broadcasting():
    got = share_angles(np.linspace(-170, 170, 7)[:, None], np.linspace(-30, 30, 5)[None, :])
    assert all(np.shape(a) == (7, 5) for a in got)
    p = ShareParams(alpha=np.array([1.0, 0.5, 0.2]))
    assert np.shape(share_angles(20.0, 0.0, p).eye_yaw_deg) == (3,)


def test_paper_params_defaults():
    p = paper_params()
    assert p.share.yaw_breakpoints_deg == (15.0, 30.0, 50.0, 130.0)
    assert p.share.pitch_breakpoints_deg == (10.0, 20.0)
    assert (p.share.alpha, p.share.beta) == (1.0, 1.0)
    states = {k: (v.R, v.L_s) for k, v in p.attention.states.items()}
    assert states == {
        "idle": (0.5, 1.0),
        "speaking": (0.5, 1.0),
        "speaking_start": (0.75, 1.0),
        "speaking_end": (0.75, 1.0),
        "listening": (0.75, 1.5),
    }
    assert p.attention.mutual_gaze_aversion_after_s == 1.0
    assert p.attention.joint_attention_dwell_s == 2.0
    assert (p.attention.motion.R, p.attention.motion.L_s) == (0.1, 1.0)
    assert (p.attention.speech_onset.R, p.attention.speech_onset.L_s) == (1.0, 1.5)
    with pytest.raises(Exception):
        p.share.alpha = 0.5  # immutable


def test_numpy_model_does_not_import_jax():
    code = "import sys, gazeshare.model as m; m.share_angles(20.0, 5.0); m.paper_params(); assert 'jax' not in sys.modules"
    subprocess.run([sys.executable, "-c", code], check=True)


# --- the smooth JAX model -------------------------------------------------------------

GRID_YAW = np.linspace(-180.0, 180.0, 7201)
GRID_PITCH = np.linspace(-90.0, 90.0, 7201)
SMOOTH_PARAMS = [
    ShareParams(),
    ShareParams(alpha=0.7, beta=0.8),
    ShareParams((10.0, 25.0, 60.0, 150.0), (5.0, 30.0), 0.3, 0.5),
]


@pytest.mark.parametrize("p", SMOOTH_PARAMS, ids=["paper", "weights", "other"])
def test_smooth_converges_to_exact_within_bound(p):
    exact = share_angles(GRID_YAW, GRID_PITCH, p)
    errors = []
    for t in (1.0, 0.1, 0.01, 0.001):
        smooth = gm.smooth_share_angles(GRID_YAW, GRID_PITCH, p, temperature_deg=t)
        err = max(float(np.max(np.abs(np.asarray(s) - e))) for s, e in zip(smooth, exact))
        assert err <= gm.smooth_error_bound_deg(p, t)
        errors.append(err)
    # first order in T: each tenfold cooling cuts the error at least fivefold
    assert all(b < a / 5 for a, b in zip(errors, errors[1:]))
    assert errors[-1] < 0.01


def test_smooth_sums_to_attention_at_any_temperature():
    for t in (5.0, 0.5):
        s = gm.smooth_share_angles(GRID_YAW, GRID_PITCH, temperature_deg=t)
        total_yaw, total_pitch = _total(s)
        np.testing.assert_allclose(total_yaw, GRID_YAW, atol=1e-9)
        np.testing.assert_allclose(total_pitch, GRID_PITCH, atol=1e-9)


def _loss(raw, yaw, pitch, t):
    s = gm.smooth_share_angles(yaw, pitch, gm.share_from_raw(raw), temperature_deg=t)
    return sum(jnp.sum(c * w) for c, w in zip(s, (1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0)))


SPECIAL = [0.0, 15.0, 30.0, 50.0, 130.0, -15.0, -130.0, 180.0, -180.0, 10.0, 20.0]


def test_gradients_finite_everywhere_including_breakpoints():
    raw = gm.share_to_raw(ShareParams(alpha=0.9, beta=0.95))
    grad = jax.jit(jax.grad(_loss, argnums=(0, 1, 2)), static_argnums=3)
    for t in (0.5, 1e-3):
        for angle in SPECIAL:
            g = grad(raw, jnp.float64(angle), jnp.float64(angle / 2), t)
            assert all(np.all(np.isfinite(np.asarray(x))) for x in jax.tree_util.tree_leaves(g))
    # also the gradient with respect to the natural parameters, on a breakpoint
    natural = lambda p, y: jnp.sum(jnp.stack(gm.smooth_share_angles(y, 10.0, p)) ** 2)
    g = jax.grad(natural)(ShareParams(alpha=1.0, beta=1.0), 15.0)
    assert all(np.isfinite(np.asarray(x)) for x in jax.tree_util.tree_leaves(g))


def test_gradients_match_finite_differences():
    raw = gm.share_to_raw(ShareParams((14.0, 33.0, 55.0, 120.0), (8.0, 25.0), 0.8, 0.9))
    yaw = jnp.linspace(-170.0, 170.0, 41)
    pitch = jnp.linspace(-60.0, 60.0, 41)
    f = jax.jit(lambda r, y, p: _loss(r, y, p, 2.0))
    g = jax.grad(f, argnums=(0, 1, 2))(raw, yaw, pitch)
    flat, unravel = jax.flatten_util.ravel_pytree(raw)
    h = 1e-6
    for i in range(flat.size):
        e = jnp.zeros_like(flat).at[i].set(h)
        fd = (f(unravel(flat + e), yaw, pitch) - f(unravel(flat - e), yaw, pitch)) / (2 * h)
        an = jax.flatten_util.ravel_pytree(g[0])[0][i]
        assert float(an) == pytest.approx(float(fd), rel=1e-5, abs=1e-6)
    # with respect to the angles
    fy = jax.jit(lambda y: _loss(raw, y, pitch, 2.0))
    for i in (0, 10, 20, 33):
        e = jnp.zeros_like(yaw).at[i].set(h)
        fd = (fy(yaw + e) - fy(yaw - e)) / (2 * h)
        assert float(g[1][i]) == pytest.approx(float(fd), rel=1e-5, abs=1e-6)


@settings(max_examples=100, deadline=None)
@given(
    st.lists(st.floats(-8, 8), min_size=4, max_size=4),
    st.lists(st.floats(-8, 8), min_size=2, max_size=2),
    st.floats(-10, 10),
    st.floats(-10, 10),
)
def test_raw_parametrisation_keeps_breakpoints_ordered(u, v, a, b):
    p = gm.share_from_raw(gm.ShareRaw(jnp.array(u), jnp.array(v), jnp.float64(a), jnp.float64(b)))
    yb = np.array([float(x) for x in p.yaw_breakpoints_deg])
    pb = np.array([float(x) for x in p.pitch_breakpoints_deg])
    assert np.all(np.diff(yb) > 0) and 0 < yb[0] and yb[-1] < 180
    assert np.all(np.diff(pb) > 0) and 0 < pb[0] and pb[-1] < 90
    assert 0 <= float(p.alpha) <= 1 and 0 <= float(p.beta) <= 1


def test_raw_round_trip():
    p = ShareParams((12.0, 28.0, 55.0, 140.0), (9.0, 22.0), 0.85, 0.9)
    q = gm.share_from_raw(gm.share_to_raw(p))
    np.testing.assert_allclose([float(x) for x in q.yaw_breakpoints_deg], p.yaw_breakpoints_deg)
    np.testing.assert_allclose([float(x) for x in q.pitch_breakpoints_deg], p.pitch_breakpoints_deg)
    assert float(q.alpha) == pytest.approx(0.85) and float(q.beta) == pytest.approx(0.9)
    batched = gm.share_to_raw(ShareParams(alpha=np.array([0.5, 0.6]), beta=np.array([0.7, 0.8])))
    assert batched.alpha_logit.shape == (2,)


def test_smooth_vmaps_over_subjects():
    raw = gm.share_to_raw(ShareParams())
    batch = jax.tree_util.tree_map(lambda x: jnp.stack([x, x + 0.1, x - 0.1]), raw)
    f = jax.vmap(lambda r: gm.smooth_share_angles(40.0, 15.0, gm.share_from_raw(r)).head_yaw_deg)
    assert f(batch).shape == (3,)


def test_share_angles_match_the_transition_goal_split_exactly():
    """share_angles and the transition model's goals are one formula (exact_split)."""
    from gazeshare.model import transition_segment_np

    yaw = np.array([-170.0, -60.0, -20.0, 0.0, 12.0, 40.0, 140.0])
    pitch = np.array([-30.0, -15.0, 5.0, 0.0, 12.0, 25.0, 8.0])
    want = share_angles(yaw, pitch, importance="medium")
    goal = transition_segment_np(yaw, pitch, importance=0.75).goal_deg
    np.testing.assert_array_equal(goal[..., 2], want.head_yaw_deg)
    np.testing.assert_array_equal(goal[..., 5], want.torso_pitch_deg)
    np.testing.assert_array_equal(goal[..., 6], want.root_yaw_deg)


def test_trajectory_has_the_share_angles_fields():
    from gazeshare.model import Trajectory

    assert Trajectory._fields == ShareAngles._fields
    assert type(Trajectory(*range(7))._replace(eye_yaw_deg=1.0)) is Trajectory
