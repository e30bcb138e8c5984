"""Where a held parameter lies, read from every unit of the fit (a hierarchical model).

A parameter is held for a unit when that unit's data do not pin it down, but the other units
of the same fit say where the population's values lie. The units that identify a breakpoint
are not a fair sample of it, though: a subject whose b1 is small has few trials below it and
is the one whose b1 ends up held, so the median of the identifying units sits above the
population's (measured, 40 trials and 3 deg noise: 16.2 against a true 13.9 deg). Every unit's
likelihood has to enter, the held ones' too, for the centre to be right.

Model, per parameter: each unit's value ``b_i ~ N(m, tau^2)``. Every unit enters with the
likelihood of its data on a grid (:func:`gazeshare.fitting._profile.held_posterior`: the
other free parameters refitted at each point, so a profile likelihood), interpolated in
between: a unit that holds the parameter on its held posterior's grid, a unit that fits it
on a grid of its estimate +-3 standard errors (a Gaussian ``x_i ~ N(b_i, se_i^2)`` where it
has no grid). A Gaussian at each estimate would not do: the estimates of the identifying
units are selected by their values too (measured there: 1.0 deg above their own true
values). ``m`` (flat over the plausible human range) and ``tau`` (flat from the pooling
floor to a quarter of that range) are integrated over on a grid, so a centre known from 8
subjects is as uncertain as 8 subjects make it. A held unit's value is then its posterior
mean under that model, and the spread the other parameters' intervals take for it is the
population's predictive SD,
``sqrt(E[tau^2] + Var[m])`` (the prior's, as for every held value: the unit's own reading of
the parameter is the one identification declined to trust).
"""

from __future__ import annotations

import numpy as np

N_B = 401   # grid of one unit's value
N_M = 81    # grid of the population centre
N_TAU = 24  # grid of the population spread


def held_population(grids, theta, std, ident, free, human_range, tau_floor, min_units):
    """Population posterior means and predictive SDs of the held parameters.

    ``grids``: ``{(unit, parameter): (values, log_likelihood, low, high)}`` from the held
    posterior (sorted grid values, the data's log-likelihood there up to a constant, and the
    bounds the breakpoint order and domain set). ``theta``/``std``/``ident``/``free``: (U, P)
    estimates, standard errors and masks. A unit whose parameter is free enters by its grid
    where it has one, else (identified) as a Gaussian estimate. A parameter is modelled only
    where at least ``min_units`` units enter, at least two of them identifying it (otherwise
    nothing pins the centre but one-sided bounds).

    Returns ``(mean, sd, summary)``: (U, P) posterior means and predictive SDs (NaN where
    not modelled) and ``{parameter: (centre, centre_sd, tau, n_free, n_held)}``."""
    u, p = theta.shape
    mean = np.full((u, p), np.nan)
    sd = np.full((u, p), np.nan)
    summary = {}
    for k in range(p):
        ided = (ident[:, k] & free[:, k] & np.isfinite(theta[:, k]) & np.isfinite(std[:, k])
                & (std[:, k] > 0))
        cells = sorted(i for (i, kk) in grids if kk == k and not free[i, k])
        probed = sorted(i for (i, kk) in grids if kk == k and free[i, k])
        n_g = int(ided.sum())
        sel = ided.copy()
        sel[probed] = False  # these enter by their likelihood on the grid
        n_free = int(sel.sum()) + len(probed)
        if not cells or n_g < 2 or n_free + len(cells) < min_units:
            continue
        lo_r, hi_r = float(human_range[k, 0]), float(human_range[k, 1])
        wide = (hi_r - lo_r) / 4.0
        m = np.linspace(lo_r, hi_r, N_M)
        tau = np.geomspace(float(tau_floor[k]), wide, N_TAU)
        b = np.linspace(lo_r - wide, hi_r + wide, N_B)
        db = b[1] - b[0]
        mm, tt = np.meshgrid(m, tau, indexing="ij")  # (M, T)
        mm, tt = mm.ravel(), tt.ravel()
        # population density of one unit's value, (B, M*T)
        dens = np.exp(-0.5 * ((b[:, None] - mm[None, :]) / tt[None, :]) ** 2) / (
            tt[None, :] * np.sqrt(2.0 * np.pi))
        x, se = theta[sel, k], std[sel, k]
        var = se[:, None] ** 2 + tt[None, :] ** 2
        log_post = np.sum(-0.5 * (x[:, None] - mm[None, :]) ** 2 / var - 0.5 * np.log(var),
                          axis=0)
        lik = np.stack([_likelihood_on(b, *grids[(i, k)]) for i in cells])  # (C, B)
        norm = lik @ dens * db  # (C, M*T): each held unit's marginal likelihood
        if probed:
            lik_p = np.stack([_likelihood_on(b, *grids[(i, k)]) for i in probed])
            log_post = log_post + np.sum(np.log(np.maximum(lik_p @ dens * db, 1e-300)), axis=0)
        log_post = log_post + np.sum(np.log(np.maximum(norm, 1e-300)), axis=0)
        # flat in tau: the grid is geometric, so each point weighs its width (~tau). Flat in
        # log tau would let a cohort whose estimates happen to spread no wider than their
        # errors collapse tau toward the floor (Gelman 2006)
        log_post = log_post + np.log(tt)
        w = np.exp(log_post - log_post.max())
        w /= w.sum()
        centre = float(w @ mm)
        centre_var = float(w @ (mm - centre) ** 2)
        tau2 = float(w @ tt ** 2)
        # each held unit's posterior on b: its likelihood x the population density, mixed
        # over (m, tau) by their posterior given every unit
        q = np.where(norm > 0, w[None, :] / np.maximum(norm, 1e-300), 0.0)  # (C, M*T)
        post = lik * (q @ dens.T)  # (C, B)
        for c, i in enumerate(cells):
            tot = post[c].sum()
            if not np.isfinite(tot) or tot <= 0:
                continue
            pc = post[c] / tot
            mean[i, k] = float(pc @ b)
            sd[i, k] = np.sqrt(tau2 + centre_var)
        summary[k] = (centre, np.sqrt(centre_var), np.sqrt(tau2), n_free, len(cells))
    return mean, sd, summary


def _likelihood_on(b, v, log_lik, low, high):
    """A held unit's likelihood on ``b`` from its grid ``v`` (sorted) and log-likelihood:
    linear in the log between grid points; beyond the grid, flat where the log-likelihood
    was rising toward the edge and continued at the edge's slope where it was falling (a
    loss that climbs away from the data keeps climbing); zero outside ``[low, high]``."""
    ll = np.interp(b, v, log_lik)
    if len(v) >= 2:
        s_lo = (log_lik[1] - log_lik[0]) / max(v[1] - v[0], 1e-12)
        s_hi = (log_lik[-1] - log_lik[-2]) / max(v[-1] - v[-2], 1e-12)
        below, above = b < v[0], b > v[-1]
        if s_lo > 0:  # falling toward lower values
            ll[below] = log_lik[0] - s_lo * (v[0] - b[below])
        if s_hi < 0:
            ll[above] = log_lik[-1] + s_hi * (b[above] - v[-1])
    ll = ll - ll.max()
    return np.where((b >= low) & (b <= high), np.exp(ll), 0.0)
