"""The share parameters, one row each: the vocabulary the whole calibration reads.

:data:`PARAMETERS` is the parameter vector ``theta`` of the share fit, in order: its
table label, the parameter-file field it is written to (and the element of that field),
its unit, the plausible human range, its domain in the solver, and the two widths the
identification and the pooling judge it by. The solver's coordinates, identification,
uncertainty, parameter files, report and validation table all read their names, slices
and limits from here, so adding a parameter is one row here plus its formula (the model
that uses it, and where in the data it acts).

Imports numpy and :mod:`gazeshare.model` only (no JAX): the CLI and the report read it.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np

Z95 = 1.959963984540054
"""The two-sided 95% point of the standard normal, ``scipy.stats.norm.ppf(0.975)``."""


@dataclass(frozen=True)
class Domain:
    """Where a parameter may lie in the solver, and how it is reported.

    ``chain``: an ordered chain of breakpoints (``b1 < b2 < ...``, at least
    ``_solver._MIN_GAP`` apart, the last below ``limit`` deg, the axis the chain's
    breakpoints are read on, ``|yaw|`` or ``|pitch|``); ``weight``: a bounded weight,
    fitted on ``fit_range`` (so the paper's 1 is an interior point) and reported clipped
    to ``report_range``."""

    kind: str  # "chain" or "weight"
    axis: str = ""  # chains: "yaw" or "pitch", the target angle their breakpoints split
    limit: float = np.inf  # chains: the last breakpoint stays below it (deg)
    fit_range: tuple = (-np.inf, np.inf)
    report_range: tuple = (-np.inf, np.inf)


YAW_CHAIN = Domain("chain", axis="yaw", limit=180.0, report_range=(0.0, np.inf))
PITCH_CHAIN = Domain("chain", axis="pitch", limit=90.0, report_range=(0.0, np.inf))
WEIGHT = Domain("weight", fit_range=(-0.05, 1.05), report_range=(0.0, 1.0))


@dataclass(frozen=True)
class Param:
    """One share parameter (a row of :data:`PARAMETERS`)."""

    label: str  # its name in tables, the report and messages: "b1_deg"
    path: str  # the parameter-file field: "share.yaw_breakpoints_deg"
    element: int | None  # the element of that field (None: the field is one number)
    unit: str  # "deg" or ""
    human_range: tuple  # plausible human values: outside is fitted and flagged
    domain: Domain
    unidentified_std: float  # a standard error above this is not identified
    tau_floor: float  # the least between-subject SD partial pooling assumes

    @property
    def field(self) -> str:
        """The dotted field with its element, as ``gazeshare validate`` names it."""
        return self.path if self.element is None else f"{self.path}[{self.element}]"

    @property
    def suffix(self) -> str:
        """`` deg`` or nothing: the unit as messages append it to a number."""
        return f" {self.unit}" if self.unit else ""


PARAMETERS = (
    Param("b1_deg", "share.yaw_breakpoints_deg", 0, "deg", (2.0, 45.0), YAW_CHAIN, 10.0, 0.5),
    Param("b2_deg", "share.yaw_breakpoints_deg", 1, "deg", (5.0, 75.0), YAW_CHAIN, 10.0, 0.5),
    Param("b3_deg", "share.yaw_breakpoints_deg", 2, "deg", (10.0, 120.0), YAW_CHAIN, 10.0, 1.0),
    Param("b4_deg", "share.yaw_breakpoints_deg", 3, "deg", (40.0, 180.0), YAW_CHAIN, 15.0, 2.0),
    Param("c1_deg", "share.pitch_breakpoints_deg", 0, "deg", (2.0, 35.0), PITCH_CHAIN, 10.0, 0.5),
    Param("c2_deg", "share.pitch_breakpoints_deg", 1, "deg", (4.0, 60.0), PITCH_CHAIN, 10.0, 0.5),
    Param("alpha", "share.alpha", None, "", (0.3, 1.0), WEIGHT, 0.2, 0.01),
    Param("beta", "share.beta", None, "", (0.3, 1.0), WEIGHT, 0.2, 0.01),
)
"""The share parameter vector ``theta``, in order (paper eq. 3-8)."""

PARAM_LABELS = tuple(p.label for p in PARAMETERS)
N_PARAMS = len(PARAMETERS)
INDEX = {p.label: k for k, p in enumerate(PARAMETERS)}
"""Label -> position in ``theta``."""

HUMAN_RANGE = np.array([p.human_range for p in PARAMETERS], dtype=float)
"""(P, 2) plausible human range of each parameter: an estimate outside it is reported as
fitted and flagged, never replaced."""
UNIDENTIFIED_STD = np.array([p.unidentified_std for p in PARAMETERS])
TAU_FLOOR = np.array([p.tau_floor for p in PARAMETERS])


def _as_index(ks):
    """Positions ``ks`` as a slice where they are contiguous (a view, not a copy)."""
    ks = list(ks)
    if ks and ks == list(range(ks[0], ks[-1] + 1)):
        return slice(int(ks[0]), int(ks[-1]) + 1)
    return np.array(ks, dtype=int)


def _chains():
    out = []
    for d in (YAW_CHAIN, PITCH_CHAIN):
        ks = tuple(k for k, p in enumerate(PARAMETERS) if p.domain is d)
        if ks:
            out.append((d, ks))
    return tuple(out)


CHAIN_DOMAINS = _chains()
"""``((domain, positions), ...)``: each ordered breakpoint chain, lowest first."""
CHAINS = tuple(ks for _, ks in CHAIN_DOMAINS)
"""The ordered breakpoint chains (positions): yaw b1 < b2 < b3 < b4, pitch c1 < c2."""
IS_BREAKPOINT = np.array([p.domain.kind == "chain" for p in PARAMETERS])
IS_WEIGHT = np.array([p.domain.kind == "weight" for p in PARAMETERS])
BREAKPOINTS = _as_index(np.flatnonzero(IS_BREAKPOINT))
WEIGHTS = _as_index(np.flatnonzero(IS_WEIGHT))
"""Positions of the breakpoints and of the weights (slices where contiguous)."""
AXIS = tuple(p.domain.axis for p in PARAMETERS)
"""Per parameter, the target axis its breakpoint is read on ("yaw", "pitch"; "" for weights)."""
SIDE_LIMIT = np.array([p.domain.limit for p in PARAMETERS])
"""Per parameter, the end of its axis (180 deg yaw, 90 deg pitch; inf for weights)."""


def partner(k: int) -> int:
    """The breakpoint that bounds the same ramp as breakpoint ``k`` (b1-b2, b3-b4, c1-c2):
    chains pair their breakpoints in order."""
    for ks in CHAINS:
        if k in ks:
            j = ks.index(k)
            return ks[j + 1] if j % 2 == 0 else ks[j - 1]
    raise ValueError(f"{PARAMETERS[k].label} is not a breakpoint")


def field_positions(params=PARAMETERS) -> dict:
    """Parameter-file field -> the positions of ``theta`` it holds (an int for a field
    that is one number, a slice or index array for a list), in file order, for the
    parameter vector ``params`` (:data:`PARAMETERS` or :data:`EYE_RANGE_PARAMETERS`)."""
    out = {}
    for k, p in enumerate(params):
        out.setdefault(p.path, []).append((p.element, k))
    return {path: (ks[0][1] if ks[0][0] is None else _as_index([k for _, k in sorted(ks)]))
            for path, ks in out.items()}


FIELD_POSITIONS = field_positions()


def fields_of(theta, as_float=False) -> dict:
    """``theta`` (..., P) as ``{field name: value}`` for :class:`gazeshare.model.ShareParams`
    (a tuple of the elements for a list field). ``as_float``: Python floats (one unit).
    ``P`` names the model: the paper's eight parameters or the eye-range model's twelve."""
    conv = float if as_float else (lambda x: x)
    out = {}
    positions = FIELD_POSITIONS if theta.shape[-1] == N_PARAMS else EYE_RANGE_FIELD_POSITIONS
    for path, pos in positions.items():
        name = path.split(".", 1)[1]
        if isinstance(pos, int):
            out[name] = conv(theta[..., pos])
        else:
            ks = range(pos.start, pos.stop) if isinstance(pos, slice) else pos
            out[name] = tuple(conv(theta[..., k]) for k in ks)
    return out


def model_of(n_params: int) -> str:
    """The share model of a parameter vector of ``n_params``: ``"paper"`` (eq. 3-8, the
    eight of :data:`PARAMETERS`) or ``"eye_range"`` (:data:`EYE_RANGE_PARAMETERS`)."""
    if n_params == N_PARAMS:
        return "paper"
    if n_params == len(EYE_RANGE_PARAMETERS):
        return "eye_range"
    raise ValueError(f"no share model has {n_params} parameters")


def parameters_of(n_params: int) -> tuple:
    """The layout rows of a parameter vector of ``n_params`` (see :func:`model_of`)."""
    return PARAMETERS if model_of(n_params) == "paper" else EYE_RANGE_PARAMETERS


def share_params(theta, as_float=False):
    """:class:`gazeshare.model.ShareParams` of ``theta`` (..., P): arrays (numpy or JAX)
    with the batch shape, or Python floats when ``as_float`` (one unit); the model named by
    ``P`` (:func:`model_of`)."""
    from gazeshare.model import ShareParams

    return ShareParams(**fields_of(theta, as_float), model=model_of(theta.shape[-1]))


def weight_range(n_params: int) -> tuple:
    """``(lo, hi)``: the fitted range of the weights in a parameter vector of ``n_params``
    (:data:`WEIGHT` in the paper's model, :data:`EYE_RANGE_WEIGHT` in the eye-range one)."""
    return parameters_of(n_params)[INDEX["alpha"]].domain.fit_range


def paper_theta() -> np.ndarray:
    """(P,) the paper's values (:func:`gazeshare.model.paper_params`), in ``theta`` order."""
    from gazeshare.model import paper_params

    p = paper_params()
    vals = []
    for q in PARAMETERS:
        section, name = q.path.split(".", 1)
        v = getattr(getattr(p, section), name)
        vals.append(float(v if q.element is None else v[q.element]))
    return np.array(vals)


PAPER_THETA = paper_theta()


def clip_weights(x):
    """``x`` (..., P) with its weights clipped to their reported range ([0, 1]), in place
    (numpy); returned."""
    lo, hi = WEIGHT.report_range
    x[..., WEIGHTS] = np.clip(x[..., WEIGHTS], lo, hi)
    return x


def clip_interval(lo, hi):
    """Interval ends ``lo``, ``hi`` (..., P) inside the reported ranges, in place: weights
    in [0, 1], breakpoints at or above 0."""
    clip_weights(lo)
    clip_weights(hi)
    lo[..., BREAKPOINTS] = np.maximum(lo[..., BREAKPOINTS], 0.0)
    return lo, hi


# The eye-range model's own parameters (docs/share-model.md): the rows above and these.
# Each is a value with a fixed range in the solver (``bounded``); at the paper's point
# (eye_start_gain = head_start_gain = 0, head_gain = 1, eye_range_deg = 180) the model is
# eq. 3-8, so the paper's model is the rows above with these held there.
EYE_RANGE_ROWS = (
    Param("eye_start_gain", "share.eye_start_gain", None, "", (0.0, 1.2),
          Domain("bounded", fit_range=(-0.5, 1.5), report_range=(-2.0, 2.0)), 0.3, 0.05),
    Param("head_gain", "share.head_gain", None, "", (0.4, 1.0),
          Domain("bounded", fit_range=(0.0, 1.05), report_range=(0.0, 1.0)), 0.2, 0.02),
    Param("eye_range_deg", "share.eye_range_deg", None, "deg", (25.0, 60.0),
          Domain("bounded", fit_range=(10.0, 180.0), report_range=(10.0, 180.0)), 20.0, 2.0),
    Param("head_start_gain", "share.head_start_gain", None, "", (0.0, 1.2),
          Domain("bounded", fit_range=(-1.0, 1.5), report_range=(-2.0, 2.0)), 0.3, 0.05),
)
EYE_RANGE_WEIGHT = Domain("weight", fit_range=(-0.5, 1.5), report_range=(0.0, 1.0))
"""The weights' domain in the eye-range model: fitted half a unit beyond [0, 1] on each
side. A person's alpha lies near 1 and the eye-range model informs it by the few shifts
inside the start-moved eye-only range, so its standard error reaches a few hundredths to
a tenth: on (-0.05, 1.05) the estimate and its profile interval would end at the bound,
the interval would stay open there, and the units with a high estimate would drop out
of the identified ones (a bias of the rest toward low alpha)."""
EYE_RANGE_PARAMETERS = tuple(dataclasses.replace(p, domain=EYE_RANGE_WEIGHT)
                             if p.domain is WEIGHT else p for p in PARAMETERS) + EYE_RANGE_ROWS
"""The eye-range model's parameter vector: the paper's eight (the weights on
:data:`EYE_RANGE_WEIGHT`), then its own four."""
EYE_RANGE_LABELS = tuple(p.label for p in EYE_RANGE_PARAMETERS)
EYE_RANGE_PAPER_POINT = np.concatenate([PAPER_THETA, [0.0, 1.0, 180.0, 0.0]])
"""(12,) the eye-range model at the paper's point: eq. 3-8 with the paper's values."""
EYE_RANGE_FIELD_POSITIONS = field_positions(EYE_RANGE_PARAMETERS)
IS_BOUNDED = np.array([p.domain.kind == "bounded" for p in EYE_RANGE_PARAMETERS])
"""Of the eye-range vector: the parameters with a fixed fitted range (its own four)."""
BOUNDED_RANGE = np.array([p.domain.fit_range for p in EYE_RANGE_PARAMETERS if
                          p.domain.kind == "bounded"], dtype=float)
"""(4, 2) the fitted range of each of them, in order."""
