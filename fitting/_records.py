"""The frozen records passed between the steps of a share fit (:func:`._share_fit.fit_share`).

Each step is a function of its inputs that returns a new record; nothing changes a record
once it is built (:func:`dataclasses.replace` makes the next one).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ._layout import N_PARAMS


@dataclass(frozen=True)
class Design:
    """What the design allows, judged before any solve."""

    free: np.ndarray  # (U, P) parameters the measured channels can inform
    reasons: np.ndarray  # (U, P) why each other one cannot ("" where free)
    paper: np.ndarray  # (U, P) the paper's values: the first prior of a held parameter
    n_valid: np.ndarray  # (U,) measured samples
    n_off: np.ndarray  # (U,) channel offsets fitted (0 without fit_offsets)

    @property
    def zeros(self) -> np.ndarray:
        """(U, P) zeros: no pooling prior."""
        return np.zeros((self.free.shape[0], N_PARAMS))


@dataclass(frozen=True)
class Stage:
    """One solve of every unit and what it says: the state between two steps."""

    out: dict  # the solver's outputs (:func:`._solver.unpack`), numpy, per unit
    free: np.ndarray  # (U, P) fitted (True) or held (False) in this solve
    std: np.ndarray  # (U, P) Gauss-Newton standard errors of the free parameters
    ident: np.ndarray  # (U, P) identified (:func:`._identify.judge_identified`)
    reasons: np.ndarray  # (U, P) why not identified ("" where it is)
    prior: np.ndarray  # (U, P) the values the held parameters are held at
    sigma: np.ndarray  # (U, C) the noise sigmas of the first solve (its whitening)
    mu: np.ndarray  # (U, P) partial pooling's prior mean (0 where none)
    isd: np.ndarray  # (U, P) its inverse width (0: no prior)
    held_rejected: np.ndarray  # (U,) holding at the paper's values is rejected by the data
    held_post: np.ndarray  # (U, P) held at the posterior mean given the unit's data
    pop_sd: np.ndarray  # (U, P) a held value's spread from the population model (NaN: none)
    notes: tuple = field(default_factory=tuple)  # what the report says about the fit

    @property
    def theta(self) -> np.ndarray:
        return np.asarray(self.out["theta"], dtype=float)


def replace_rows(out: dict, idx, part: dict, keep=()) -> dict:
    """A copy of the solver outputs ``out`` with rows ``idx`` taken from ``part`` (the keys
    both have, but those in ``keep``)."""
    new = dict(out)
    for key in out:
        if key in part and key not in keep:
            arr = np.array(out[key], copy=True)
            arr[idx] = np.asarray(part[key])
            new[key] = arr
    return new
