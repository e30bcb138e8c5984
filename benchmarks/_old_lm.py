"""The hand-written Levenberg-Marquardt loop the share solver used before the optimistix
build (gazeshare.fitting._optx_lm), kept here for bench_fitting.py's side-by-side
comparison only. Copied from fitting/_solver.py at commit 5452c5d (``_normal_eqs``,
``_lm_stage``); nothing in gazeshare imports it.

``old_loop()`` swaps it in for ``_solver._stage`` (the per-temperature solve), with a
separately compiled ``solve_scheduled``; on leaving, the optimistix build is back.
"""

from __future__ import annotations

import contextlib

import jax
import jax.numpy as jnp

from gazeshare.fitting import _solver as S
from gazeshare.fitting._optx_lm import newton_gap as _newton_gap
from gazeshare.fitting._solver import GAP_TOL, _MAX_STEP, _raw_residuals


def _normal_eqs(y, args, free, opts):
    """Loss, gradient and Gauss-Newton matrix at raw ``y``: one forward-mode Jacobian.

    ``jacfwd`` pushes 8 tangents through the residuals (one per parameter): far
    cheaper than reverse mode over the ~1,400 residuals of a unit.
    """
    def fn(z):
        r = _raw_residuals(z, args, opts)
        return r, r

    jac, r = jax.jacfwd(fn, has_aux=True)(y)
    jac = jac * free
    return 0.5 * (r @ r), jac.T @ r, jac.T @ jac


def _lm_stage(raw0, data, temperature, free, fixed, opts, max_steps, tol=None, exact=False,
              cap=None):
    """One Levenberg-Marquardt solve at a fixed temperature (own loop, see below).

    Marquardt-scaled damping on the 8 x 8 normal equations (Cholesky); a step is
    taken when the loss falls by at least 1e-4 of the predicted decrease; a unit
    stops when the Gauss-Newton step still on offer is worth less than
    ``tol`` (default ``GAP_TOL / 2``, whitened units), or after ``max_steps``. A
    warm start that already satisfies this costs one Jacobian and no step.
    ``exact``: the exact piecewise model instead of the smooth one (the final polish).
    ``cap``: a traced step limit (at most ``max_steps``), as in ``_solver._stage``.
    """
    args = (data, temperature, free, fixed, exact)
    limit = max_steps if cap is None else cap
    y0 = jnp.where(free, raw0, 0.0)
    f0, g0, h0 = _normal_eqs(y0, args, free, opts)
    tol = 0.5 * GAP_TOL if tol is None else tol
    done0 = _newton_gap(g0, h0, free) < tol
    lam0 = jnp.asarray(1e-3, dtype=f0.dtype)

    def cond(s):
        i, _, _, _, _, _, done = s
        return (i < limit) & ~done

    def body(s):
        i, y, f, g, h, lam, done = s
        dg = jnp.diag(h)
        # Marquardt scaling, floored at the mean curvature: a direction the data
        # hardly see (a saturated weight, a breakpoint at its floor) is damped like
        # a typical one, not sent off to infinity.
        floor = jnp.sum(dg * free) / jnp.maximum(jnp.sum(free), 1) + 1e-9
        damp = lam * jnp.maximum(dg, floor)
        a = h + jnp.diag(jnp.where(free, damp, 1.0))
        step = -jax.scipy.linalg.cho_solve(jax.scipy.linalg.cho_factor(a), g) * free
        step = jnp.where(jnp.isfinite(step), step, 0.0)
        # and no step longer than _MAX_STEP raw units (~30 deg) in any coordinate
        step = step * jnp.minimum(1.0, _MAX_STEP / (jnp.max(jnp.abs(step)) + 1e-12))
        y1 = y + step
        f1, g1, h1 = _normal_eqs(y1, args, free, opts)
        pred = -(g @ step + 0.5 * step @ (h @ step))
        rho = (f - f1) / jnp.maximum(pred, 1e-30)
        take = jnp.isfinite(f1) & (rho > 1e-4) & (pred > 0)
        y, f, g, h = (jnp.where(take, new, old) for new, old in
                      ((y1, y), (f1, f), (g1, g), (h1, h)))
        lam = jnp.where(take, lam * jnp.maximum(1.0 / 3.0, 1.0 - (2.0 * rho - 1.0) ** 3),
                        lam * 4.0)
        lam = jnp.clip(lam, 1e-9, 1e12)
        done = (_newton_gap(g, h, free) < tol) | (lam >= 1e12) | (pred <= 0) & (lam > 1e3)
        return i + 1, y, f, g, h, lam, done

    i, y, _, _, _, _, done = jax.lax.while_loop(
        cond, body, (jnp.asarray(0), y0, f0, g0, h0, lam0, done0))
    return jnp.where(free, y, 0.0), i, done


def _old_stage(raw0, data, temperature, free, fixed, opts, max_steps, tol=None, exact=False,
               cap=None):
    return _lm_stage(raw0, data, temperature, free, fixed, opts, max_steps, tol, exact, cap)


_old_solve_scheduled = jax.jit(
    lambda starts_raw, data, free, fixed, sched, opts: _SOLVE(starts_raw, data, free, fixed,
                                                              sched, opts),
    static_argnames=("opts",))
"""A jitted copy of ``solve_scheduled`` with its own compile cache: traced (once per shape)
while ``old_loop`` has swapped the hand-written loop in, so both builds stay compiled."""
_SOLVE = S.solve_scheduled.__wrapped__


@contextlib.contextmanager
def old_loop():
    """Within: fit_share runs the hand-written loop (same stages, same residuals)."""
    stage, units = S._stage, S.solve_scheduled
    S._stage, S.solve_scheduled = _old_stage, _old_solve_scheduled
    try:
        yield
    finally:
        S._stage, S.solve_scheduled = stage, units
