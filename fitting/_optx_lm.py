"""The share solver's Levenberg-Marquardt, built from optimistix's parts.

:class:`ShareLM` is an :class:`optimistix.AbstractLeastSquaresSolver` run by
:func:`optimistix.least_squares`, which owns the loop, ``max_steps``, ``throw=False``
and the adjoint. Each step evaluates the residuals and their Jacobian once (forward
mode: one tangent per parameter, or see below), forms the Gauss-Newton model
``f = |r|^2 / 2``, ``g = J'r``, ``H = J'J`` (an ``optimistix.FunctionInfo.EvalGradHessian``), and hands it to its
two parts, an optimistix descent and search (the pattern of
``optimistix.LevenbergMarquardt``):

- :class:`MarquardtDescent` (the descent): the damped 8 x 8 normal equations
  ``(J'J + lambda D) d = -J'r`` solved with lineax, ``D`` the Marquardt scaling
  ``diag(J'J)`` floored at the mean curvature (a direction the data hardly see, a
  saturated weight or a breakpoint at its floor, is damped like a typical one
  instead of being sent off to infinity), held parameters untouched, and no step
  longer than ``max_step`` raw units (~30 deg) in any coordinate. At each point it
  also prices the Gauss-Newton step still on offer, ``0.5 g' H^-1 g`` (the *gap*),
  for the termination.
- :class:`GainRatioSearch` (the search): accepts a step when the loss falls by at
  least ``1e-4`` of the decrease the Gauss-Newton model predicted, and moves the
  damping ``lambda`` by Nielsen's rule (``x max(1/3, 1 - (2 rho - 1)^3)`` after an
  accepted step, ``x 4`` after a rejected one). The step size it hands the descent is
  ``1 / lambda``, as for ``optimistix.DampedNewtonDescent``.
- :meth:`ShareLM.terminate` (the termination): the statistical stopping rule. A
  solve stops when the gap is below ``gap_tol`` (whitened units: the estimate is
  within about 0.1 standard error of the optimum), or when the damping has run away
  (``lambda >= 1e12``, or no decrease predicted with ``lambda > 1e3``): a stalled
  solve. A warm start that already satisfies the rule costs one Jacobian.

Why not ``optimistix.AbstractGaussNewton`` (which this solver was until 2026-12-18):
its state carries the residuals and a ``jax.linearize`` Jacobian operator of every
accepted point (with the linearisation's intermediates), re-applies it for the
search's prediction and materialises it for the descent, every step; under ``vmap``
the loop selects all of that for every row on every step. The profile refits, which
are tens of thousands of short solves, ran 1.3-1.4x the time of the hand-written loop
(``benchmarks/README.md``, 2026-12-18 night). This state holds the 8 x 8 model only.

The Jacobian's tangents are the solver's ``info`` (:func:`gauss_newton_info`, one per
parameter, by default): :func:`separable_info` serves residuals whose trailing parameters
each move their own block of rows (the timing fit's trial onsets) with one tangent for
all of them.

``optimistix.least_squares`` counts the first evaluation as a step; :func:`solve`
passes ``max_steps + 1`` and reports the trial steps (``num_steps - 1``).

This module imports optimistix; :mod:`gazeshare.fitting._solver` imports it only when
the solver is traced (a cached, exported solver needs neither).
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import lineax as lx
import optimistix as optx

_LAMBDA0 = 1e-3
_LAMBDA_MIN, _LAMBDA_MAX = 1e-9, 1e12
_ACCEPT = 1e-4  # accept when the actual decrease is >= this fraction of the predicted one


def newton_gap(g, h, free):
    """``0.5 g' H^-1 g``: the loss decrease the Gauss-Newton step still offers."""
    a = h + jnp.diag(jnp.where(free, 1e-9 * (1.0 + jnp.diag(h)), 1.0))
    c = jax.scipy.linalg.cho_factor(a)
    return 0.5 * g @ jax.scipy.linalg.cho_solve(c, g)


class _DescentState(NamedTuple):
    grad: jax.Array  # (p,) J'r at the accepted point (held coordinates 0)
    hess: jax.Array  # (p, p) J'J there
    gap: jax.Array  # 0.5 g' H^-1 g there


