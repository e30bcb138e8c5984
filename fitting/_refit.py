"""Warm-started refits on the exact model: the compiled program of the profile's fits.

A profile fit starts a hair away from an optimum the fit has already found: one parameter
is fixed a few standard errors from its estimate and every other free one (and the
channel offsets) is refitted. The estimate's own Gauss-Newton information already says
where the others go to first order (:func:`trace_start`: the conditional shift
``-H_nn^-1 H_nk d``), so a few Levenberg-Marquardt steps on the exact piecewise model
(:func:`._solver._stage`, the fit's own step) finish the job. :func:`refit_program` runs
them with no ranking of starts, no smooth stages and no noise re-estimation and a fixed
step bound, every row on its unit's data, in calls of one shape
(:data:`ROWS_PER_CALL` rows: one compile per trial count). Every row of a call runs at
most the same few steps, so a row that stops early wastes little.
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np

from . import _solver as S

REFIT_STEPS = 3
"""Levenberg-Marquardt steps of one pass of a warm-started refit (at most; a row whose
Gauss-Newton gap is already below the fit's stopping rule stops earlier) ..."""

REFIT_PASSES = 3
"""... and passes at most: a row that ran out of steps before the stopping rule fired goes
on from where it stopped in the next pass (the same compiled program), so the few refits
that must cross a kink get there without every row paying for their steps. A row whose
pass accepted no step stops there: the next pass would start from the same point with
the same damping and reject the same steps."""

ROWS_PER_CALL = 16
"""Refit rows per compiled call: every call has this shape (one compile per trial count),
the last padded with copies. A call runs until its slowest row stops, which favours small
calls; each call also costs its dispatch and transfers, which favours large ones; at a few
thousand rows a round, 16 wastes the least."""


def _refit_one(raw0, data, free, fixed, opts: S.Program, steps: int):
    """One row: ``steps`` Levenberg-Marquardt steps on the exact model from ``raw0``."""
    raw, n, done = S._stage(raw0, data, 0.0, free, fixed, opts, steps, exact=True)
    theta = S.theta_from_raw(raw, free, fixed)
    r = S._unit_residuals(theta, data, 0.0, opts, exact=True)
    moved = jnp.any(raw != jnp.where(free, raw0, 0.0))
    return dict(theta=theta, loss=0.5 * jnp.sum(r * r), steps=n, done=done, moved=moved)


@functools.partial(jax.jit, static_argnames=("opts", "steps"))
def refit_program(start_raw, data, free, fixed, opts: S.Program, steps: int):
    """Refit every row of every unit: ``start_raw``, ``free``, ``fixed`` (U, G, P) (G rows
    per unit), ``data`` a :class:`._solver.SolveData` of the U units. Returns ``theta`` (U,
    G, P), ``loss`` (U, G) (the robust loss with the pooling prior, at ``data``'s noise
    weights), ``steps`` (U, G), ``done`` (U, G): the stopping rule fired (converged or
    stalled) within the steps, and ``moved`` (U, G): a step was accepted."""
    def unit(s, d, f, x):
        return jax.vmap(lambda s1, f1, x1: _refit_one(s1, d, f1, x1, opts, steps))(s, f, x)

    return jax.vmap(unit)(start_raw, data, free, fixed)


def trace_start(theta, hess, free, k, value):
    """Where the other free parameters go when parameter ``k`` (R,) moves from ``theta``
    (R, P) to ``value`` (R,), to first order: ``theta_n - H_nn^-1 H_nk (value - theta_k)``,
    ``hess`` (R, P, P) the Gauss-Newton information at ``theta`` and ``n`` the free
    parameters other than ``k``. Rows whose ``H_nn`` is singular (or whose shift is not
    finite) keep their other parameters. Returns the start (R, P), ``k`` at ``value``."""
    r = np.arange(len(k))
    nu = np.array(free, dtype=bool, copy=True)
    nu[r, k] = False
    eye = np.eye(nu.shape[1], dtype=bool)
    h = np.asarray(hess, dtype=float)
    # the held and the profiled parameters' rows and columns become the identity
    a = np.where(nu[:, :, None] & nu[:, None, :], h, np.where(eye[None], 1.0, 0.0))
    b = np.where(nu, h[r, :, k], 0.0)
    delta = np.asarray(value, dtype=float) - theta[r, k]
    with np.errstate(all="ignore"):
        try:
            shift = -np.linalg.solve(a, b[..., None])[..., 0] * delta[:, None]
        except np.linalg.LinAlgError:
            shift = np.zeros_like(b)
    shift = np.where(nu & np.isfinite(shift).all(axis=1, keepdims=True), shift, 0.0)
    start = np.array(theta, dtype=float, copy=True) + shift
    start[r, k] = value
    return start
