"""Profile-likelihood intervals for the share parameters.

A Gauss-Newton (Wald) interval ``theta +- 1.96 se`` assumes the loss is quadratic
in every parameter out to two standard errors. For a breakpoint of the piecewise
model informed by a handful of trials, or by noisy ones, it is not: the loss is
flat on one side and steep on the other, and Wald intervals undercover (measured
in ``benchmarks/bench_coverage.py``: 0.83 for c1 at 40 trials, 0.89 for b2 at 3 deg
noise). The profile interval asks the data directly: parameter ``k`` is fixed at a
grid of values around the estimate, every other free parameter (and the channel
offsets) is refitted, and the interval is where the robust likelihood-ratio
statistic stays below the chi-square(1) 95% point.

Statistic (Huber's M-estimator; Ronchetti 1982's drop in dispersion):
``LR(v) = 2 [L(v) - L(theta_hat)] / (s^2 mean(psi'))`` with ``L`` the whitened
robust loss (plus the partial-pooling prior) at the fit's final noise weights and
``s^2`` the same residual scale as the Wald covariance, so that LR equals the Wald
``z^2`` wherever the loss is quadratic. Each side's bound is where the signed root
``sign(v - theta_hat) sqrt(LR)`` crosses +-1.96 (or the t quantile).

The bound is searched for, not read off a fixed grid (:class:`_Sides`): the first profile
fit sits at the Wald bound, and the signed root there says how far off it is; the next sits
where the secant through the points so far reaches the critical value (inside a crossing,
where the interpolation does), for at most :data:`MAX_ROUNDS` rounds, until a root lies
within :data:`ROOT_TOL` of the critical value or two points :data:`BRACKET_SE` standard
errors apart bracket it. Most sides take one or two profile fits, where a grid took five.
Each round is one batched solve of every side still open, of every unit
(:meth:`._batch_solver.BatchSolver.warm_refit`): a few Levenberg-Marquardt steps on the
exact model (:mod:`._refit`) from where the estimate's Gauss-Newton information moves the
other parameters to (:func:`._refit.trace_start`), from the nearest point refitted already.
"""

from __future__ import annotations

import dataclasses
from typing import NamedTuple

import numpy as np

from . import _layout as L
from . import _solver as S
from ._layout import N_PARAMS, Z95

def _domain(params) -> np.ndarray:
    return np.array([[S._B_MIN, p.domain.limit - 1.0] if p.domain.kind == "chain"
                     else [p.domain.fit_range[0] + 1e-3, p.domain.fit_range[1] - 1e-3]
                     for p in params])


_DOMAIN = _domain(L.PARAMETERS)
"""(8, 2) where a profile or posterior grid point of the paper's model may lie: a
breakpoint 1 deg inside its axis, a weight just inside its fitted range."""
_DOMAINS = {len(ps): _domain(ps) for ps in (L.PARAMETERS, L.EYE_RANGE_PARAMETERS)}
"""Parameter count -> its model's (P, 2) grid domain (the eye-range model's weights and
own parameters just inside their fitted ranges)."""


def _domain_of(p: int) -> np.ndarray:
    """The (p, 2) grid domain of a parameter vector of ``p``: its model's, or the leading
    ``p`` rows of the paper's."""
    return _DOMAINS[p] if p in _DOMAINS else _DOMAIN[:p]


@dataclasses.dataclass
class Profile:
    lo: np.ndarray  # (U, 8) lower bound (NaN where not profiled)
    hi: np.ndarray  # (U, 8)
    lo_open: np.ndarray  # (U, 8) bool: the statistic never reached 1.96 below (bound = grid end)
    hi_open: np.ndarray
    better: np.ndarray  # (U,) lowest loss found by any profile fit minus the estimate's (< 0: a better optimum)
    better_theta: np.ndarray  # (U, 8) the parameters of that lowest profile fit

    def with_rows(self, idx, part: "Profile") -> "Profile":
        """This profile with the units ``idx`` replaced by ``part``'s rows."""
        out = {}
        for f in dataclasses.fields(self):
            arr = np.array(getattr(self, f.name), copy=True)
            arr[idx] = getattr(part, f.name)
            out[f.name] = arr
        return Profile(**out)


def profile_opts(opts: S.SolverOptions) -> S.SolverOptions:
    """Solver options of a profile fit: warm start, final noise weights held, exact model."""
    return dataclasses.replace(opts, temperatures_deg=(opts.temperatures_deg[-1],),
                               estimate_sigma=False, polish_steps=0, exact_grid=True,
                               exact_polish=True)


MAX_ROWS = 4096
"""Profile fits per batched solve: a large cohort is profiled in blocks of units, so memory
stays that of a fit of this many units (10,000 subjects x 8 parameters x 10 grid points in
one solve would need ~80x the fit's memory)."""


