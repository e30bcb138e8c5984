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
