"""Partial pooling: each subject shrunk toward its group's median (a step of the share fit).

Per group and parameter, ``mu`` is the median of the identified subject estimates and
``tau^2`` the spread left after their own standard errors (method of moments, floored at
:data:`._layout.TAU_FLOOR`); every subject is refitted with prior residuals
``(theta - mu) / tau``, and a held parameter takes its group's median.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pandas as pd

from ._layout import N_PARAMS, PARAM_LABELS, TAU_FLOOR
from ._records import Design, Stage
from ._batch_solver import covariance

MIN_POOL_SUBJECTS = 5
"""Partial pooling needs this many subjects identifying a parameter in a group: a
between-subject spread from 2-4 subjects is too uncertain to shrink anyone by (measured:
with cohorts of 8 subjects in 3 groups and 3 deg noise, shrinking toward 2-3 subjects
dropped alpha's interval coverage to 0.60; benchmarks/bench_coverage.py)."""


def between_spread(x, se, k):
    """Median, between-unit variance ``tau^2`` and median squared standard error of the
    estimates ``x`` (their ``se``) of parameter ``k``: the spread (1.4826 MAD; the SD under
    10 units) minus what their own standard errors explain, floored at :data:`TAU_FLOOR`."""
    med = float(np.median(x))
    spread = 1.4826 * float(np.median(np.abs(x - med)))
    if len(x) < 10:
        spread = float(np.std(x, ddof=1))
    se2 = float(np.median(se ** 2))
    return med, max(spread ** 2 - se2, TAU_FLOOR[k] ** 2), se2


def group_prior(theta, std, ident, groups):
    """Per-unit prior mean and width from the identified estimates of its group, and the
    (group, parameter) pairs left unpooled because their spread is not resolved.

    ``tau^2`` = the group's spread minus the subjects' own squared standard errors
    (method of moments, floored), plus the uncertainty of the group median itself
    ``(tau^2 + se^2) / n``, so a subject is not shrunk toward a centre known less well
    than assumed. A parameter whose ``tau^2`` is below the subjects' median squared
    standard error is not pooled in that group (:data:`MIN_POOL_SUBJECTS` explains why):
    there the spread is the small difference of two similar numbers, each subject would
    be pulled more than halfway to the median, and the median itself comes from the
    subjects that identify the parameter, which identification selects by their values
    (measured: 40 trials, 3 deg noise, groups of 8: c1 covered 0.87, alpha 0.89, b1 and
    b3 0.91 when shrunk so; 0.92-0.96, alpha 0.91, with this rule;
    benchmarks/bench_coverage.py)."""
    u = theta.shape[0]
    unresolved = []
    mu = np.full((u, N_PARAMS), np.nan)
    tau = np.full((u, N_PARAMS), np.nan)
    groups = np.asarray(groups, dtype=object)
    for g in pd.unique(groups):
        m = groups == g
        for j in range(N_PARAMS):
            sel = m & ident[:, j]
            n = int(sel.sum())
            if n < MIN_POOL_SUBJECTS:
                continue
            med, t2, se2 = between_spread(theta[sel, j], std[sel, j], j)
            if t2 < se2:  # the spread is not resolved above the subjects' own errors
                unresolved.append((g, j))
                continue
            t2 = t2 + (t2 + se2) * (np.pi / 2) / n  # var of the median, ~pi/2 x the mean's
            mu[m, j] = med
            tau[m, j] = np.sqrt(t2)
    return mu, tau, unresolved


def pool_partially(solver, design: Design, stage: Stage) -> Stage:
    """Refit every subject with its group's prior (:func:`group_prior`); a held parameter
    takes its group's median where the group has one (not where holding was rejected)."""
    free, held_rejected = stage.free, stage.held_rejected
    mu, tau, unresolved = group_prior(stage.theta, stage.std, stage.ident, solver.units.group)
    has_mu = np.isfinite(mu)
    isd = np.where(np.isfinite(tau) & has_mu & free, 1.0 / np.maximum(tau, 1e-9), 0.0)
    to_group = ~free & has_mu & ~held_rejected[:, None]
    prior = np.where(to_group, mu, stage.prior)
    mu_p = np.where(has_mu, mu, 0.0)
    out = solver.solve(free, prior, 1.0 / stage.sigma, mu_p, isd,
                       solver.warm(np.where(free, stage.theta, prior)))
    reasons = stage.reasons.copy()
    for i, k in zip(*np.nonzero(to_group)):
        reasons[i, k] += "; held at its group's median"
    notes = ["partial pooling: each subject is shrunk toward its group's median "
             "(prior width tau per parameter from the between-subject spread)"]
    if unresolved:
        by_group = {}
        for g, j in unresolved:
            by_group.setdefault(g, []).append(PARAM_LABELS[j])
        names = "; ".join(f"{g} {', '.join(ks)}" for g, ks in by_group.items())
        notes.append("partial pooling: not shrunk, because the between-subject spread is "
                     "not resolved above the subjects' own standard errors (it would pull "
                     f"each subject more than halfway to the group's median): {names}")
    return dataclasses.replace(
        stage, out=out, std=covariance(out, free, design.n_valid, design.n_off),
        reasons=reasons, prior=prior, mu=mu_p, isd=isd, notes=stage.notes + tuple(notes))