def profile_intervals(solver, theta, std, free, shown, prior_theta, inv_sigma, mu,
                      prior_isd, out, n_valid, n_off, crit=None) -> Profile:
    """Profile intervals of every ``shown`` (U, 8) parameter.

    ``solver``: the fit's :class:`._batch_solver.BatchSolver` (it runs the refits);
    ``theta``/``std`` the
    estimate and its Wald standard errors; ``out`` the final solve's output (loss,
    psi2, dpsi_mean) at the noise weights ``inv_sigma``. Units are taken in blocks of at
    most :data:`MAX_ROWS` profile fits. ``crit`` (U, 8): the value of the signed root at
    each bound (default :data:`Z95`; a t quantile where the variance has few degrees of
    freedom).
    """
    crit = np.full(theta.shape, Z95) if crit is None else np.asarray(crit, dtype=float)
    rows = (shown & np.isfinite(std) & (std > 0)).sum(axis=1) * 2 + 1
    parts = _in_blocks(rows, solver, out, lambda b, solver_b, out_b: _profile_block(
        solver_b, theta[b], std[b], free[b], shown[b], prior_theta[b],
        inv_sigma[b], mu[b], prior_isd[b], out_b, n_valid[b], n_off[b], crit[b]))
    if len(parts) == 1:
        return parts[0][1]
    return Profile(*(np.concatenate([getattr(p, f.name) for _, p in parts])
                     for f in dataclasses.fields(Profile)))


_OUT_KEYS = ("loss", "psi2", "dpsi_mean", "jtj")
"""What the profile and the posterior grids read of the final solve's outputs (``jtj``, the
Gauss-Newton information that moves a profile fit's start, where the solve has one)."""


def _blocks(rows):
    """Consecutive unit blocks with at most :data:`MAX_ROWS` refits each (``rows`` per unit)."""
    blocks, start, acc = [], 0, 0
    for i in range(len(rows)):
        if acc + rows[i] > MAX_ROWS and i > start:
            blocks.append(np.arange(start, i))
            start, acc = i, 0
        acc += rows[i]
    blocks.append(np.arange(start, len(rows)))
    return blocks


def _in_blocks(rows, solver, out, call):
    """``call(b, solver_b, out_b)`` for each block of :func:`_blocks` (``rows`` refits per
    unit): ``b`` indexes the block's units in the (U, ...) arrays, ``solver_b`` and ``out_b``
    are the solver of those units and their rows of ``out`` (loss, psi2, dpsi_mean). One
    block: every unit as it is (``b`` a full slice, no copies). Returns
    ``[(b, result), ...]``."""
    blocks = _blocks(rows)
    if len(blocks) == 1:
        return [(slice(None), call(slice(None), solver, out))]
    return [(idx, call(idx, solver.subset(idx),
                       {k: np.asarray(out[k])[idx] for k in _OUT_KEYS if k in out}))
            for idx in blocks]


def _profile_block(solver, theta, std, free, shown, prior_theta, inv_sigma, mu,
                   prior_isd, out, n_valid, n_off, crit) -> Profile:
    u = theta.shape[0]
    lo = np.full(theta.shape, np.nan)
    hi = np.full(theta.shape, np.nan)
    lo_open = np.zeros(theta.shape, dtype=bool)
    hi_open = np.zeros(theta.shape, dtype=bool)
    better = np.zeros(u)
    better_theta = np.array(theta, dtype=float, copy=True)
    on = shown & np.isfinite(std) & (std > 0)
    if not on.any():
        return Profile(lo, hi, lo_open, hi_open, better, better_theta)
    theta = np.asarray(theta, dtype=float)
    scale = _lr_scale(out, free, n_valid, n_off)
    sides = _Sides.start(theta, std, on, crit)
    ref = np.asarray(out["loss"], dtype=float)
    for rnd in range(MAX_ROUNDS):
        todo = sides.todo & on[..., None]
        if not todo.any():
            break
        loss, ref_fit, th = _refit_sides(solver, todo, theta, free, prior_theta, inv_sigma,
                                         mu, prior_isd, out, sides, with_ref=rnd == 0)
        if ref_fit is not None:  # the reference: a free refit from the estimate, these weights
            ref = np.fmin(ref, ref_fit)
        root = np.sqrt(2.0 * np.maximum(loss - ref[:, None, None], 0.0) / scale[:, None, None])
        sides.add(todo, loss, np.where(np.isfinite(loss), root, np.nan), th)
    bound, open_ = sides.bounds()
    lo[on] = (theta - bound[..., 0])[on]
    hi[on] = (theta + bound[..., 1])[on]
    lo_open[on], hi_open[on] = open_[..., 0][on], open_[..., 1][on]
    # the lowest loss any profile fit found (a lower optimum than the estimate's)
    low = np.where(np.isfinite(sides.loss), sides.loss, np.inf).reshape(u, -1)
    j = np.argmin(low, axis=1)
    gain = low[np.arange(u), j] - ref
    hit = np.isfinite(gain) & (gain < 0)
    better[hit] = gain[hit]
    better_theta[hit] = sides.theta.reshape(u, -1, theta.shape[1])[hit, j[hit]]
    return Profile(lo, hi, lo_open, hi_open, better, better_theta)


