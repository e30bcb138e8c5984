"""The population model of held values: every unit's likelihood enters, the held ones' too,
so a centre is not biased by which units happen to identify a parameter."""

import numpy as np

from gazeshare.fitting._population import held_population
from gazeshare.fitting._share_fit import HUMAN_RANGE, MIN_POOL_SUBJECTS, TAU_FLOOR


def _cohort(seed, n=40, centre=14.0, spread=3.5, se=1.0, cut=14.0):
    """``n`` units of one breakpoint ``b ~ N(centre, spread^2)``. A unit whose b is below
    ``cut`` has too few trials below it: its data only say "b below about b + 2" (flat
    likelihood under that, falling above), and it holds b. The others identify it, with an
    estimate ``b + N(0, se^2)`` and a Gaussian likelihood around it on a +-3 SE grid."""
    rng = np.random.default_rng(seed)
    b = rng.normal(centre, spread, n)
    held = b < cut
    theta = np.full((n, 8), np.nan)
    std = np.full((n, 8), np.nan)
    grids = {}
    for i in range(n):
        if held[i]:
            edge = b[i] + 2.0
            v = np.linspace(edge - 8.0, edge + 8.0, 11)
            ll = np.where(v < edge, 0.0, -0.5 * ((v - edge) / 1.5) ** 2)
            grids[(i, 0)] = (v, ll, 2.0, 29.0)
            theta[i, 0] = 15.0  # the solve's held value (the paper's)
        else:
            x = b[i] + rng.normal(0.0, se)
            theta[i, 0], std[i, 0] = x, se
            v = x + np.linspace(-3.0, 3.0, 7) * se
            grids[(i, 0)] = (v, -0.5 * ((v - x) / se) ** 2, 2.0, 29.0)
    free = np.zeros((n, 8), dtype=bool)
    free[:, 0] = ~held
    ident = free.copy()
    return b, held, theta, std, ident, free, grids


def test_centre_of_held_values_is_not_biased_by_identification():
    errs_centre, z_centre, errs_naive, errs_held = [], [], [], []
    for seed in range(12):
        b, held, theta, std, ident, free, grids = _cohort(seed)
        mean, sd, summary = held_population(grids, theta, std, ident, free, HUMAN_RANGE,
                                            TAU_FLOOR, MIN_POOL_SUBJECTS)
        centre, centre_sd, tau, n_id, n_held = summary[0]
        assert (n_id, n_held) == ((~held).sum(), held.sum())
        assert np.isfinite(mean[held, 0]).all() and np.isnan(mean[~held, 0]).all()
        assert np.all(sd[held, 0] >= tau - 1e-9)  # the prior's spread, not the posterior's
        errs_centre.append(centre - 14.0)
        z_centre.append((centre - 14.0) / centre_sd)
        errs_naive.append(np.median(theta[~held, 0]) - 14.0)
        errs_held.append(np.mean(mean[held, 0] - b[held]))
    # the identifying units alone put the centre 2 deg high (they are the ones with b above
    # 14); so does the model if the held units' one-sided likelihoods are left out (measured:
    # +2.5, and the held values 5 deg high)
    assert np.mean(errs_naive) > 1.5
    # the population model, from all units, is not (measured: -0.25 +- 0.73 per cohort)
    assert abs(np.mean(errs_centre)) < 0.75
    assert np.all(np.abs(z_centre) < 3.5)
    # and the held values, on average, are near the held units' breakpoints (measured +0.44)
    assert abs(np.mean(errs_held)) < 1.0


def test_too_few_units_leave_the_held_values_alone():
    b, held, theta, std, ident, free, grids = _cohort(0, n=6)
    # keep one identifying unit only: nothing but one-sided bounds pins the centre
    keep = np.nonzero(~held)[0][:1]
    drop = np.nonzero(~held)[0][1:]
    ident[drop] = free[drop] = False
    for i in drop:
        del grids[(i, 0)]
    mean, sd, summary = held_population(grids, theta, std, ident, free, HUMAN_RANGE,
                                        TAU_FLOOR, MIN_POOL_SUBJECTS)
    assert len(keep) == 1 and summary == {} and np.isnan(mean).all() and np.isnan(sd).all()