class MarquardtDescent(optx.AbstractDescent):
    """Damped Gauss-Newton step on the normal equations, Marquardt-scaled and capped."""

    free: jax.Array  # (p,) bool: the parameters this unit fits
    max_step: float = 3.0
    linear_solver: lx.AbstractLinearSolver = lx.Cholesky()

    def init(self, y, f_info_struct):
        del f_info_struct
        p = y.shape[-1]
        return _DescentState(jnp.zeros_like(y), jnp.zeros((p, p), y.dtype),
                             jnp.asarray(jnp.inf, y.dtype))

    def query(self, y, f_info, state):
        """At ``y``, from its Gauss-Newton model (``f_info``: an ``EvalGradHessian`` whose
        gradient and Hessian are zero in the held coordinates, :func:`gauss_newton_info`)."""
        del state
        g = f_info.grad.astype(y.dtype)
        h = f_info.hessian.as_matrix().astype(y.dtype)
        return _DescentState(g, h, newton_gap(g, h, self.free))

    def step(self, step_size, state):
        free = self.free
        lam = 1.0 / step_size
        dg = jnp.diag(state.hess)
        floor = jnp.sum(dg * free) / jnp.maximum(jnp.sum(free), 1) + 1e-9
        damp = jnp.where(free, lam * jnp.maximum(dg, floor), 1.0)
        op = lx.MatrixLinearOperator(state.hess + jnp.diag(damp), lx.positive_semidefinite_tag)
        sol = lx.linear_solve(op, state.grad, self.linear_solver, throw=False)
        d = jnp.where(free & jnp.isfinite(sol.value), -sol.value, 0.0)
        d = d * jnp.minimum(1.0, self.max_step / (jnp.max(jnp.abs(d)) + 1e-12))
        return d, optx.RESULTS.successful


class _SearchState(NamedTuple):
    lam: jax.Array  # the damping lambda
    stalled: jax.Array  # bool: the damping ran away


class GainRatioSearch(optx.AbstractSearch):
    """Accept on the gain ratio; Nielsen's damping update; step size ``1 / lambda``."""

    lambda0: float = _LAMBDA0

    def init(self, y, f_info_struct):
        del f_info_struct
        return _SearchState(jnp.asarray(self.lambda0, y.dtype), jnp.array(False))

    def step(self, first_step, y, y_eval, f_info, f_eval_info, state):
        d = y_eval - y
        # predicted decrease -(g'd + d'J'Jd / 2) of the Gauss-Newton model at ``y``, written
        # without 0.5|r|^2 - 0.5|r+Jd|^2 (which cancels in float32 when the loss is large
        # and the step small)
        pred = -(f_info.compute_grad_dot(d) + 0.5 * d @ f_info.hessian.mv(d))
        f, f1 = f_info.as_min(), f_eval_info.as_min()
        rho = (f - f1) / jnp.maximum(pred, 1e-30)
        take = jnp.isfinite(f1) & (rho > _ACCEPT) & (pred > 0)
        lam = jnp.where(take, state.lam * jnp.maximum(1.0 / 3.0, 1.0 - (2.0 * rho - 1.0) ** 3),
                        state.lam * 4.0)
        lam = jnp.clip(lam, _LAMBDA_MIN, _LAMBDA_MAX)
        stalled = (lam >= _LAMBDA_MAX) | (pred <= 0) & (lam > 1e3)
        # the first call only evaluates the starting point: take it, keep lambda
        lam = jnp.where(first_step, state.lam, lam)
        accept = first_step | take
        stalled = ~first_step & stalled
        return 1.0 / lam, accept, optx.RESULTS.successful, _SearchState(lam, stalled)


def gauss_newton_info(fn, y, args, free):
    """The Gauss-Newton model of ``0.5 |r|^2`` at ``y`` (a 1-D array), ``fn(y, args) ->
    (r, aux)`` with ``r`` 1-D: ``(EvalGradHessian(f, J'r, J'J), aux)``, the Jacobian from
    one forward-mode pass (one tangent per parameter) and zero in the columns not
    ``free``."""
    def f(z):
        r, aux = fn(z, args)
        return r, (r, aux)

    jac, (r, aux) = jax.jacfwd(f, has_aux=True)(y)
    jac = jac * free
    h = lx.MatrixLinearOperator((jac.T @ jac).astype(y.dtype), lx.positive_semidefinite_tag)
    return optx.FunctionInfo.EvalGradHessian(0.5 * (r @ r), (jac.T @ r).astype(y.dtype), h), aux