MAX_ROUNDS = 4
"""Rounds of the search for each bound (one batched refit of every side still open)."""
ROOT_TOL = 0.1
"""A bound is settled once a profile fit's signed root lies within this of the critical
value next to it (about 2.5% of the bound's distance from the estimate) ..."""
BRACKET_SE = 1.0
"""... or once it lies between two refits at most this many Wald standard errors apart
(the signed root is read between them by linear interpolation, as between the points of a
grid this far apart)."""
STRIDE = 1.1
"""A side short of the critical value goes at least this factor further out each round."""
FAR_SE = 6.0
"""The search goes no further than this many Wald standard errors (nor past the domain):
a side whose statistic stays below the critical value there is open."""
_SIGN = np.array([-1.0, 1.0])


class _Reading(NamedTuple):
    """What the points of each side (U, P, 2) say so far."""

    crossed: np.ndarray  # the statistic reached the critical value at some point
    at: np.ndarray  # where it first does, going outward (interpolated; else the last point)
    near: np.ndarray  # |root - z| at the closest point beside that crossing
    width: np.ndarray  # the distance between the two points around it
    last_d: np.ndarray  # the furthest point: its distance and root
    last_r: np.ndarray
    slope: np.ndarray  # the root's slope between the two furthest points


@dataclasses.dataclass
class _Sides:
    """The points evaluated on each side of each profiled cell, by distance from the
    estimate: (U, P, 2, R) arrays (side 0 below, side 1 above; R rounds)."""

    est: np.ndarray  # (U, P) the estimate
    sd: np.ndarray  # (U, P, 1) its Wald standard error
    z: np.ndarray  # (U, P, 1) the critical value
    far: np.ndarray  # (U, P, 2) the furthest distance searched
    next_d: np.ndarray  # (U, P, 2) the distance of the next refit
    todo: np.ndarray  # (U, P, 2) bool: the side's bound is not settled
    dist: np.ndarray  # (U, P, 2, R) distances evaluated (NaN: none)
    root: np.ndarray  # (U, P, 2, R) the signed root there (NaN: failed)
    loss: np.ndarray  # (U, P, 2, R)
    theta: np.ndarray  # (U, P, 2, R, P) the profile fits' parameters

    @classmethod
    def start(cls, theta, std, on, crit):
        """The first refit of each side at the Wald bound ``crit x std``."""
        u, p = theta.shape
        dom = _domain_of(p)
        edge = np.stack([theta - dom[:, 0], dom[:, 1] - theta], axis=-1)
        sd = np.where(on, std, 0.0)[..., None]
        far = np.clip(np.minimum(FAR_SE * sd, edge), 0.0, None)
        z = np.where(on, crit, Z95)[..., None]
        shape = (u, p, 2, MAX_ROUNDS)
        return cls(est=theta, sd=sd, z=z, far=far, next_d=np.minimum(z * sd, far),
                   todo=np.broadcast_to(on[..., None], (u, p, 2)).copy(),
                   dist=np.full(shape, np.nan), root=np.full(shape, np.nan),
                   loss=np.full(shape, np.nan), theta=np.full(shape + (p,), np.nan))

    def values(self):
        """The parameter value of each side's next refit (U, P, 2)."""
        return self.est[..., None] + _SIGN * self.next_d

    def nearest(self):
        """The evaluated point nearest each side's next refit: its parameters (U, P, 2, P),
        the estimate where none is nearer."""
        done = ~np.isnan(self.dist) & ~np.isnan(self.root)
        gap = np.abs(np.where(done, self.dist, np.inf) - self.next_d[..., None])
        j = np.argmin(gap, axis=-1)
        take = np.take_along_axis(gap, j[..., None], -1)[..., 0] < self.next_d
        th = np.take_along_axis(self.theta, j[..., None, None], 3)[:, :, :, 0]
        return np.where(take[..., None], th, self.est[:, None, None, :])

    def add(self, todo, loss, root, theta):
        """Record the refits of the ``todo`` sides, and choose each one's next distance:
        inside a crossing, the interpolated root; short of one, the secant through the two
        furthest points (at least :data:`STRIDE` x further out), up to the far end."""
        idx = np.nonzero(todo)
        slot = idx + (np.argmax(np.isnan(self.dist), axis=-1)[idx],)  # the first free one
        self.dist[slot] = self.next_d[idx]
        self.loss[slot] = loss[idx]
        self.root[slot] = root[idx]
        self.theta[slot] = theta[idx]
        rd = self.read()
        z = self.z
        with np.errstate(all="ignore"):
            ext = np.where(rd.slope > 0, rd.last_d + (z - rd.last_r) / rd.slope, np.inf)
        ext = np.minimum(np.maximum(ext, STRIDE * rd.last_d), self.far)
        settled = np.where(rd.crossed, (rd.near < ROOT_TOL) | (rd.width <= BRACKET_SE * self.sd),
                           (rd.last_d >= self.far * (1.0 - 1e-9)) | (rd.last_r >= z - ROOT_TOL))
        self.todo &= ~settled
        self.next_d = np.where(self.todo, np.where(rd.crossed, rd.at, ext), self.next_d)

    def read(self) -> _Reading:
        """The crossing of each side (first outward, against the running maximum of the
        root, as the points are read from the estimate out) and its furthest points."""
        n = self.dist.shape[:-1]
        d = np.concatenate([np.zeros(n + (1,)), self.dist], axis=-1)  # the estimate: (0, 0)
        r = np.concatenate([np.zeros(n + (1,)), self.root], axis=-1)
        d = np.where(np.isnan(d) | np.isnan(r), np.inf, d)  # failed and unused points last
        order = np.argsort(d, axis=-1, kind="stable")
        d, r = np.take_along_axis(d, order, -1), np.take_along_axis(r, order, -1)
        ok = np.isfinite(d)
        rm = np.maximum.accumulate(np.where(ok, r, -np.inf), axis=-1)
        z = np.broadcast_to(self.z, n)
        hit = ok & (rm >= z[..., None])
        pick = lambda a, i: np.take_along_axis(a, i[..., None], -1)[..., 0]  # noqa: E731
        j = np.argmax(hit, axis=-1)
        jm = np.maximum(j - 1, 0)
        d1, r1, d0, r0 = pick(d, j), pick(r, j), pick(d, jm), pick(rm, jm)
        m = np.maximum(ok.sum(axis=-1) - 1, 0)
        mp = np.maximum(m - 1, 0)
        with np.errstate(all="ignore"):
            at = np.where(r1 - r0 > 1e-12, d0 + (z - r0) * (d1 - d0) / (r1 - r0), d1)
            slope = (pick(r, m) - pick(r, mp)) / (pick(d, m) - pick(d, mp))
        near = np.minimum(np.abs(r1 - z), np.where(j > 0, np.abs(r0 - z), np.inf))
        return _Reading(crossed=hit.any(axis=-1), at=at, near=near, width=d1 - d0,
                        last_d=pick(d, m), last_r=pick(r, m),
                        slope=np.where(np.isfinite(slope), slope, np.nan))

    def bounds(self):
        """Each side's distance to its bound (U, P, 2) and whether it is open (the
        statistic never reached the critical value up to the far end: the bound is the
        furthest point explored). A side short of the critical value at a point before the
        far end (within :data:`ROOT_TOL`, or out of rounds) is read on along the secant
        through its two furthest points, up to the far end."""
        rd = self.read()
        with np.errstate(all="ignore"):
            ext = rd.last_d + (self.z - rd.last_r) / rd.slope
        short = ~rd.crossed & (rd.last_d < self.far * (1.0 - 1e-9)) & (rd.slope > 0)
        short &= np.isfinite(ext) & (ext < self.far)
        dist = np.where(rd.crossed, rd.at, np.where(short, ext, rd.last_d))
        return dist, ~rd.crossed & ~short


