"""The profile's search for each bound (``_profile._Sides``), on signed roots with known
crossings: no solver, so it runs in well under a second."""

import numpy as np

from gazeshare.fitting import _profile as P


def _search(root_of, theta, std, crit=1.96):
    """Run the search on ``root_of(side, distance)`` (side 0 below, 1 above) for a
    (1, P) estimate; returns the bounds' distances, whether open, and the refits made."""
    theta = np.asarray(theta, dtype=float)[None]
    std = np.asarray(std, dtype=float)[None]
    on = np.ones(theta.shape, dtype=bool)
    sides = P._Sides.start(theta, std, on, np.full(theta.shape, crit))
    refits = 0
    for _ in range(P.MAX_ROUNDS):
        todo = sides.todo & on[..., None]
        if not todo.any():
            break
        refits += int(todo.sum())
        d = sides.next_d
        root = np.stack([root_of(0, d[..., 0]), root_of(1, d[..., 1])], axis=-1)
        sides.add(todo, np.zeros(d.shape), root, np.zeros(d.shape + (theta.shape[1],)))
    dist, open_ = sides.bounds()
    return dist[0], open_[0], refits


def test_a_quadratic_profile_is_the_wald_bound_in_one_refit_per_side():
    std = np.array([2.0, 0.5])
    dist, open_, refits = _search(lambda s, d: d / std, [30.0, 10.0], std)
    np.testing.assert_allclose(dist, 1.96 * std[:, None] * np.ones((2, 2)), rtol=1e-9)
    assert not open_.any() and refits == 4


def test_a_skewed_profile_is_found_within_a_twentieth_of_a_standard_error():
    # steep below, flat above: root = d (1 + 0.3 d) below, d (1 - 0.12 d) above (SE 1)
    def root(side, d):
        return d * (1.0 + 0.3 * d) if side == 0 else d * (1.0 - 0.12 * d)

    dist, open_, refits = _search(root, [40.0], [1.0])
    want_lo = (-1 + np.sqrt(1 + 4 * 0.3 * 1.96)) / (2 * 0.3)
    want_hi = (1 - np.sqrt(1 - 4 * 0.12 * 1.96)) / (2 * 0.12)
    assert abs(dist[0, 0] - want_lo) < 0.05 and abs(dist[0, 1] - want_hi) < 0.05
    assert not open_.any() and refits <= 2 * P.MAX_ROUNDS


def test_a_side_the_data_leave_flat_is_open_at_the_far_end():
    dist, open_, _ = _search(lambda s, d: d if s == 0 else 0.05 * d, [50.0], [1.0])
    assert not open_[0, 0] and open_[0, 1]
    assert abs(dist[0, 1] - P.FAR_SE) < 1e-9


def test_the_domain_ends_the_search():
    # alpha 0.02 below the top of its fitted range, SE 0.05: the upper side stops there
    k = [p.label for p in P.L.PARAMETERS].index("alpha")
    theta = np.array(P.L.PAPER_THETA, dtype=float)
    theta[k] = P._DOMAIN[k, 1] - 0.02
    dist, open_, _ = _search(lambda s, d: d / 0.05 * 0.5, theta, np.full(theta.shape, 0.05))
    assert open_[k, 1] and abs(dist[k, 1] - 0.02) < 1e-9
