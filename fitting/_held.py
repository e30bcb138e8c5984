"""Held values at their posterior mean (a step of the share fit).

A held value is an assumption; the unit's data still say where in its spread it lies (the
loss is flat on one side of a breakpoint with few trials, not everywhere). Each held value
is read on a grid of refits (:func:`._profile.held_posterior`), and where every unit of the
fit together says where the population lies, the held value is its mean under that
hierarchical model (:func:`._population.held_population`) instead. The units are then
refitted with the held values there.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from . import _layout as L
from . import _solver as S
from ._identify import MIN_TRIALS_SIDE
from ._layout import HUMAN_RANGE, PARAM_LABELS, TAU_FLOOR
from ._pooling import MIN_POOL_SUBJECTS
from ._records import Design, Stage
from ._batch_solver import covariance
from ._uncertainty import held_spread


def order_broken(theta, free, fitted):
    """(U,) units whose breakpoints (``theta`` where held, ``fitted`` where free) are out of
    order in either chain (yaw b1 < b2 < b3 < b4, pitch c1 < c2)."""
    th = np.where(free, fitted, theta)
    bad = np.zeros(th.shape[0], dtype=bool)
    for chain in L.CHAINS:
        bad |= (np.diff(th[:, list(chain)], axis=1) < 0.999 * S._MIN_GAP).any(axis=1)
    return bad


def _posterior_means(solver, design: Design, stage: Stage, held_now):
    """Each held value's posterior mean given its unit's data (then the population's, where
    it says more), read once more with its chain partner moved where two of one chain
    moved. Returns ``(mean, from_population, population_sd, summary, held_sd)``."""
    from ._population import held_population
    from ._profile import held_posterior

    free, std, ident, prior = stage.free, stage.std, stage.ident, stage.prior
    th0 = stage.theta.copy()
    hsd, _ = held_spread(th0, std, ident, free, prior)
    inv_fit = 1.0 / np.asarray(stage.out.get("sigma", stage.sigma), dtype=float)
    common = (prior, hsd, inv_fit, stage.mu, stage.isd, stage.out, design.n_valid,
              design.n_off)
    # the free units' likelihoods too, for the population model below (the identifying
    # ones are selected by their values, so a Gaussian at each estimate would bias its
    # centre; a free one that the check declined still bounds its value)
    probe = free & held_now.any(axis=0)[None, :] & np.isfinite(std) & (std > 0)
    pm, grids = held_posterior(solver, th0, free, held_now, *common, probe=probe,
                               probe_sd=std, min_side=MIN_TRIALS_SIDE)

    def population(pm, grids):
        pop_mean, pop_sd_all, pop_summary = held_population(
            grids, th0, std, ident, free, HUMAN_RANGE, TAU_FLOOR, MIN_POOL_SUBJECTS)
        pop = np.isfinite(pop_mean) & held_now
        pop &= ~order_broken(np.where(pop, pop_mean, np.where(np.isfinite(pm), pm, prior)),
                             free, th0)[:, None]
        return np.where(pop, pop_mean, pm), pop, pop_sd_all, pop_summary

    pm_unit = pm  # each unit's own posterior means, before the population model
    pm, pop, pop_sd_all, pop_summary = population(pm, grids)
    # Each held value's likelihood was read with the unit's other held values at the
    # prior. Where two of one chain moved (b1 and b2 held together, the paper's 15 and
    # 30 for a subject whose ramp lies at 9-21 deg), each is read once more with its
    # partner at its new value.
    moved = np.isfinite(pm) & held_now
    pair = np.zeros(len(pm), dtype=bool)
    for chain in L.CHAINS:
        pair |= moved[:, list(chain)].sum(axis=1) >= 2
    if pair.any():
        again = held_now & pair[:, None]
        pm2, grids2 = held_posterior(solver, th0, free, again, *common,
                                     others=np.where(moved, pm, prior), min_side=MIN_TRIALS_SIDE)
        grids = {key: v for key, v in grids.items() if not again[key]}
        grids.update(grids2)
        pm, pop, pop_sd_all, pop_summary = population(np.where(again, pm2, pm_unit), grids)
    return pm, pop, np.where(pop, pop_sd_all, np.nan), pop_summary, hsd


def held_posteriors(solver, design: Design, stage: Stage) -> Stage:
    """Move every held value (also where holding at the paper's values was rejected: the
    parameters that stayed held there are no better known at the paper's value than
    anywhere else) to its posterior mean, and refit there."""
    held_now = design.free & ~stage.free
    if not held_now.any():
        return stage
    pm, pop, pop_sd, summary, hsd = _posterior_means(solver, design, stage, held_now)
    notes = [f"held {PARAM_LABELS[k]}: population model from {n_f} unit(s) that fit it and "
             f"{n_h} that hold it: centre {c:.3g} +- {c_sd:.2g}, between-unit SD {t:.2g}"
             for k, (c, c_sd, t, n_f, n_h) in summary.items() if pop[:, k].any()]
    stage = dataclasses.replace(stage, pop_sd=pop_sd, notes=stage.notes + tuple(notes))
    moved = np.isfinite(pm) & held_now
    if not moved.any():
        return stage
    free = stage.free
    prior = np.where(moved, pm, stage.prior)
    out = solver.solve(free, prior, 1.0 / stage.sigma, stage.mu, stage.isd,
                       solver.warm(np.where(free, stage.theta, prior)))
    reasons = stage.reasons.copy()
    for i, k in zip(*np.nonzero(moved)):
        if pop[i, k]:
            reasons[i, k] += (f"; held at {pm[i, k]:.3g}, its mean given this unit's data and "
                              "where the other units of this fit put it "
                              f"(population +-{pop_sd[i, k]:.2g})")
        else:
            reasons[i, k] += (f"; held at {pm[i, k]:.3g}, its mean given this unit's data and "
                              f"a prior of +-{hsd[i, k]:.2g} around the held value, inside the "
                              "breakpoint order and the human range")
    return dataclasses.replace(stage, out=out, prior=prior, reasons=reasons, held_post=moved,
                               std=covariance(out, free, design.n_valid, design.n_off))