def _refit_sides(solver, todo, theta, free, prior_theta, inv_sigma, mu, prior_isd, out,
                 sides, with_ref):
    """One batched warm refit of the ``todo`` sides (U, P, 2) bool, each profile fit
    started on the estimate's Gauss-Newton trace from the nearest point already refitted,
    plus (``with_ref``) a free refit of every unit from its estimate. Every refit is a row
    of its own (its unit's trials copied), so every round runs one compiled shape. Returns
    the losses (U, P, 2), the reference refits' (U,) (None without ``with_ref``) and the
    fits' parameters (U, P, 2, P); NaN where not refitted."""
    from ._refit import trace_start

    u, p = theta.shape
    ui, ki, si = np.nonzero(todo)
    vals = sides.values()[ui, ki, si]
    base = sides.nearest()[ui, ki, si]
    free_r = np.array(free[ui], dtype=bool, copy=True)
    fixed_r = np.array(prior_theta[ui], dtype=float, copy=True)
    hess = out.get("jtj")
    start = (trace_start(base, np.asarray(hess, dtype=float)[ui], free_r, ki, vals)
             if hess is not None else np.array(base, dtype=float, copy=True))
    r = np.arange(len(ui))
    free_r[r, ki] = False
    fixed_r[r, ki] = vals
    start = np.where(free_r, start, fixed_r)
    _order(start, free_r, fixed_r)
    rows = ui
    if with_ref:
        every = np.arange(u)
        rows = np.concatenate([ui, every])
        start = np.concatenate([start, theta])
        free_r = np.concatenate([free_r, free])
        fixed_r = np.concatenate([fixed_r, prior_theta])
    o = solver.subset(rows).warm_refit(free_r, fixed_r, inv_sigma[rows], mu[rows],
                                       prior_isd[rows], start)
    got = np.asarray(o["loss"], dtype=float)
    loss = np.full((u, p, 2), np.nan)
    th = np.full((u, p, 2, p), np.nan)
    loss[ui, ki, si] = got[:len(ui)]
    th[ui, ki, si] = np.asarray(o["theta"], dtype=float)[:len(ui)]
    return loss, (got[len(ui):] if with_ref else None), th