def separable_info(n_shared):
    """A Gauss-Newton model for residuals whose parameters after the first ``n_shared``
    act each on its own block of rows: ``r`` reshapes to ``(n_blocks, rows)`` and
    parameter ``n_shared + b`` moves block ``b`` only (a nuisance per trial, such as its
    onset). The Jacobian takes ``n_shared + 1`` tangents instead of one per parameter:
    one tangent moving every block parameter at once gives each block's own column,
    since no block sees another's parameter. Returns a function like
    :func:`gauss_newton_info`; :func:`separable_blocks` gives the per-block pieces."""
    def info(fn, y, args, free):
        (r, aux), h, g = separable_normal(fn, y, args, free, n_shared)
        h = lx.MatrixLinearOperator(h.astype(y.dtype), lx.positive_semidefinite_tag)
        return optx.FunctionInfo.EvalGradHessian(0.5 * (r @ r), g.astype(y.dtype), h), aux

    return info


def _separable_jacobian(fn, y, args, free, n_shared):
    """``(r, aux)``, the shared columns ``(n_blocks, rows, n_shared)``, each block's own
    column ``(n_blocks, rows)`` and the residuals by block, zero where not ``free``."""
    n_blocks = y.shape[-1] - n_shared
    tangents = jnp.concatenate([jnp.eye(n_shared, y.shape[-1], dtype=y.dtype),
                                jnp.concatenate([jnp.zeros((1, n_shared), y.dtype),
                                                 jnp.ones((1, n_blocks), y.dtype)], 1)])
    (r, aux), jvp = jax.vmap(lambda t: jax.jvp(lambda z: fn(z, args), (y,), (t,)),
                             out_axes=((None, None), 0))(tangents * free)
    jvp = jvp[0].reshape(n_shared + 1, n_blocks, -1)
    own = jvp[n_shared]
    return (r, aux), jnp.moveaxis(jvp[:n_shared], 0, -1), own, r.reshape(own.shape)


def separable_normal(fn, y, args, free, n_shared):
    """``((r, aux), J'J, J'r)`` of a separable model (:func:`separable_info`), from
    ``n_shared + 1`` tangents; zero in the rows and columns not ``free``."""
    ra, shared, own, rb = _separable_jacobian(fn, y, args, free, n_shared)
    a = jnp.einsum("brp,brq->pq", shared, shared)
    b = jnp.einsum("br,brp->bp", own, shared)
    h = jnp.block([[a, b.T], [b, jnp.diag(jnp.sum(own * own, axis=1))]])
    g = jnp.concatenate([jnp.einsum("brp,br->p", shared, rb), jnp.sum(own * rb, axis=1)])
    return ra, h, g


def separable_blocks(fn, y, args, free, n_shared):
    """Per block ``b`` of a separable model (see :func:`separable_info`): its
    Gauss-Newton information on the shared parameters with its own parameter profiled
    out, ``(n_blocks, n_shared, n_shared)``, and its score ``J'r`` on them, likewise
    profiled, ``(n_blocks, n_shared)``. They sum to the profiled information and score of
    every block together: the pieces a variance clustered by block is made of."""
    _, shared, own, rb = _separable_jacobian(fn, y, args, free, n_shared)
    a = jnp.einsum("brp,brq->bpq", shared, shared)
    b = jnp.einsum("br,brp->bp", own, shared)
    d = jnp.sum(own * own, axis=1)
    inv_d = jnp.where(d > 0, 1.0 / jnp.where(d > 0, d, 1.0), 0.0)
    info = a - jnp.einsum("bp,bq,b->bpq", b, b, inv_d)
    score = jnp.einsum("brp,br->bp", shared, rb) - b * (inv_d * jnp.sum(own * rb, axis=1))[:, None]
    return info, score


class _ShareLMState(NamedTuple):
    first_step: jax.Array  # bool: the next evaluation is the starting point's
    y_eval: jax.Array  # the point the next step evaluates
    f_info: optx.FunctionInfo.EvalGradHessian  # the model at the accepted point
    aux: object
    descent_state: _DescentState
    search_state: _SearchState
    num_steps: jax.Array
    result: optx.RESULTS


def _where(pred, a, b):
    return jax.tree_util.tree_map(lambda x, y: jnp.where(pred, x, y), a, b)


