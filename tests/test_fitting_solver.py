"""The share solver's optimistix build (gazeshare.fitting._optx_lm): descent, search and the
statistical stopping rule, on small problems with a known least-squares optimum."""

from __future__ import annotations

import numpy as np
import pytest

jax = pytest.importorskip("jax")
import jax.numpy as jnp  # noqa: E402

X = np.linspace(0.0, 4.0, 60)
Y = 3.0 * np.exp(-0.7 * X) + 0.5 + np.random.default_rng(0).normal(0.0, 0.02, X.size)


def _resid(y, args):
    x, obs = args
    return (y[0] * jnp.exp(-y[1] * x) + y[2] - obs) / 0.02  # whitened: noise sigma 1


def _scipy_optimum():
    from scipy.optimize import least_squares

    return least_squares(lambda p: np.asarray(_resid(p, (X, Y))), [1.0, 1.0, 0.0],
                         xtol=1e-14, ftol=1e-14, gtol=1e-14).x


@pytest.fixture(scope="module")
def solve():
    from gazeshare.fitting import _optx_lm

    @jax.jit
    def run(y0, free):
        return _optx_lm.solve(_resid, y0, (jnp.asarray(X), jnp.asarray(Y)), free, 0.005, 40)

    @jax.jit
    def run_one(y0, free):
        return _optx_lm.solve(_resid, y0, (jnp.asarray(X), jnp.asarray(Y)), free, 0.005, 1)

    def call(y0, free=(True, True, True), one=False):
        return (run_one if one else run)(jnp.asarray(y0, jnp.asarray(X).dtype), jnp.asarray(free))

    return call


def test_converges_to_the_least_squares_optimum_by_the_gap_rule(solve):
    y, steps, ok = solve([1.0, 1.0, 0.0])
    assert bool(ok) and 0 < int(steps) < 40
    ref = _scipy_optimum()
    assert np.allclose(np.asarray(y), ref, rtol=2e-3, atol=2e-3)
    # the gap rule: the Gauss-Newton step still on offer is worth < 0.005 (whitened loss)
    from gazeshare.fitting._optx_lm import newton_gap

    jac = jax.jacfwd(_resid)(y, (jnp.asarray(X), jnp.asarray(Y)))
    r = _resid(y, (jnp.asarray(X), jnp.asarray(Y)))
    assert float(newton_gap(jac.T @ r, jac.T @ jac, jnp.ones(3, bool))) < 0.005


def test_a_warm_start_at_the_optimum_takes_no_step(solve):
    y, _, _ = solve([1.0, 1.0, 0.0])
    y2, steps, ok = solve(np.asarray(y))
    assert bool(ok) and int(steps) == 0
    assert np.array_equal(np.asarray(y2), np.asarray(y))


def test_held_coordinates_do_not_move(solve):
    y, _, ok = solve([1.0, 1.0, 0.25], free=(True, True, False))
    assert bool(ok) and float(y[2]) == 0.25
    # with the offset held at 0.25 the others still fit: better than the start
    r0 = float(jnp.sum(_resid(jnp.array([1.0, 1.0, 0.25]), (X, Y)) ** 2))
    assert float(jnp.sum(_resid(y, (X, Y)) ** 2)) < 0.01 * r0


def test_running_out_of_steps_is_reported(solve):
    _, steps, ok = solve([1.0, 1.0, 0.0], one=True)
    assert int(steps) == 1 and not bool(ok)


def test_the_step_is_capped_and_the_damping_floored():
    from gazeshare.fitting._optx_lm import MarquardtDescent, _DescentState

    free = jnp.array([True, True, False])
    d = MarquardtDescent(free, max_step=3.0)
    # a huge gradient on a flat direction (zero curvature): the floor damps it like the
    # typical one, and the step is cut to 3 raw units; the held coordinate stays
    h = jnp.diag(jnp.array([4.0, 0.0, 0.0]))
    st = _DescentState(jnp.array([1.0, 1e6, 5.0]), h, jnp.asarray(1.0))
    step, _ = d.step(jnp.asarray(1e3), st)  # lambda 1e-3
    step = np.asarray(step)
    assert np.isclose(np.abs(step).max(), 3.0) and step[2] == 0.0
    assert step[1] < 0 and abs(step[0]) < abs(step[1])
    # a small gradient: the plain damped Gauss-Newton step, not capped
    st = _DescentState(jnp.array([0.4, 0.0, 0.0]), h, jnp.asarray(1.0))
    step, _ = d.step(jnp.asarray(1e3), st)
    assert np.isclose(float(step[0]), -0.4 / (4.0 * (1 + 1e-3)), rtol=1e-5)