def _lr_scale(out, free, n_valid, n_off):
    """The robust scale ``s^2 mean(psi')`` per unit that turns a loss difference into a
    likelihood ratio ``2 d / scale``."""
    p = free.sum(axis=1)
    dof = np.maximum(n_valid - p - n_off, 1)
    m = np.maximum(np.asarray(out["dpsi_mean"], dtype=float), 1e-3)
    return np.maximum(np.asarray(out["psi2"], dtype=float) / dof / m, 1e-12)


def _refit_grid(solver, free, fixed, start, ui, ki, vals, inv_sigma, mu, prior_isd,
                out, n_valid, n_off):
    """Refit unit ``ui[r]`` with parameter ``ki[r]`` fixed at ``vals[r]`` (every other free
    parameter and the offsets refitted, from ``start``; held ones at ``fixed``), in one
    batched solve, plus one free refit per unit from ``start``: the reference loss at exactly
    these weights and options (and a check that the estimate is the optimum).

    Returns ``(o, loss, ref, scale)``: the solve's output, the rows' losses (the grid's
    first, then the reference refits), the reference loss per unit (the lower of the
    reference refit's and ``out``'s) and the robust scale ``s^2 mean(psi')`` per unit that
    turns a loss difference into a likelihood ratio ``2 d / scale``."""
    u = len(n_valid)
    units_p = np.concatenate([ui, np.arange(u)])
    free_p = np.array(free[units_p], copy=True)
    fixed_p = np.array(fixed[units_p], dtype=float, copy=True)
    start_p = np.array(start[units_p], dtype=float, copy=True)
    r = np.arange(len(ui))
    free_p[r, ki] = False
    fixed_p[r, ki] = vals
    start_p[r, ki] = vals
    # other free breakpoints of the chain are pushed off the fixed value (ordering)
    _order(start_p, free_p, fixed_p)
    o = solver.refit(units_p, free_p, fixed_p, inv_sigma[units_p], mu[units_p],
                     prior_isd[units_p], start_p)
    loss = np.asarray(o["loss"], dtype=float)
    ref = np.minimum(loss[len(ui):], np.asarray(out["loss"], dtype=float))
    p = free.sum(axis=1)
    dof = np.maximum(n_valid - p - n_off, 1)
    m = np.maximum(np.asarray(out["dpsi_mean"], dtype=float), 1e-3)
    scale = np.maximum(np.asarray(out["psi2"], dtype=float) / dof / m, 1e-12)  # s^2 mean(psi')
    return o, loss, ref, scale


def _order(start, free, fixed):
    """Nudge free breakpoints of a start so the chain stays ordered around held ones."""
    for idx in L.CHAINS:
        for j in range(len(idx)):
            k = idx[j]
            for m in range(j + 1, len(idx)):  # below a held one: under it
                km = idx[m]
                cap = np.where(~free[:, km], fixed[:, km] - (m - j) * (S._MIN_GAP + 0.5), np.inf)
                start[:, k] = np.where(free[:, k], np.minimum(start[:, k], cap), start[:, k])
            for m in range(j):  # above a held one: over it
                km = idx[m]
                floor = np.where(~free[:, km], fixed[:, km] + (j - m) * (S._MIN_GAP + 0.5),
                                 -np.inf)
                start[:, k] = np.where(free[:, k], np.maximum(start[:, k], floor), start[:, k])