class ShareLM(optx.AbstractLeastSquaresSolver):
    """Levenberg-Marquardt with our damping, step cap and statistical stopping rule."""

    rtol: float
    atol: float
    norm: object
    descent: MarquardtDescent
    search: GainRatioSearch
    gap_tol: float
    step_cap: object  # None, or a (traced) count of trial steps: a run-time max_steps
    info: object  # (fn, y, args, free) -> (EvalGradHessian, aux): the Gauss-Newton model

    def __init__(self, free, gap_tol, *, max_step=3.0, linear_solver=None, step_cap=None,
                 info=None):
        self.rtol = self.atol = 0.0  # unused: terminate() is the statistical rule
        self.norm = optx.max_norm
        self.descent = MarquardtDescent(free, max_step,
                                        lx.Cholesky() if linear_solver is None else linear_solver)
        self.search = GainRatioSearch()
        self.gap_tol = gap_tol
        self.step_cap = step_cap
        self.info = gauss_newton_info if info is None else info

    def init(self, fn, y, args, options, f_struct, aux_struct, tags):
        del fn, args, options, f_struct, tags
        p = y.shape[-1]
        zero = jnp.zeros((), y.dtype)
        f_info = optx.FunctionInfo.EvalGradHessian(
            zero, jnp.zeros_like(y),
            lx.MatrixLinearOperator(jnp.zeros((p, p), y.dtype), lx.positive_semidefinite_tag))
        return _ShareLMState(
            first_step=jnp.array(True), y_eval=y, f_info=f_info,
            aux=jax.tree_util.tree_map(lambda s: jnp.zeros(s.shape, s.dtype), aux_struct),
            descent_state=self.descent.init(y, None), search_state=self.search.init(y, None),
            num_steps=jnp.array(0), result=optx.RESULTS.successful)

    def step(self, fn, y, args, options, state, tags):
        del options, tags
        f_eval_info, aux_eval = self.info(fn, state.y_eval, args, self.descent.free)
        step_size, accept, search_result, search_state = self.search.step(
            state.first_step, y, state.y_eval, state.f_info, f_eval_info, state.search_state)
        # The evaluated point's model is priced every step (8 x 8: cheap) and selected, not
        # branched on: under vmap a branch on ``accept`` runs both sides anyway.
        queried = self.descent.query(state.y_eval, f_eval_info, state.descent_state)
        y, f_info, aux, descent_state = _where(
            accept, (state.y_eval, f_eval_info, aux_eval, queried),
            (y, state.f_info, state.aux, state.descent_state))
        y_descent, descent_result = self.descent.step(step_size, descent_state)
        result = optx.RESULTS.where(search_result == optx.RESULTS.successful, descent_result,
                                    search_result)
        state = _ShareLMState(first_step=jnp.array(False), y_eval=y + y_descent, f_info=f_info,
                              aux=aux, descent_state=descent_state, search_state=search_state,
                              num_steps=state.num_steps + 1, result=result)
        return y, state, aux

    def terminate(self, fn, y, args, options, state, tags):
        del fn, y, args, options, tags
        done = (state.descent_state.gap < self.gap_tol) | state.search_state.stalled
        rule = ~state.first_step & done
        if self.step_cap is None:
            return rule, state.result
        # The run-time cap ends the loop where a static max_steps = cap + 1 would (after
        # the first evaluation and cap trial steps), with the result that would give.
        capped = state.num_steps >= self.step_cap + 1
        ran_out = capped & ~rule & (state.result == optx.RESULTS.successful)
        return rule | capped, optx.RESULTS.where(
            ran_out, optx.RESULTS.nonlinear_max_steps_reached, state.result)

    def postprocess(self, fn, y, aux, args, options, state, tags, result):
        del fn, args, options, state, tags, result
        return y, aux, {}


def solve(fn, y0, args, free, gap_tol, max_steps, *, max_step=3.0, linear_solver=None,
          cap=None, info=None):
    """One solve of ``fn`` (residuals of raw parameters) from ``y0``.

    ``max_steps`` (static) bounds the loop; ``cap`` (a traced count, at most
    ``max_steps``) stops it as ``max_steps = cap`` would, without a compile per value.
    ``gap_tol`` may be traced too. Returns ``(y, trial_steps, ok)``: ``ok`` when the
    stopping rule fired (converged or stalled) before the step limit, with a finite
    result.
    """
    solver = ShareLM(free, gap_tol, max_step=max_step, linear_solver=linear_solver,
                     step_cap=cap, info=info)
    sol = optx.least_squares(fn, solver, y0, args=args, max_steps=max_steps + 1, throw=False)
    steps = jnp.maximum(sol.stats["num_steps"] - 1, 0)
    return sol.value, steps, sol.result == optx.RESULTS.successful


__all__ = ["GainRatioSearch", "MarquardtDescent", "ShareLM", "gauss_newton_info",
           "newton_gap", "separable_blocks", "separable_info", "separable_normal",
           "solve"]
