"""The population model of held values: every unit's likelihood enters, the held ones' too,
so a centre is not biased by which units happen to identify a parameter."""

import numpy as np

from gazeshare.fitting._population import held_population
from gazeshare.fitting._layout import HUMAN_RANGE, TAU_FLOOR
from gazeshare.fitting._pooling import MIN_POOL_SUBJECTS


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


def test_between_unit_spread_does_not_collapse_in_cohorts_of_noisy_estimates():
    # 24 units whose estimates are as noisy as the population is wide (SE 3 deg, spread
    # 3.5): their spread often looks no wider than their errors. A prior flat in tau keeps
    # tau honest there; one flat in log tau (the geometric grid taken unweighted) put it
    # under 2 deg in 20% of such cohorts (measured; 2% with the flat prior)
    taus = []
    for seed in range(40):
        b, held, theta, std, ident, free, grids = _cohort(seed, n=24, se=3.0)
        _, _, summary = held_population(grids, theta, std, ident, free, HUMAN_RANGE,
                                        TAU_FLOOR, MIN_POOL_SUBJECTS)
        taus.append(summary[0][2])
    taus = np.array(taus)
    assert np.mean(taus < 2.0) <= 0.08
    assert 2.8 < np.mean(taus) < 4.5  # measured 3.71 (true 3.5)


def test_adjusted_profile_is_the_likelihood_integrated_over_linear_parameters():
    # y = a1 max(x - psi, 0) + a2 x + noise: for each psi on a grid, the profile (a1, a2
    # refitted) plus the adjustment equals the likelihood integrated over (a1, a2), up to
    # one constant; the profile alone does not (the hinge's information changes with psi)
    from gazeshare.fitting._profile import nuisance_adjustment

    rng = np.random.default_rng(3)
    x = np.sort(rng.uniform(0.0, 40.0, 25))
    y = 0.8 * np.maximum(x - 15.0, 0.0) + 0.3 * x + rng.normal(0.0, 1.0, x.size)
    psis = np.linspace(8.0, 24.0, 9)
    prof, adj, integ = [], [], []
    for psi in psis:
        f = np.stack([np.maximum(x - psi, 0.0), x], axis=1)
        a_hat = np.linalg.lstsq(f, y, rcond=None)[0]
        prof.append(-0.5 * np.sum((y - f @ a_hat) ** 2))
        jtj = np.zeros((8, 8))
        jtj[np.ix_([1, 2], [1, 2])] = f.T @ f
        free = np.zeros(8, dtype=bool)
        free[:3] = True  # parameter 0 is the one on the grid
        adj.append(nuisance_adjustment(jtj[None], free[None], np.array([0]))[0])
        # the integral by quadrature over a box of +-8 SE around the estimate
        cov = np.linalg.inv(f.T @ f)
        se = np.sqrt(np.diag(cov))
        g1 = a_hat[0] + np.linspace(-8, 8, 321) * se[0]
        g2 = a_hat[1] + np.linspace(-8, 8, 321) * se[1]
        a1, a2 = np.meshgrid(g1, g2, indexing="ij")
        r = y[None, None, :] - a1[..., None] * f[:, 0] - a2[..., None] * f[:, 1]
        ll = -0.5 * np.sum(r ** 2, axis=-1)
        top = ll.max()
        integ.append(top + np.log(np.sum(np.exp(ll - top)) * (g1[1] - g1[0]) * (g2[1] - g2[0])))
    prof, adj, integ = map(np.array, (prof, adj, integ))
    assert np.ptp(prof + adj - integ) < 1e-3
    assert np.ptp(prof - integ) > 0.3