def sandwich_ratio(units, theta, free, inv_sigma, prior_info, opts, fit_offsets=True):
    """Per parameter, the robust (sandwich, HC2) variance over the model-based one (U, 8).

    The model-based variance assumes every channel's whitened residuals have the one
    pooled scale. With few trials, each channel's noise sigma is itself uncertain (a MAD
    of 40 residuals is good to about +-20%), so a parameter informed by one channel can be
    more uncertain than the pooled scale says. The sandwich ``A^-1 B A^-1`` (``A`` the
    expected Hessian of the robust loss, ``B`` the outer product of the per-sample scores,
    each divided by ``1 - h`` for its leverage ``h``: MacKinnon & White 1985's HC2, unbiased
    when the noise is homoscedastic)
    measures it from the residuals themselves. Returned: ``diag(sandwich) / diag(model)``
    (NaN where not free), and the degrees of freedom of each parameter's model-based variance
    (:func:`_scale_dof`, NaN where not free): two (U, 8) arrays."""
    from ._exact import exact_channels

    th = np.asarray(theta, dtype=float)
    u = th.shape[0]
    valid = units.valid
    obs = np.where(valid, units.obs, 0.0)
    w = valid.astype(float)

    def whitened(t):
        pred = exact_channels(t, units.yaw, units.pitch, units.importance, units.fold,
                              units.start_array)
        r = np.where(valid, pred - obs, 0.0)
        if fit_offsets:
            n = np.maximum(w.sum(axis=1, keepdims=True), 1.0)
            r = r - w * (r.sum(axis=1, keepdims=True) / n)
        return r * inv_sigma[:, None, :] * w

    r0 = whitened(th)
    n_par = th.shape[1]
    jac = np.zeros(r0.shape + (n_par,))
    for k, par in enumerate(L.parameters_of(n_par)):
        h = 1e-4 if par.domain.kind == "chain" else 1e-5
        tp, tm = th.copy(), th.copy()
        tp[:, k] += h
        tm[:, k] -= h
        jac[..., k] = (whitened(tp) - whitened(tm)) / (2 * h)
    ratio = np.full((u, n_par), np.nan)
    dofs = np.full((u, n_par), np.nan)
    n_ch = r0.shape[-1]
    k_h = opts.loss_scale
    for i in range(u):
        f = np.asarray(free[i], dtype=bool)
        if not f.any():
            continue
        m = valid[i].reshape(-1)
        r = r0[i].reshape(-1)[m]
        j = jac[i].reshape(-1, n_par)[m][:, f]
        if opts.loss == "huber":
            psi = np.clip(r, -k_h, k_h)
            dpsi = (np.abs(r) <= k_h).astype(float)
        else:  # squared (and, approximately, any other loss)
            psi, dpsi = r, np.ones_like(r)
        p_info = np.diag(np.asarray(prior_info[i], dtype=float)[f])
        a = (j * dpsi[:, None]).T @ j + p_info
        try:
            a_inv = np.linalg.inv(a)
        except np.linalg.LinAlgError:
            continue
        lev = np.clip(dpsi * np.einsum("ij,jk,ik->i", j, a_inv, j), 0.0, 0.99)
        sc = j * (psi / np.sqrt(1.0 - lev))[:, None]
        b = sc.T @ sc
        v_sand = a_inv @ b @ a_inv
        n_eff = max(float(dpsi.sum()), 1.0)
        dof = max(len(r) - int(f.sum()) - (S.N_CHANNELS if fit_offsets else 0), 1)
        mbar = max(n_eff / len(r), 1e-3)
        s2 = float(np.sum(psi ** 2)) / dof / mbar ** 2
        v_model = np.linalg.inv(j.T @ j / s2 + p_info)
        with np.errstate(over="ignore", invalid="ignore"):
            ratio[i, f] = np.diag(v_sand) / np.maximum(np.diag(v_model), 1e-300)
        channel = np.nonzero(m)[0] % n_ch
        dofs[i, f] = _scale_dof(j * np.sqrt(dpsi)[:, None] / np.sqrt(s2), channel, v_model)
    return ratio, dofs


MAD_EFFICIENCY = 0.3675
"""Asymptotic efficiency of the MAD as a normal scale estimate (Huber & Ronchetti 2009,
sec. 5.1): a channel's noise sigma from ``n`` residuals is as good as a standard deviation
from about ``0.37 n``."""


def _scale_dof(jw, channel, v_model):
    """Degrees of freedom of each parameter's model-based variance.

    That variance is ``sum_c w_c``, each channel's share ``w_c = diag(V J_c' J_c V)``
    scaled by the square of the channel's noise sigma, a MAD of the ``n_c`` residuals of
    that channel (:data:`MAD_EFFICIENCY` x ``n_c`` degrees of freedom). Satterthwaite:
    ``(sum_c w_c)^2 / sum_c w_c^2 / nu_c``. A parameter informed by one channel of 40
    trials has about 15; by several channels of 300 trials, hundreds."""
    p = jw.shape[1]
    num = np.zeros(p)
    den = np.zeros(p)
    for c in np.unique(channel):
        rows = channel == c
        jc = jw[rows]
        w = np.einsum("ij,jk,ki->i", v_model, jc.T @ jc, v_model)
        nu = max(MAD_EFFICIENCY * int(rows.sum()), 1.0)
        num += w
        den += w ** 2 / nu
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(den > 0, num ** 2 / den, np.nan)


POSTERIOR_GRID_SD = np.linspace(-2.5, 2.5, 11)
"""Grid of a held parameter's posterior, in held-value SDs around the held value."""
PROBE_GRID_SE = np.linspace(-3.0, 3.0, 7)
"""Grid of an identifying unit's likelihood for the population model of the held values, in
its standard errors around its estimate."""
POSTERIOR_FINE_GRID = np.linspace(-1.0, 1.0, 11)
"""Grid of a second reading where the first did not resolve the posterior, in the first
grid's spacings around its peak (ten times finer)."""
POSTERIOR_RESOLVED = 0.1
"""A posterior is read from the grid only where its second-highest grid point has at least
this fraction of the highest's density; otherwise the grid (half a prior SD apart) does not
resolve it and the held value stays."""