# A separable model: two shared parameters (a decay rate and a gain) and one offset per
# block of rows, the shape of the timing fit (timing fields and one onset per trial).
_BLOCKS, _ROWS = 5, 12
_T = np.linspace(0.0, 2.0, _ROWS)
_OBS = (2.0 * np.exp(-0.8 * _T)[None, :] + np.arange(_BLOCKS)[:, None] * 0.3
        + np.random.default_rng(1).normal(0.0, 0.05, (_BLOCKS, _ROWS)))


def _separable(y, args):
    t, obs = args
    fit = y[1] * jnp.exp(-y[0] * t)[None, :] + y[2:, None] ** 3  # each offset its block only
    return ((fit - obs) / 0.05).reshape(-1), None  # whitened: noise sigma 1


def test_the_separable_model_is_the_dense_one():
    """One tangent for every block's own parameter gives the Jacobian, gradient and
    Gauss-Newton Hessian of a tangent per parameter (exactly, columns held included)."""
    from gazeshare.fitting import _optx_lm

    args = (jnp.asarray(_T), jnp.asarray(_OBS))
    y = jnp.asarray([0.7, 1.8, 0.1, 0.6, 0.9, 1.0, 1.2])
    for free in (np.ones(7, bool), np.array([1, 0, 1, 1, 0, 1, 1], bool)):
        dense, _ = _optx_lm.gauss_newton_info(_separable, y, args, jnp.asarray(free))
        sep, _ = _optx_lm.separable_info(2)(_separable, y, args, jnp.asarray(free))
        np.testing.assert_allclose(sep.grad, dense.grad, rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(sep.hessian.as_matrix(), dense.hessian.as_matrix(),
                                   rtol=1e-12, atol=1e-12)
        assert float(sep.f) == pytest.approx(float(dense.f), rel=1e-14)


def test_the_blocks_sum_to_the_profiled_information():
    """Each block's information and score on the shared parameters, its own profiled out,
    sum to the Schur complement of the whole Gauss-Newton Hessian and its score."""
    from gazeshare.fitting import _optx_lm

    args = (jnp.asarray(_T), jnp.asarray(_OBS))
    y = jnp.asarray([0.7, 1.8, 0.1, 0.6, 0.9, 1.0, 1.2])
    free = jnp.ones(7, bool)
    info, score = _optx_lm.separable_blocks(_separable, y, args, free, 2)
    (r, _), h, g = _optx_lm.separable_normal(_separable, y, args, free, 2)
    h, g = np.asarray(h), np.asarray(g)
    schur = h[:2, :2] - h[:2, 2:] @ np.linalg.solve(h[2:, 2:], h[2:, :2])
    np.testing.assert_allclose(np.asarray(info).sum(0), schur, rtol=1e-10)
    profiled = g[:2] - h[:2, 2:] @ np.linalg.solve(h[2:, 2:], g[2:])
    np.testing.assert_allclose(np.asarray(score).sum(0), profiled, rtol=1e-10, atol=1e-12)


def test_the_separable_solve_reaches_the_optimum():
    from scipy.optimize import least_squares

    from gazeshare.fitting import _optx_lm

    args = (jnp.asarray(_T), jnp.asarray(_OBS))
    y0 = jnp.asarray([1.0, 1.0, 0.5, 0.5, 0.5, 0.5, 0.5])
    free = jnp.ones(7, bool)
    y, _, ok = jax.jit(lambda y0: _optx_lm.solve(
        lambda z, a: _separable(z, a)[0], y0, args, free, 1e-10, 60,
        info=_optx_lm.separable_info(2)))(y0)
    ref = least_squares(lambda z: np.asarray(_separable(z, args)[0]), np.asarray(y0),
                        xtol=1e-15, ftol=1e-15, gtol=1e-15).x
    assert bool(ok)
    # the standard errors are 0.01-0.05: the stopping rule leaves under 1e-3 of one
    np.testing.assert_allclose(np.asarray(y), ref, rtol=0, atol=1e-5)
