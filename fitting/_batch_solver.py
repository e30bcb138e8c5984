"""One owner of every solve of a share fit: :class:`BatchSolver`.

A :class:`BatchSolver` holds the units (:class:`._units.UnitData`), the solver options
and each unit's starts. Every solve of a fit (the first solve, the holds, partial
pooling, the held posteriors' grids, the profile refits, the bootstrap) asks it:
:meth:`BatchSolver.solve` pads the unit axis, goes through the one compiled program of
:func:`._solver.solve_scheduled` in chunks (:mod:`._compile` keys, caches and shards it)
and returns numpy arrays for the real units; :meth:`BatchSolver.refit` runs rows of
(repeated) units with one start each on the profile's schedule, and
:meth:`BatchSolver.warm_refit` a few exact steps from warm starts, both on the same
program; :meth:`BatchSolver.subset` is the solver of some of the units.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np

from gazeshare.model import N_CHANNELS

from . import _compile
from . import _solver as S
from ._exact import exact_channels
from ._units import UnitData

CHUNK_UNITS = 8
"""Units per compiled call on a CPU. A vmapped solve runs until its slowest unit stops, so a
small chunk wastes fewer steps, and the calls go to one thread per core."""
ACCELERATOR_CHUNK_UNITS = 32
"""Units per compiled call on an accelerator (a GPU), where a wider batch costs little more."""
REFIT_MIN_CHUNK = 8
"""The smallest call of :meth:`BatchSolver.refit`: a fit of one unit (pooled) refits its
grid rows in calls of 8, the shape of a fit of 2-8 units, rather than one row a call."""


def units_per_call() -> int:
    """Units per compiled call: :data:`CHUNK_UNITS` on a CPU, else
    :data:`ACCELERATOR_CHUNK_UNITS`."""
    import jax

    return CHUNK_UNITS if jax.default_backend() == "cpu" else ACCELERATOR_CHUNK_UNITS


def unit_bucket(u: int) -> int:
    """The padded unit axis of a solve of ``u`` units: 1, 8 or whole chunks
    (:func:`units_per_call`). A fit of more than one unit pads every one of its solves (its
    holds and refits of a few units too) to its call shape (:func:`fit_padding`), so the
    programs have one unit shape beside that of a single unit, and one cohort warms the
    compile cache for every size."""
    c = units_per_call()
    return 1 if u <= 1 else 8 if u <= 8 else -(-u // c) * c


def _pad_units(arrs, u_pad):
    out = []
    for a in arrs:
        if a.shape[0] == u_pad:  # nothing to pad (np.pad would copy it all)
            out.append(a)
            continue
        pad = [(0, u_pad - a.shape[0])] + [(0, 0)] * (a.ndim - 1)
        out.append(np.pad(a, pad, mode="edge") if a.shape[0] else a)
    return out


def _call_slices(arrs, u, step) -> list:
    """The host arrays of each compiled call: ``arrs`` (the :class:`._solver.SolveData`
    fields, then free, fixed and the starts; unit axis ``u``) in slices of ``step`` units,
    the last slice padded with copies of its last unit that carry no data."""
    out = []
    for lo in range(0, u, step):
        sl = [a[lo:lo + step] for a in arrs]
        n_real = sl[0].shape[0]
        if n_real < step:
            sl = _pad_units(sl, step)
            sl[4][n_real:] = 0.0  # a padded copy, not the caller's array
        out.append(_compile.host_arrays(sl))
    return out


def fit_padding(units: UnitData) -> UnitData:
    """``units`` as every solve of a fit of them pads them: at least the fit's own call
    shape (:func:`unit_bucket`, at most a chunk), which ``units.subset`` keeps. So a solve
    of some of the units (a few units' holds, refits and profiles) runs the fit's compiled
    shape, and each unit's arithmetic is the same to the last bit as in a solve of them all
    (XLA does not vectorise a batch of 1 as it does a batch of 8)."""
    shape = min(unit_bucket(len(units.ids)), units_per_call())
    return dataclasses.replace(units, pad_units=max(units.pad_units, shape))


@dataclass(frozen=True)
class BatchSolver:
    """Every solve of one share fit: the units, the options and each unit's starts."""

    units: UnitData
    opts: S.SolverOptions
    starts: np.ndarray  # (U, K, P) starting points of each unit, natural units

    @classmethod
    def of(cls, units: UnitData, opts: S.SolverOptions, starts=None) -> "BatchSolver":
        """The solver of ``units``; ``starts`` (K, P) natural (default
        :data:`._solver.DEFAULT_STARTS`), the same for every unit."""
        theta = np.asarray(S.DEFAULT_STARTS if starts is None else starts, dtype=float)
        units = fit_padding(units)
        return cls(units, opts, np.broadcast_to(theta, (len(units.ids),) + theta.shape))

    def subset(self, idx) -> "BatchSolver":
        """The solver of the units ``idx`` (positions, repeats allowed)."""
        return dataclasses.replace(self, units=self.units.subset(idx), starts=self.starts[idx])

    def warm(self, theta) -> np.ndarray:
        """Starts with ``theta`` (U, P) first, then the unit's own (one compiled shape)."""
        warm = np.array(self.starts, dtype=float, copy=True)
        warm[:, 0, :] = theta
        return warm

    def refit(self, rows, free, fixed, inv_sigma, mu, prior_isd, start, keep=None) -> dict:
        """Refit rows of units (``rows`` positions, repeats allowed), each from one
        ``start`` (R, P) with its own ``free``/``fixed``, on the profile's schedule
        (:func:`._profile.profile_opts`: one temperature, the exact polish). ``keep``
        (R, N) bool: the trials each row is fitted on (a cross-validation's training
        part; default all). The rows go in calls of the fit's own shape
        (:meth:`refit_chunk`), so they run a program the fit has compiled already."""
        from ._profile import profile_opts

        solver = self.subset(rows)
        if keep is not None:
            solver = dataclasses.replace(solver, units=solver.units.masked(keep))
        return solver.solve(free, fixed, inv_sigma, mu, prior_isd,
                            np.asarray(start)[:, None, :],
                            opts=profile_opts(self.opts), chunk_units=self.refit_chunk())

    def refit_chunk(self) -> int:
        """Rows per compiled call of :meth:`refit` and :meth:`warm_refit`: the fit's call
        shape (:func:`fit_padding`: 8 units, or a chunk of :func:`units_per_call`), at least
        :data:`REFIT_MIN_CHUNK`. Which units need a full refit (a held posterior's grid, a
        lower optimum the profile found) depends on the data, so a call shape of their own
        would compile a program on the first cohort that needs one, and not on a smaller
        cohort that warmed the cache (a first run at a new unit count would compile)."""
        return min(max(self.units.pad_units, REFIT_MIN_CHUNK), units_per_call())

    def _padded_units(self) -> int:
        """The padded unit axis (:func:`unit_bucket`), at least the fit's own
        (``units.pad_units``)."""
        return max(self.units.pad_units, unit_bucket(len(self.units.ids)))

    def _data_arrays(self, inv_sigma, mu, prior_isd) -> list:
        """The fields of :class:`._solver.SolveData` of every unit (numpy, unpadded)."""
        units = self.units
        valid = units.valid
        obs = np.where(valid, units.obs, 0.0)
        fold = np.full(len(units.ids), float(units.fold))
        return [units.yaw, units.pitch, units.importance, obs, valid.astype(float), inv_sigma,
                mu, prior_isd, fold, units.start_array]

    def warm_refit(self, free, fixed, inv_sigma, mu, prior_isd, start, *,
                   steps=None) -> dict:
        """Refit every unit from a warm start: a few Levenberg-Marquardt steps on the exact
        model at the given noise weights (:func:`._solver.warm_schedule`), in the fit's
        compiled program and call shape (:meth:`refit_chunk`). ``free``, ``fixed``,
        ``start`` (U, P) natural; ``inv_sigma`` (U, C), ``mu`` and ``prior_isd`` (U, P).
        ``steps``: the step bound of a pass (default :data:`._refit.REFIT_STEPS`); units
        still short of the stopping rule go on, up to :data:`._refit.REFIT_PASSES` passes,
        and one that accepted no step in a pass stops. Returns ``theta`` (U, P), ``loss``,
        ``steps``, ``done`` (the stopping rule fired) and ``moved`` (a step was accepted),
        each (U,)."""
        from . import _refit

        steps = int(_refit.REFIT_STEPS if steps is None else steps)
        fixed = np.asarray(fixed, dtype=float)
        out = self._warm_pass(free, fixed, inv_sigma, mu, prior_isd, start, steps)
        for _ in range(_refit.REFIT_PASSES - 1):
            more = np.nonzero(~out["done"] & out["moved"])[0]
            if not len(more):
                break
            part = self.subset(more)._warm_pass(free[more], fixed[more], inv_sigma[more],
                                                mu[more], prior_isd[more],
                                                out["theta"][more], steps)
            part["steps"] = part["steps"] + out["steps"][more]
            for k, v in part.items():
                out[k][more] = v
        return out

    def _warm_pass(self, free, fixed, inv_sigma, mu, prior_isd, start, steps) -> dict:
        """One pass of :meth:`warm_refit`: at most ``steps`` steps from ``start``."""
        from ._profile import profile_opts

        start = np.asarray(start, dtype=float)
        out = self.solve(free, fixed, inv_sigma, mu, prior_isd, start[:, None, :],
                         opts=profile_opts(self.opts), chunk_units=self.refit_chunk(),
                         sched=S.warm_schedule(self.opts, steps))
        return dict(theta=out["theta"], loss=out["loss"], steps=out["steps"],
                    done=out["solver_ok"], moved=out["moved"])

    def solve(self, free, prior_theta, inv_sigma, mu, prior_isd, starts_theta=None, *,
              opts=None, chunk_units=None, sched=None) -> dict:
        """One batched solve of every unit: ``free`` (U, P), the held values
        ``prior_theta`` (U, P), ``inv_sigma`` (U, C), the pooling prior ``mu`` and
        ``prior_isd`` (U, P), ``starts_theta`` (U, K, P) natural (default: the solver's
        starts). Returns the solver's outputs (:func:`._solver.unpack`) for the real units.
        ``chunk_units``: units per compiled call (default :func:`units_per_call`);
        ``sched``: the run-time schedule (default :func:`._solver.schedule` of ``opts``)."""
        units = self.units
        opts = opts or self.opts
        starts_theta = self.starts if starts_theta is None else starts_theta
        u = len(units.ids)
        u_pad = self._padded_units()
        fixed = np.asarray(prior_theta, dtype=float)
        starts = S.raw_from_theta(starts_theta, free[:, None, :], fixed[:, None, :])  # (U, K, 8)
        # One start (a warm start, a profile refit) is annealed as it is; several are ranked
        # first. The start axis is padded (repeating the last: the ranking keeps the first of
        # equal losses) to the fit's count, so both run one compiled program (_solver.schedule).
        if sched is None:
            sched = S.schedule(opts, grid=starts.shape[1] > 1)
        sched = _compile.host_arrays(sched)
        k_pad = S.start_count(starts.shape[1])
        starts = np.pad(starts, [(0, 0), (0, k_pad - starts.shape[1]), (0, 0)], mode="edge")
        arrs = self._data_arrays(inv_sigma, mu, prior_isd) + [free, fixed, starts]
        # Large fits go in chunks of units_per_call() units (one compiled shape for any cohort
        # size; a unit that needs many steps only holds up its own chunk). With several JAX
        # devices, one call takes one chunk per device (gazeshare.fitting._compile).
        chunk = min(u_pad, chunk_units or units_per_call())
        step = chunk * (_compile.unit_multiple() if u_pad > chunk else 1)
        calls = [(sl[12], S.SolveData(*sl[:10]), sl[10], sl[11], sched)
                 for sl in _call_slices(arrs, u, step)]
        outs = _compile.call_all("solve_units", S.solve_scheduled, calls,
                                 static={"opts": S.program(opts)}, per_device=chunk)
        outs = [S.unpack(o, free.shape[1]) for o in outs]
        return {k: np.concatenate([o[k] for o in outs])[:u] for k in outs[0]}


def exact_residuals(units, theta, opts):
    """Residuals (model - measured + offset; NaN where not measured) of the exact model,
    the model channels and the per-channel offsets (the mean residual of each channel)."""
    pred = exact_channels(theta, units.yaw, units.pitch, units.importance, units.fold)
    resid = np.where(units.valid, pred - units.obs, np.nan)
    offsets = np.zeros((len(units.ids), N_CHANNELS))
    if opts.fit_offsets:
        # channels with no finite residual (e.g. torso in an eye+head table) get no offset
        finite = np.isfinite(resid)
        total = np.where(finite, resid, 0.0).sum(axis=1)
        offsets = np.where(finite.any(axis=1), -total / np.maximum(finite.sum(axis=1), 1), 0.0)
        resid = resid + offsets[:, None, :]
    return resid, pred, offsets



def covariance(out, free, n_valid, n_offsets=0):
    """Standard errors (U, 8) over the free parameters; NaN elsewhere.

    Huber's M-estimator covariance: ``s^2 (J^T J)^-1`` with ``J`` the Jacobian of
    the whitened residuals (before the robust loss) and ``s^2 = [sum psi^2 / (n - p)]
    / mean(psi')^2``; with a prior (partial pooling) its information ``1/tau^2`` is
    added to ``J^T J / s^2``.
    """
    u = free.shape[0]
    std = np.full(free.shape, np.nan)
    n_off = np.broadcast_to(np.asarray(n_offsets), (u,))
    for i in range(u):
        f = free[i]
        p = int(f.sum())
        if p == 0:
            continue
        dof = max(int(n_valid[i]) - p - int(n_off[i]), 1)
        m = max(float(out["dpsi_mean"][i]), 1e-3)
        s2 = float(out["psi2"][i]) / dof / m ** 2
        info = out["jtj_data"][i][np.ix_(f, f)] / max(s2, 1e-12) + np.diag(
            out["prior_info"][i][f])
        try:
            cov = np.linalg.inv(info)
        except np.linalg.LinAlgError:
            cov = np.linalg.pinv(info)
        # a parameter with no information at all (no trial where it acts, no prior) has no
        # standard error; the pseudo-inverse gives it rounding noise (0, or +-1e-34 from
        # the SVD), whose sign would otherwise decide whether it counts as flat
        d = np.where(np.diag(info) > 0, np.diag(cov), np.nan)
        std[i, f] = np.sqrt(np.where(d > 0, d, np.nan))
    return std