def held_posterior(solver, theta, free, held, held_value, held_sd, inv_sigma, mu,
                   prior_isd, out, n_valid, n_off, probe=None, probe_sd=None,
                   others=None, *, min_side):
    """Posterior mean (U, 8) of each ``held`` parameter given this unit's data and its prior.

    A parameter is held because this unit's data do not pin it down, but they are rarely
    silent: a yaw breakpoint with no trial below 12 deg leaves the loss flat under 12 and
    rising above it. Holding it at a value from elsewhere (the paper's 15, a group median)
    that sits on the rising side biases every parameter it trades against (alpha, c1), and
    the units whose breakpoint is held are the ones whose breakpoint is small, so the bias
    has one sign. Here the held parameter is fixed on a grid of ``held_value + (-2.5 ...
    2.5) held_sd``, the free parameters and offsets are refitted at each point (one batched
    solve, as the profile), and the grid likelihood ``exp(-LR/2)`` (adjusted for the
    refitted parameters, :func:`nuisance_adjustment`) times the prior
    ``N(held_value, held_sd^2)`` gives the held parameter's posterior and its mean
    (trapezoid rule). Each held parameter is taken with the others at their held values
    (or at ``others``). Where the grid does not resolve the posterior (one point with more
    than 10x the density of every other) and at least as many trials lie on each side of
    that point as identification asks (``min_side``), the data pin the value more tightly
    than the grid's spacing, and it is read again on a grid ten times finer around that
    point. NaN where not ``held``, and where the posterior stays
    unresolved: with too few trials on one side, the data, read through the model, pin the
    value far more tightly than the prior, as a torso ramp's slope pins b4 when no trial
    lies beyond it; that reading is the one identification declined to trust.

    ``probe`` (U, 8), optional: free parameters whose likelihood is wanted as well, on a grid
    of ``theta + PROBE_GRID_SE x probe_sd`` (no posterior mean is taken for them), for the
    parameters that some unit's resolved held posterior has.

    ``others`` (U, 8), optional: where the unit's other held parameters sit during the
    refits and bound the grid (default ``held_value``; a second reading of held values
    that come in pairs puts each partner at its new value).

    Returns ``(mean, grids)``: the posterior means, and ``{(unit, parameter): (values,
    log_likelihood, low, high)}`` for every resolved held cell and every probed one (the
    grid, the data's log-likelihood there up to a constant, and the bounds that the
    breakpoint order and the domain set). Units are taken in blocks of at most
    :data:`MAX_ROWS` refits."""
    ok = held & np.isfinite(held_sd) & (held_sd > 0)
    others = held_value if others is None else others
    if probe is None:
        probe = np.zeros_like(ok)
        probe_sd = np.ones(theta.shape)
    probe = probe & ~ok & np.isfinite(probe_sd) & (probe_sd > 0) & np.isfinite(theta)

    def grid_pass(cells, centre, scale, grid):
        mean, grids = np.full(theta.shape, np.nan), {}
        peak = np.full(theta.shape, np.nan)
        rows = cells.sum(axis=1) * len(grid) + 1
        for b, (part, g, pk) in _in_blocks(rows, solver, out, lambda b, solver_b, out_b: (
                _posterior_block(solver_b, theta[b], free[b], ok[b], held_value[b],
                                 held_sd[b], inv_sigma[b], mu[b], prior_isd[b], out_b,
                                 n_valid[b], n_off[b], cells[b], centre[b],
                                 scale[b], grid, others[b]))):
            mean[b] = part
            peak[b] = pk
            rows_b = np.arange(theta.shape[0])[b]
            grids.update({(int(rows_b[i]), k): v for (i, k), v in g.items()})
        return mean, grids, peak

    mean, grids, peak = (grid_pass(ok, held_value, held_sd, POSTERIOR_GRID_SD) if ok.any()
                         else (np.full(theta.shape, np.nan), {}, np.full(theta.shape, np.nan)))
    # A posterior narrower than the grid's spacing, where trials lie on both sides of its
    # peak (so the data, not the model's extrapolation, pin it): read again on a grid ten
    # times finer around the peak
    below, above = solver.units.trials_beside(peak)
    sides = L.IS_BREAKPOINT & (np.minimum(below, above) >= min_side)  # weights have no sides
    spacing = float(np.min(np.diff(POSTERIOR_GRID_SD)))
    fine = ok & np.isfinite(peak) & sides
    if fine.any():
        m2, g2, _ = grid_pass(fine, peak, held_sd * spacing, POSTERIOR_FINE_GRID)
        mean = np.where(np.isfinite(m2), m2, mean)
        grids.update(g2)
    # probes only for the parameters of which some held cell was resolved
    probe = probe & np.isin(np.arange(theta.shape[1]), [k for _, k in grids])[None, :]
    if probe.any():
        grids.update(grid_pass(probe, theta, probe_sd, PROBE_GRID_SE)[1])
    return mean, grids