def test_a_parameter_without_information_at_some_grid_point_leaves_the_whole_grid():
    # a breakpoint with no trial left in its range at one grid point has no finite
    # integral: it is left out of that grid's adjustment at every point (not the point
    # dropped, which would cut the grid short), and other grids keep it
    from gazeshare.fitting._profile import nuisance_adjustment

    rng = np.random.default_rng(0)
    jtj = np.zeros((4, 8, 8))
    for r in range(4):
        a = rng.normal(size=(30, 8))
        jtj[r] = a.T @ a
    jtj[1, 3, :] = jtj[1, :, 3] = 0.0  # parameter 3 has no information at row 1
    free = np.ones((4, 8), dtype=bool)
    k = np.zeros(4, dtype=int)
    cell = np.array([0, 0, 1, 1])
    adj = nuisance_adjustment(jtj, free, k, cell)
    assert np.isfinite(adj).all()
    without = free.copy()
    without[:, 3] = False
    ref = nuisance_adjustment(jtj, without, k)
    np.testing.assert_allclose(adj[:2], ref[:2])  # grid 0: parameter 3 left out
    np.testing.assert_allclose(adj[2:], nuisance_adjustment(jtj, free, k)[2:])  # grid 1 keeps it
    # without the grouping each row is its own grid: row 0 would keep parameter 3
    assert not np.isclose(nuisance_adjustment(jtj, free, k)[0], adj[0])


class _Units:
    """The few fields of a unit table that the held posterior reads: each unit's trials
    at ``yaw`` (deg), every channel measured."""

    def __init__(self, yaw):
        self.yaw = np.asarray(yaw, dtype=float)
        self.pitch = np.zeros_like(self.yaw)
        self.n_trials = np.full(len(self.yaw), self.yaw.shape[1])
        self.ids = list(range(len(self.yaw)))

    def trials_beside(self, value):
        # every parameter read on |yaw| (pitch unused; the weights' counts are not read)
        a = np.abs(self.yaw)[:, None, :]
        v = np.asarray(value, dtype=float)[:, :, None]
        return (a < v).sum(axis=2), (a > v).sum(axis=2)


def _sharp_b1(centre, width):
    """A solver stand-in: the loss of a refit with b1 fixed at ``v`` is
    ``0.5 ((v - centre) / width)^2`` (a free refit: 0), information the identity."""

    def refit(rows, free, fixed, *args, **kwargs):
        held = ~free[:, 0]
        loss = np.where(held, 0.5 * ((fixed[:, 0] - centre) / width) ** 2, 0.0)
        r = len(free)
        return {"loss": loss, "jtj": np.tile(np.eye(8), (r, 1, 1)), "theta": fixed}

    return refit


class _Solver:
    """The few parts of a BatchSolver the held posterior uses: its units, their subsets,
    and refits (``refit``)."""

    def __init__(self, units, refit):
        self.units, self.refit = units, refit

    def subset(self, idx):
        return self


def test_a_posterior_narrower_than_the_grid_is_read_on_a_finer_one():
    """Held b1 at 15 +- 4 (grid spacing 2 deg); the data put it at 11.3 +- 0.3. With trials
    on both sides of the peak the posterior mean is read on a finer grid (exact here:
    both Gaussian); with no trial below it, the data's reading is an extrapolation of the
    model and the posterior stays unread."""
    from gazeshare.fitting._profile import held_posterior

    u = 1
    free = np.ones((u, 8), dtype=bool)
    free[:, 0] = False
    held = ~free
    value = np.array([[15.0, 30.0, 50.0, 130.0, 10.0, 20.0, 0.5, 0.5]])
    sd = np.full((u, 8), np.nan)
    sd[:, 0] = 4.0
    n = 40
    out = {"loss": np.zeros(u), "psi2": np.full(u, float(n - 7)), "dpsi_mean": np.ones(u)}
    args = (value, value, held, value, sd, np.ones((u, 7)), np.zeros((u, 8)),
            np.zeros((u, 8)), out, np.full(u, n), np.zeros(u, dtype=int))

    def posterior(yaw):
        theta, _, held_, held_value, held_sd, *rest = args
        solver = _Solver(_Units(yaw), _sharp_b1(11.3, 0.3))
        mean, grids = held_posterior(solver, theta, free, held_, held_value, held_sd, *rest,
                                     min_side=3)
        return mean[0, 0], (0, 0) in grids

    exact = (11.3 / 0.3 ** 2 + 15.0 / 4.0 ** 2) / (1 / 0.3 ** 2 + 1 / 4.0 ** 2)
    mean, has_grid = posterior(np.linspace(2.0, 60.0, n)[None, :])
    assert abs(mean - exact) < 0.01 and has_grid
    mean, has_grid = posterior(np.linspace(12.0, 60.0, n)[None, :])  # none below 11
    assert np.isnan(mean) and not has_grid
