"""Warm-started refits on the exact model: the profile's and the cross-validation's fits.

A profile fit starts a hair away from an optimum the fit has already found: one parameter
is fixed a few standard errors from its estimate and every other free one (and the
channel offsets) is refitted. The estimate's own Gauss-Newton information already says
where the others go to first order (:func:`trace_start`: the conditional shift
``-H_nn^-1 H_nk d``), so a few Levenberg-Marquardt steps on the exact piecewise model
finish the job. :meth:`._batch_solver.BatchSolver.warm_refit` runs them in the fit's own
compiled program (:func:`._solver.warm_schedule`: one exact stage of a few steps, no
ranking of starts, no noise re-estimation, no Jacobians of the result) and call shape,
so a fit compiles one program for every solve. Every row of a call runs at most the same
few steps, so a row that stops early wastes little.
"""

from __future__ import annotations

import numpy as np

REFIT_STEPS = 3
"""Levenberg-Marquardt steps of one pass of a warm-started refit (at most; a row whose
Gauss-Newton gap is already below the fit's stopping rule stops earlier) ..."""

REFIT_PASSES = 3
"""... and passes at most: a row that ran out of steps before the stopping rule fired goes
on from where it stopped in the next pass (the same compiled program), so the few refits
that must cross a kink get there without every row paying for their steps. A row whose
pass accepted no step stops there: the next pass would start from the same point with
the same damping and reject the same steps."""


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