def _posterior_block(solver, theta, free, held, held_value, held_sd, inv_sigma, mu,
                     prior_isd, out, n_valid, n_off, on, centre, scale, grid, others):
    """The grid likelihood of the ``on`` cells (``centre + grid x scale``): for the ``held``
    ones, with their posterior mean; for the others (probes), only the likelihood."""
    mean = np.full(theta.shape, np.nan)
    peak = np.full(theta.shape, np.nan)
    grids = {}
    cells = np.argwhere(on)
    probe = on & ~held
    if len(cells) == 0:
        return mean, grids, peak
    g = len(grid)
    ui = np.repeat(cells[:, 0], g)
    ki = np.repeat(cells[:, 1], g)
    vals = centre[ui, ki] + np.tile(grid, len(cells)) * scale[ui, ki]
    # inside the domain and the chain: between the held neighbours of the same chain
    dom = _domain_of(theta.shape[-1])
    lo_d, hi_d = dom[ki, 0].copy(), dom[ki, 1].copy()
    for chain in L.CHAINS:
        for pos, k in enumerate(chain):
            rows = ki == k
            for m_pos, km in enumerate(chain):
                if km == k:
                    continue
                gap = abs(pos - m_pos) * (S._MIN_GAP + 0.5)
                h = rows & ~free[ui, km]
                if m_pos < pos:
                    lo_d[h] = np.maximum(lo_d[h], others[ui[h], km] + gap)
                else:
                    hi_d[h] = np.minimum(hi_d[h], others[ui[h], km] - gap)
    vals = np.clip(vals, lo_d, np.maximum(hi_d, lo_d))
    o, loss, ref, loss_scale = _refit_grid(solver, free, others,
                                           np.where(free, theta, others), ui, ki, vals,
                                           inv_sigma, mu, prior_isd, out, n_valid, n_off)
    # the data's likelihood: without a group prior on the parameter itself (partial pooling
    # puts one in the loss; the population model below must not read the group twice) ...
    prof = loss[: len(ui)] - 0.5 * ((vals - mu[ui, ki]) * prior_isd[ui, ki]) ** 2
    # ... and integrated over the other parameters, not maximised over them
    prof = (prof - nuisance_adjustment(np.asarray(o["jtj"])[: len(ui)], free[ui], ki,
                                       np.repeat(np.arange(len(cells)), g))
            * loss_scale[ui]).reshape(len(cells), g)
    vals = vals.reshape(len(cells), g)
    for c, (i, k) in enumerate(cells):
        v = vals[c]
        ok = np.isfinite(prof[c])
        if ok.sum() < 3 or np.ptp(v[ok]) <= 0:
            continue
        v, lp = v[ok], prof[c][ok]
        order = np.argsort(v, kind="stable")
        v, lp = v[order], lp[order]
        log_lik = -(lp - min(ref[i], lp.min())) / loss_scale[i]
        c_lo, c_hi = float(lo_d[c * g]), float(max(hi_d[c * g], lo_d[c * g]))
        if probe[i, k]:
            grids[(int(i), int(k))] = (v, log_lik, c_lo, c_hi)
            continue
        log_post = log_lik - 0.5 * ((v - held_value[i, k]) / held_sd[i, k]) ** 2
        w = np.exp(log_post - log_post.max())
        if np.sort(w)[-2] < POSTERIOR_RESOLVED * w.max():
            # the grid does not resolve it (a likelihood far narrower than the prior)
            peak[i, k] = v[int(np.argmax(w))]
            continue
        mean[i, k] = _trapezoid(w * v, v) / _trapezoid(w, v)
        grids[(int(i), int(k))] = (v, log_lik, c_lo, c_hi)
    return mean, grids, peak


def nuisance_adjustment(jtj, free, k, cell=None):
    """Cox & Reid's (1987) adjustment of a profile log-likelihood, per refit: ``-1/2 log
    det`` of the information (``jtj``, (R, 8, 8), Gauss-Newton) about the parameters that
    were refitted (``free`` (R, 8) without parameter ``k[r]``); NaN where that block is not
    positive definite.

    A profile maximises over the other parameters at each grid point, so it favours the
    points where they are pinned most tightly: with few trials, a larger yaw breakpoint
    leaves more of them in the eye-only range that pins alpha, and the profile of b1 leans
    high. The adjusted profile is the likelihood integrated over the other parameters
    (exactly so where they enter the model linearly, as alpha does), up to a constant.

    ``cell`` (R,), optional, groups the rows of one grid: a parameter that the data leave
    without any information at some point of it (a breakpoint with no trial left in its
    range once its neighbour sits on the grid there) has no finite integral to adjust by,
    and is left out of the whole grid's adjustment, so every point of it is adjusted over
    the same parameters."""
    jtj = np.asarray(jtj, dtype=float)
    nu = np.array(free, dtype=bool, copy=True)
    nu[np.arange(len(nu)), np.asarray(k)] = False
    diag = np.diagonal(jtj, axis1=1, axis2=2)
    blank = nu & (diag <= 1e-9 * np.maximum(np.max(np.where(nu, diag, 0.0), axis=1,
                                                     keepdims=True), 1e-30))
    if cell is not None:
        cell = np.asarray(cell)
        _, inv = np.unique(cell, return_inverse=True)
        any_blank = np.zeros((inv.max() + 1, nu.shape[1]), dtype=bool)
        np.logical_or.at(any_blank, inv, blank)
        blank = any_blank[inv]
    nu &= ~blank
    # the fixed (and left-out) parameters' rows and columns become the identity (log det 0)
    eye = np.eye(jtj.shape[-1], dtype=bool)
    both = nu[:, :, None] & nu[:, None, :]
    a = np.where(both, jtj, np.where(eye[None], 1.0, 0.0))
    sign, logdet = np.linalg.slogdet(a)
    return np.where(sign > 0, -0.5 * logdet, np.nan)


def _trapezoid(y, x):
    return float(np.sum(0.5 * (y[1:] + y[:-1]) * np.diff(x)))
