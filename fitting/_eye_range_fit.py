"""The data choose the share model: each unit fitted with the eye-range model and with the
paper's (eq. 3-8, the eye-range model held at its paper point), compared on held-out trials.

1. *Free parameters by design*: the twelve of :data:`gazeshare.fitting._layout.
   EYE_RANGE_PARAMETERS`, less what the data cannot inform: the pitch breakpoints without
   pitch shifts, beta, b3, b4 and the head-start gain without a torso (the head is then
   head-in-world; b4 is held at 180 deg, no root turn, when no root is measured, so the
   head-in-world carries the whole shift), the eye-start gain without recorded eye
   starts, the head-start gain without recorded head starts. The paper's candidate also
   holds the eye-range parameters at the paper's point.
2. *One fit* (:func:`fit_candidates`): every unit's two candidates in one batched solve
   of the share fit's solver (:class:`gazeshare.fitting._batch_solver.BatchSolver` on the
   twelve parameters: the 16 starts of :func:`candidate_starts` ranked on the exact model,
   the best annealed over :data:`TEMPERATURES_DEG` with the noise sigma of each channel
   re-estimated (1.4826 MAD) after every stage, then polished on the exact model; Huber
   loss at :data:`HUBER_K` sigma; channel offsets profiled out). Gauss-Newton (Huber
   M-estimator) covariance of the whitened residuals for the intervals.
3. *Held-out comparison* (:func:`heldout_residuals`, :func:`select_all`):
   :data:`N_FOLDS`-fold cross-validation, folds interleaved within each block; both
   candidates refitted on each training part (warm-started from their full fit, sigmas
   fixed at the eye-range fit's; every refit of every unit batched) and scored on the
   held-out trials by the Huber loss of their whitened residuals (each channel's offset
   the training part's). The eye-range model is selected when its held-out loss is lower
   by more than :data:`SELECT_Z` standard errors of the paired per-trial differences
   (one-sided 5%): on data from the paper's model it is selected in at most about 5% of
   units (measured in ``benchmarks/bench_eye_range.py``).

Numpy and the share fit's solver; the model is :mod:`gazeshare.model`'s (one function, exact and
smooth).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field

import numpy as np
import pandas as pd

from . import _layout as L

N_FOLDS = 5
SELECT_Z = 1.6448536269514722
"""One-sided 95% point of the standard normal: the selection rule's threshold."""
HUBER_K = 2.5
TEMPERATURES_DEG = (1.0, 0.25, 0.05)
MIN_SIDE = 3  # trials on each side of a breakpoint for it to count as identified
_SIGMA_INIT = 2.0
_N = len(L.EYE_RANGE_PARAMETERS)
_K = {p.label: k for k, p in enumerate(L.EYE_RANGE_PARAMETERS)}
_EXTRA = np.array([_K[p.label] for p in L.EYE_RANGE_ROWS])
from gazeshare.model import CHANNELS as _CHANNELS  # noqa: E402  (the one channel order)

_EYE_X, _HEAD_X = _CHANNELS.index("eye_yaw_deg"), _CHANNELS.index("head_yaw_deg")
_PITCH = [k for k, c in enumerate(_CHANNELS) if c.endswith("_pitch_deg")]
_EYE_Y = _CHANNELS.index("eye_pitch_deg")
RULE = (f"{N_FOLDS}-fold cross-validation (folds interleaved within blocks); both models "
        "fitted on each training part, scored on the held-out trials by the Huber loss "
        f"(k = {HUBER_K} sigma) of their whitened residuals; eye_range selected when its "
        f"held-out loss is lower by more than {SELECT_Z:.3f} standard errors of the paired "
        "per-trial differences (one-sided 5%)")


@dataclass
class Trials:
    """One unit's trials: targets, starts (0 where not recorded), the measured channels."""

    yaw: np.ndarray
    pitch: np.ndarray
    starts: np.ndarray  # (N, 3): eye-in-head yaw, eye-in-head pitch, head-on-torso yaw
    importance: np.ndarray
    obs: np.ndarray  # (N, 7) NaN where not measured
    block: np.ndarray  # (N,) str
    fold_torso: bool
    fold_root: bool  # no root column: a root turn would be in the head-in-world

    def take(self, idx) -> "Trials":
        return Trials(self.yaw[idx], self.pitch[idx], self.starts[idx], self.importance[idx],
                      self.obs[idx], self.block[idx], self.fold_torso, self.fold_root)

    def __len__(self):
        return len(self.yaw)


@dataclass
class CandidateFit:
    """A fitted candidate: natural parameters (12,), which were free, the noise, the
    Gauss-Newton standard errors (NaN where held), the exact model's residuals and, for
    the eye-range candidate, the profile-likelihood 95% interval of each free parameter
    (``lo``/``hi``, NaN where not profiled; ``open``: the statistic never reached the 95%
    point on that side within the grid, so the data do not bound it there)."""

    theta: np.ndarray
    free: np.ndarray
    sigma: np.ndarray  # (7,)
    std: np.ndarray
    residuals: np.ndarray  # (N, 7), NaN where not measured
    cost: float  # the solve's robust loss at its noise weights
    psi2: float  # sum psi^2 and mean psi' of its whitened residuals (the robust scale)
    dpsi_mean: float
    jtj: np.ndarray  # (12, 12) its Gauss-Newton information (a profile refit's start)
    lo: np.ndarray | None = None  # (12,)
    hi: np.ndarray | None = None
    open: np.ndarray | None = None  # (12,) bool: either side open


@dataclass
class Selection:
    """Both candidates of a unit and the data's choice."""

    selected: str
    paper: CandidateFit
    eye_range: CandidateFit
    heldout: dict  # model -> {"heldout_scale_deg", "channels": {...}, "heldout_loss"}
    z: float
    n_heldout: int
    identified: np.ndarray  # (12,) of the eye-range fit
    reasons: list = field(default_factory=list)

    def record(self) -> dict:
        """``provenance.model_selection`` (JSON-ready)."""
        cands = {}
        for name, fit in (("paper", self.paper), ("eye_range", self.eye_range)):
            h = self.heldout[name]
            cands[name] = {"heldout_scale_deg": h["heldout_scale_deg"],
                           "heldout_channels_deg": h["channels"],
                           "heldout_loss": h["heldout_loss"],
                           "fitted_scale_deg": _overall(fit.residuals),
                           "free_parameters": [L.EYE_RANGE_LABELS[k] for k in
                                               np.flatnonzero(fit.free)]}
        return _json_ready({"selected": self.selected, "rule": RULE,
                            "z": round(float(self.z), 3),
                            "heldout_trials": int(self.n_heldout), "candidates": cands})


def _json_ready(value):
    """``value`` with every non-finite number as None: a unit with too few trials has no
    held-out score, and a parameter file holds finite numbers or null, never NaN."""
    if isinstance(value, dict):
        return {k: _json_ready(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_json_ready(v) for v in value]
    if isinstance(value, (float, np.floating)):
        return float(value) if np.isfinite(value) else None
    return value


def unit_trials(units, endpoints: pd.DataFrame, by: str, has_root: bool) -> list:
    """The :class:`Trials` of each unit of ``units`` (:func:`units_of` of the checked
    endpoint table ``endpoints`` at level ``by``): its arrays without the padding, and
    each trial's block, read from the table in the units' trial order (a stable sort by
    unit, as :func:`._units.build_units` orders them)."""
    n = np.asarray(units.n_trials, dtype=int)
    blocks = _unit_blocks(endpoints, by, units.ids, n)
    starts = units.start_array
    return [Trials(units.yaw[i, :k], units.pitch[i, :k], starts[i, :k],
                   units.importance[i, :k], units.obs[i, :k], blocks[i], bool(units.fold),
                   not has_root) for i, k in enumerate(n)]


def _unit_blocks(endpoints, by, ids, n) -> list:
    """Per unit ``ids``, the ``block`` of each of its ``n`` trials ("" without a block
    column), in table order within the unit."""
    if by == "pooled":
        codes = np.zeros(len(endpoints), dtype=np.int64)
    else:
        codes = pd.Categorical(endpoints[by].astype(str).to_numpy(),
                               categories=[str(u) for u in ids]).codes.astype(np.int64)
    block = (endpoints["block"].astype(str).to_numpy() if "block" in endpoints.columns
             else np.array([""] * len(endpoints)))
    mine = np.flatnonzero(codes >= 0)
    order = mine[np.argsort(codes[mine], kind="stable")]
    return np.split(block[order], np.cumsum(n)[:-1])


# ---------------------------------------------------------------------------
# The model on a parameter vector.

def share_of(theta, xp=np):
    """:class:`gazeshare.model.ShareParams` (eye-range model) of a natural vector (12,)."""
    from gazeshare.model import ShareParams

    t = [theta[k] for k in range(_N)]
    return ShareParams(tuple(t[0:4]), tuple(t[4:6]), t[6], t[7], model="eye_range",
                       eye_start_gain=t[8], head_gain=t[9], eye_range_deg=t[10],
                       head_start_gain=t[11])


def _channels(a, fold_torso, fold_root, xp):
    """(..., 7) in :data:`gazeshare.model.CHANNELS` order; ``fold_torso``: the head is
    head-in-world (head + torso, + root when ``fold_root``). Numbers or traced values."""
    a = a._replace(head_yaw_deg=a.head_yaw_deg + fold_torso * (
        a.torso_yaw_deg + fold_root * a.root_yaw_deg),
        head_pitch_deg=a.head_pitch_deg + fold_torso * a.torso_pitch_deg)
    parts = xp.broadcast_arrays(*(getattr(a, c) for c in _CHANNELS))
    return xp.stack(parts, axis=-1)


def predict_exact(theta, trials: Trials) -> np.ndarray:
    """(N, 7) the exact eye-range model's channels (numpy)."""
    from gazeshare.model import share_angles

    a = share_angles(trials.yaw, trials.pitch, share_of(np.asarray(theta, float)),
                     importance=trials.importance, eye_start_yaw_deg=trials.starts[:, 0],
                     eye_start_pitch_deg=trials.starts[:, 1],
                     head_start_yaw_deg=trials.starts[:, 2])
    return _channels(a, float(trials.fold_torso), float(trials.fold_root), np)


# ---------------------------------------------------------------------------
# Which parameters the data can inform.

def design(trials: Trials):
    """``(free_eye_range, free_paper, fixed, reasons)``: the free parameters of each
    candidate and the values held (12,), with why each held one is held."""
    fixed = L.EYE_RANGE_PAPER_POINT.copy()
    free = np.ones(_N, bool)
    why = [""] * _N
    measured = np.isfinite(trials.obs)

    def hold(label, reason, value=None):
        k = _K[label]
        free[k] = False
        why[k] = reason
        if value is not None:
            fixed[k] = value

    pitch_meas = measured[:, _PITCH].any(axis=1) & (np.abs(trials.pitch) >= 5.0)
    if pitch_meas.sum() < 2 * MIN_SIDE:
        for lab in ("c1_deg", "c2_deg"):
            hold(lab, "no pitch shifts measured")
    if not measured[:, _EYE_X].any() and not measured[:, _EYE_Y].any():
        hold("alpha", "no eye channel")
    if trials.fold_torso:
        for lab in ("beta", "b3_deg", "head_start_gain"):
            hold(lab, "no torso channel: the head is head-in-world")
        hold("b4_deg", "no torso channel: the head is head-in-world", 180.0
             if trials.fold_root else None)
        # b3 acts on the head/torso split only: held just under b4 in the solve, it
        # leaves b2 the whole axis (a held breakpoint bounds the free ones below it); the
        # file gets the paper's b3 where the chain allows (:func:`_file_chain`)
        fixed[_K["b3_deg"]] = fixed[_K["b4_deg"]] - 1.0
    eye_start = trials.starts[:, 0]
    if np.std(eye_start) < 1.0:
        hold("eye_start_gain", "no eye start recorded (or every trial starts alike)")
    if not trials.fold_torso and np.std(trials.starts[:, 2]) < 1.0:
        hold("head_start_gain", "no head-on-torso start recorded")
    free_paper = free.copy()
    free_paper[_EXTRA] = False
    return free, free_paper, fixed, why


_HAND_STARTS = np.array([
    [10.0, 35.0, 60.0, 150.0, 10.0, 20.0, 0.95, 0.95, 0.5, 0.7, 45.0, 0.2],
    [6.0, 25.0, 50.0, 130.0, 8.0, 18.0, 0.9, 0.9, 0.2, 0.8, 60.0, 0.0],
    [15.0, 60.0, 90.0, 165.0, 12.0, 25.0, 1.0, 0.9, 0.8, 0.6, 35.0, 0.4],
])


def candidate_starts(model: str) -> np.ndarray:
    """(16, 12) starting points of a candidate (the batched solver ranks them on the
    exact model and anneals the best): the paper's candidate, the share fit's own grid at
    the paper's point; the eye-range one, three hand-picked points (a narrow, a wide and
    a late eye-only range) then that grid with its own four parameters spread over their
    human range (a fixed stratified design)."""
    from ._solver import DEFAULT_STARTS

    pts = np.tile(L.EYE_RANGE_PAPER_POINT, (len(DEFAULT_STARTS), 1))
    pts[:, :L.N_PARAMS] = DEFAULT_STARTS
    if model == "paper":
        return pts
    m = len(pts) - len(_HAND_STARTS)
    rng = np.random.default_rng(20261224)
    u = (np.argsort(rng.random((m, len(_EXTRA))), axis=0) + rng.random((m, len(_EXTRA)))) / m
    lo = np.array([p.human_range[0] for p in L.EYE_RANGE_ROWS])
    hi = np.array([p.human_range[1] for p in L.EYE_RANGE_ROWS])
    pts[len(_HAND_STARTS):, _EXTRA] = lo + u * (hi - lo)
    pts[:len(_HAND_STARTS)] = _HAND_STARTS
    return pts


def breakpoint_axes(theta, trials: Trials) -> np.ndarray:
    """(6, N) where each trial lies on the axis of each breakpoint b1 ... b4, c1, c2 of the
    eye-range model ``theta``: the amplitude plus the start's shift of that breakpoint
    (``s_e u`` for the eye-only range b1, b2 and c1, c2; ``s_h v`` for b3), so a trial is
    below a breakpoint exactly when the model puts it below (b4 also turns the root, on the
    amplitude itself)."""
    ax, ay = np.abs(trials.yaw), np.abs(trials.pitch)
    s_e, s_h = theta[_K["eye_start_gain"]], theta[_K["head_start_gain"]]
    u = s_e * trials.starts[:, 0] * np.sign(trials.yaw)
    w = s_e * trials.starts[:, 1] * np.sign(trials.pitch)
    v = s_h * trials.starts[:, 2] * np.sign(trials.yaw)
    return np.stack([ax + u, ax + u, ax + v, ax, ay + w, ay + w])


def identified(fit: CandidateFit, trials: Trials) -> np.ndarray:
    """(12,) bool: free, a finite standard error below the layout's limit, a profile
    interval closed on both sides and no wider than the limit's Wald interval, trials on
    both sides of a breakpoint (where the start moves it, :func:`breakpoint_axes`), and an
    eye motor range the eye reached."""
    limit = np.array([p.unidentified_std for p in L.EYE_RANGE_PARAMETERS])
    ok = fit.free & np.isfinite(fit.std) & (fit.std < limit)
    if fit.lo is not None:
        with np.errstate(invalid="ignore"):
            ok &= ~fit.open & ((fit.hi - fit.lo) < 2 * L.Z95 * limit)
    axes = breakpoint_axes(fit.theta, trials)
    for k in range(6):
        a, v = axes[k], fit.theta[k]
        if ok[k] and ((a < v).sum() < MIN_SIDE or (a > v).sum() < MIN_SIDE):
            ok[k] = False
    k = _K["eye_range_deg"]
    end = np.abs(trials.starts[:, 0] + np.nan_to_num(trials.obs[:, _EYE_X]))
    if ok[k] and (end >= fit.theta[k] - 2.0).sum() < MIN_SIDE:
        ok[k] = False  # the cap binds on too few trials: the data only bound it below
    return ok


# ---------------------------------------------------------------------------
# The comparison.

def _folds(trials: Trials, seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    fold = np.empty(len(trials), int)
    for b in pd.unique(trials.block):
        m = np.flatnonzero(trials.block == b)
        fold[m] = (np.arange(len(m)) + rng.integers(N_FOLDS)) % N_FOLDS
    return fold


def _huber(r):
    a = np.abs(r)
    return np.where(a <= HUBER_K, 0.5 * r * r, HUBER_K * a - 0.5 * HUBER_K ** 2)


def _scales(res) -> np.ndarray:
    """(C,) each channel's robust residual scale (1.4826 MAD of its finite entries; NaN
    where none): the model check's :func:`._goodness.robust_scales`, one row per channel."""
    from ._goodness import robust_scales

    r = np.asarray(res, dtype=float).T
    return robust_scales(r, np.isfinite(r))


def _overall(res, scales=None) -> float:
    """The root mean square of the measured channels' scales (:func:`_scales`)."""
    s = _scales(res) if scales is None else scales
    s = s[np.isfinite(res).any(axis=0)]
    return round(float(np.sqrt(np.mean(np.square(s)))), 4) if len(s) else float("nan")


CANDIDATES = ("paper", "eye_range")
MAX_CV_ROWS = 4096
"""Cross-validation refits per batched solve: a large cohort is taken in blocks of units,
so memory stays that of a fit of this many units."""


@dataclass(frozen=True)
class Designs:
    """Per unit and candidate, the free parameters, and the values held (docs: module 1)."""

    free: dict  # candidate -> (U, 12) bool
    fixed: np.ndarray  # (U, 12) natural values of the held parameters
    reasons: list  # per unit, (12,) why each held parameter is held ("" where free)
    folded: np.ndarray  # (U,) no torso: b3 is held out of b2's way (:func:`design`)


def designs(trials) -> Designs:
    """:func:`design` of every unit."""
    parts = [design(tr) for tr in trials]
    return Designs({"eye_range": np.array([p[0] for p in parts]),
                    "paper": np.array([p[1] for p in parts])},
                   np.array([p[2] for p in parts]), [p[3] for p in parts],
                   np.array([tr.fold_torso for tr in trials], dtype=bool))


def _candidate_opts():
    """The candidates' solver options: the share fit's annealed robust solve (Huber at
    :data:`HUBER_K` sigma, the noise re-estimated after every stage, channel offsets),
    over :data:`TEMPERATURES_DEG`."""
    from ._solver import SolverOptions

    return SolverOptions(temperatures_deg=TEMPERATURES_DEG, loss="huber", loss_scale=HUBER_K)


def _offset_residuals(units, theta, keep):
    """Exact-model residuals (R, N, 7) of ``theta`` (R, 12), NaN where not measured, each
    channel's offset the mean residual over the trials ``keep`` (R, N) (the offset the
    solver projects out, estimated where the row was fitted)."""
    from ._exact import exact_channels

    pred = exact_channels(theta, units.yaw, units.pitch, units.importance, units.fold,
                          units.start_array)
    resid = pred - units.obs
    fit = np.isfinite(resid) & keep[..., None]
    n = fit.sum(axis=1)
    offset = -np.where(fit, resid, 0.0).sum(axis=1) / np.maximum(n, 1)
    return resid + np.where(n > 0, offset, 0.0)[:, None, :]


def fit_candidates(units, des: Designs) -> dict:
    """Both candidates of every unit in one batched solve (the share fit's solver on the
    eye-range model's twelve parameters; the paper's candidate holds the four at the
    paper's point). Returns ``{candidate: [CandidateFit, ...]}``."""
    from ._batch_solver import BatchSolver, covariance

    u, opts = len(units.ids), _candidate_opts()
    rows = np.concatenate([np.arange(u)] * len(CANDIDATES))
    starts = np.concatenate([np.broadcast_to(candidate_starts(m), (u, 16, _N))
                             for m in CANDIDATES])
    free = np.concatenate([des.free[m] for m in CANDIDATES])
    fixed = np.concatenate([des.fixed] * len(CANDIDATES))
    solver = BatchSolver(units.subset(rows), opts, starts)
    zeros = np.zeros(free.shape)
    out = solver.solve(free, fixed, np.full((len(rows), 7), 1.0 / _SIGMA_INIT), zeros, zeros)
    valid = solver.units.valid
    std = covariance(out, free, valid.sum(axis=(1, 2)), valid.any(axis=1).sum(axis=1))
    resid = _offset_residuals(solver.units, out["theta"], np.ones(valid.shape[:2], bool))
    theta = _file_chain(out["theta"], np.concatenate([des.folded] * len(CANDIDATES)))
    fits = [CandidateFit(theta[r], free[r], out["sigma"][r], std[r],
                         resid[r, :int(solver.units.n_trials[r])], float(out["loss"][r]),
                         float(out["psi2"][r]), float(out["dpsi_mean"][r]), out["jtj"][r])
            for r in range(len(rows))]
    return {m: fits[j * u:(j + 1) * u] for j, m in enumerate(CANDIDATES)}


def with_profiles(units, des: Designs, fits, which) -> list:
    """The eye-range fits ``fits`` (one per unit) with profile-likelihood intervals for the
    units ``which`` (positions), as the share fit computes its own (:mod:`._uncertainty`):
    each free parameter fixed on a grid around the estimate, the others refitted (one
    batched solve, :func:`._profile.profile_intervals`), each side widened by the sandwich
    where a channel's noise is known only from the unit's own residuals, with the t quantile
    of those noise estimates' degrees of freedom. The model is far from quadratic where its
    parameters trade off (alpha, the head gain and b1 when few shifts fall below the
    eye-only range), and Wald intervals there undercover."""
    from ._batch_solver import BatchSolver
    from ._profile import profile_intervals, sandwich_ratio
    from ._uncertainty import critical_value

    which = np.asarray(which, dtype=int)
    out = list(fits)
    if not len(which):
        return out
    sub, opts = units.subset(which), _candidate_opts()
    pick = [fits[i] for i in which]
    theta = np.array([f.theta for f in pick])
    free = np.array([f.free for f in pick])
    inv_sigma = 1.0 / np.array([f.sigma for f in pick])
    solved = {"theta": theta, "loss": np.array([f.cost for f in pick]),
              "psi2": np.array([f.psi2 for f in pick]),
              "dpsi_mean": np.array([f.dpsi_mean for f in pick]),
              "jtj": np.array([f.jtj for f in pick])}
    zeros = np.zeros(free.shape)
    inflate, var_dof = sandwich_ratio(sub, theta, free, inv_sigma, zeros, opts)
    inflate = np.where(np.isfinite(inflate), np.maximum(inflate, 1.0), 1.0)
    valid = sub.valid
    starts = np.broadcast_to(candidate_starts("eye_range"), (len(which), 16, _N))
    prof = profile_intervals(BatchSolver(sub, opts, starts), theta,
                             np.array([f.std for f in pick]), free, free, des.fixed[which],
                             inv_sigma, zeros, zeros, solved, valid.sum(axis=(1, 2)),
                             valid.any(axis=1).sum(axis=1), critical_value(var_dof))
    lo = theta - np.sqrt(inflate) * (theta - prof.lo)
    hi = theta + np.sqrt(inflate) * (prof.hi - theta)
    for j, i in enumerate(which):
        out[i] = dataclasses.replace(fits[i], lo=lo[j], hi=hi[j],
                                     open=prof.lo_open[j] | prof.hi_open[j])
    return out


def _file_chain(theta, folded) -> np.ndarray:
    """``theta`` (R, 12) with the b3 of the ``folded`` rows, held only to make room for b2 (no
    torso: it has no effect), at the paper's value, or one degree above b2 where b2 lies
    beyond it."""
    b2, b3, b4 = _K["b2_deg"], _K["b3_deg"], _K["b4_deg"]
    out = np.array(theta, dtype=float, copy=True)
    room = np.asarray(folded, dtype=bool)
    out[room, b3] = np.minimum(np.maximum(L.PAPER_THETA[b3], out[room, b2] + 1.0),
                               out[room, b4] - 1.0)
    return out


def _fold_array(trials, n) -> np.ndarray:
    """(U, N) each trial's fold (:func:`_folds`, seeded by the unit's position), -1 on
    padding."""
    out = np.full((len(trials), n), -1)
    for i, tr in enumerate(trials):
        out[i, :len(tr)] = _folds(tr, seed=i)
    return out


def heldout_residuals(units, trials, des: Designs, fits: dict) -> dict:
    """``{candidate: (U, N, 7)}`` each trial's residual when its fold was held out: both
    candidates refitted on each training part with the noise weights fixed at the
    eye-range fit's. A training part is most of the unit's trials, so its optimum lies a
    fraction of a standard error from the candidate's full fit: each refit is a few
    Levenberg-Marquardt steps on the exact model from there
    (:meth:`._batch_solver.BatchSolver.warm_refit`, the profile's refits), every refit of
    every unit batched."""
    from ._batch_solver import BatchSolver

    u, n = len(trials), units.yaw.shape[1]
    folds = _fold_array(trials, n)
    held = {m: np.full(units.obs.shape, np.nan) for m in CANDIDATES}
    sigma = np.array([f.sigma for f in fits["eye_range"]])
    cells = [(i, k, m) for i in range(u) for k in range(N_FOLDS) for m in CANDIDATES
             if (folds[i] == k).any() and ((folds[i] >= 0) & (folds[i] != k)).sum() >= 8]
    for lo in range(0, len(cells), MAX_CV_ROWS):
        block = cells[lo:lo + MAX_CV_ROWS]
        rows = np.array([c[0] for c in block], dtype=int)
        fold = np.array([c[1] for c in block])[:, None]
        keep = (folds[rows] >= 0) & (folds[rows] != fold)
        free = np.array([des.free[m][i] for i, _, m in block])
        start = np.array([fits[m][i].theta for i, _, m in block])
        zeros = np.zeros(free.shape)
        solver = BatchSolver.of(units.subset(rows).masked(keep), _candidate_opts(),
                                candidate_starts("eye_range"))
        out = solver.warm_refit(free, des.fixed[rows], 1.0 / sigma[rows], zeros, zeros, start)
        resid = _offset_residuals(units.subset(rows), out["theta"], keep)
        for r, (i, k, m) in enumerate(block):
            test = folds[i] == k
            held[m][i, test] = resid[r, test]
    return held


def _heldout_z(held, fits, i, n_tr):
    """Unit ``i``'s held-out Huber losses of both candidates on the trials both predict,
    and the z of their paired per-trial differences (positive: eye-range better)."""
    held = {m: held[m][i, :n_tr] for m in CANDIDATES}
    sigma = fits["eye_range"][i].sigma
    ok = np.isfinite(held["paper"]).any(axis=1) & np.isfinite(held["eye_range"]).any(axis=1)
    loss = {m: np.nansum(_huber(r / sigma), axis=1)[ok] for m, r in held.items()}
    d = loss["paper"] - loss["eye_range"]
    n = int(ok.sum())
    z = float(np.mean(d) / (np.std(d, ddof=1) / np.sqrt(n))) if n > 2 and np.std(d) > 0 \
        else 0.0
    return held, ok, loss, z


def _selection(trials: Trials, fits, scored, fixed_why, i, force=False) -> Selection:
    """Unit ``i``'s choice from its held-out scores ``scored`` (:func:`_heldout_z`: the
    module doc's rule 3); ``force``: the eye-range model whatever they say (the comparison
    still recorded)."""
    held, ok, loss, z = scored
    summary = {}
    for m, r in held.items():
        scales = _scales(r[ok])
        chans = {_CHANNELS[c].replace("_deg", ""): round(float(scales[c]), 4)
                 for c in range(7) if np.isfinite(r[ok, c]).sum()}
        summary[m] = {"heldout_scale_deg": _overall(r[ok], scales), "channels": chans,
                      "heldout_loss": round(float(np.sum(loss[m])), 3)}
    ext = fits["eye_range"][i]
    return Selection("eye_range" if force or z > SELECT_Z else "paper", fits["paper"][i], ext,
                     summary, z, int(ok.sum()), identified(ext, trials), fixed_why)


def select_all(table: pd.DataFrame, by: str, ids, fold_torso: bool, has_root: bool,
               force: bool = False, units=None) -> tuple:
    """Fit both candidates to every unit of a checked endpoint table (level ``by``, units
    ``ids``) and choose between them on held-out trials (the module doc); the units whose
    file will hold the eye-range model (all with ``force``) get its profile-likelihood
    intervals. ``units``: the table's :class:`._units.UnitData` in ``ids`` order where the
    caller has it (a share fit's; default :func:`units_of`). Returns ``(units, trials,
    selections)``: the units, the :class:`Trials` and the :class:`Selection` of each unit."""
    units = units_of(table, by, ids, fold_torso) if units is None else units
    trials = unit_trials(units, table, by, has_root)
    des = designs(trials)
    fits = fit_candidates(units, des)
    held = heldout_residuals(units, trials, des, fits)
    scored = [_heldout_z(held, fits, i, len(tr)) for i, tr in enumerate(trials)]
    chosen = [i for i, sc in enumerate(scored) if force or sc[3] > SELECT_Z]
    fits = dict(fits, eye_range=with_profiles(units, des, fits["eye_range"], chosen))
    sels = [_selection(tr, fits, scored[i], des.reasons[i], i, force)
            for i, tr in enumerate(trials)]
    return units, trials, sels


def units_of(table: pd.DataFrame, by: str, ids, fold_torso: bool):
    """The :class:`._units.UnitData` of a checked endpoint table's units ``ids``, in that
    order (the order of :func:`unit_trials`)."""
    from ._units import build_units

    units = build_units(table, by, fold=fold_torso)
    position = {u: k for k, u in enumerate(units.ids)}
    return units.subset([position[str(x)] for x in ids])


# ---------------------------------------------------------------------------
# On a calibration: every unit, and what its parameter file says.

SHARE_MODEL_CHOICES = ("auto", "paper", "eye_range")


def select_units(inp, *, share_model: str = "auto") -> tuple:
    """Fit both candidates to every unit of ``inp`` (the
    :class:`gazeshare.fitting._share_fit.ShareInput` the share fit reads; it needs nothing
    of that fit, so the two can run at the same time) and choose: ``(selection,
    goodness)``, per unit a :class:`Selection` and the verdict on its eye-range fit (the
    :class:`Calibration` record keeps them); ``(None, ())`` when not compared.
    ``share_model="eye_range"`` writes the eye-range model whatever the data say (the
    comparison is still recorded); ``"paper"`` skips the comparison."""
    if share_model not in SHARE_MODEL_CHOICES:
        raise ValueError(f"share_model must be one of {SHARE_MODEL_CHOICES}, got "
                         f"{share_model!r}")
    if share_model == "paper" or inp.table is None:
        return None, ()
    from ._exact import exact_channels
    from ._goodness import judge

    info = inp.info
    units = inp.units
    _, _, sels = select_all(inp.table, inp.by, list(units.ids), bool(units.fold),
                            bool(info.has_root) if info is not None else False,
                            force=share_model == "eye_range", units=units)
    # every unit at once on the share fit's units; without a root column the design holds
    # b4 at 180 deg (no root turn), so the head-in-world needs no root folded in (as in the
    # candidates' fit)
    theta = np.array([sel.eye_range.theta for sel in sels])
    pred = exact_channels(theta, units.yaw, units.pitch, units.importance, units.fold,
                          units.start_array)
    trial = np.arange(units.yaw.shape[1])[None, :] < np.asarray(units.n_trials)[:, None]
    pred = np.where(trial[..., None], pred, 0.0)
    return tuple(sels), tuple(judge(list(units.ids), units, pred, np.zeros(units.obs.shape[::2]),
                                    None, units.starts, model="the eye-range model"))


def selected(result, i) -> Selection | None:
    """Unit ``i``'s selection when the eye-range model was chosen for it, else None."""
    sels = getattr(result, "selection", None)
    if not sels or sels[i].selected != "eye_range":
        return None
    return sels[i]


def reported(theta) -> np.ndarray:
    """``theta`` (12,) inside each parameter's reported range (the weights in [0, 1])."""
    lo = np.array([p.domain.report_range[0] for p in L.EYE_RANGE_PARAMETERS])
    hi = np.array([p.domain.report_range[1] for p in L.EYE_RANGE_PARAMETERS])
    return np.clip(np.asarray(theta, float), lo, hi)


def beyond_reported(fit: CandidateFit) -> dict:
    """``{k: (fitted, written)}``: the free parameters of an eye-range fit estimated
    outside their reported range (a weight above 1: the fit's coordinate runs past it so
    the estimate and its interval are not cut at the bound), and the value the parameter
    file holds instead. The file's provenance and the report both name them."""
    theta = np.asarray(fit.theta, float)
    written = reported(theta)
    return {int(k): (float(theta[k]), float(written[k]))
            for k in np.flatnonzero(fit.free & (written != theta))}


def eye_range_share(sel: Selection):
    """The chosen eye-range parameters as plain floats (:class:`ShareParams`), the weights
    clipped to [0, 1]."""
    return share_of([float(x) for x in reported(sel.eye_range.theta)])


def interval(fit: CandidateFit, k: int) -> tuple:
    """The 95% interval of parameter ``k`` of an eye-range fit: its profile-likelihood
    interval, inside the parameter's reported range."""
    a, b = L.EYE_RANGE_PARAMETERS[k].domain.report_range
    return float(np.clip(fit.lo[k], a, b)), float(np.clip(fit.hi[k], a, b))


def eye_range_interval(sel: Selection, k: int) -> tuple:
    """The 95% interval of parameter ``k`` of an identified eye-range fit (:func:`interval`):
    what the file and the report both give."""
    return interval(sel.eye_range, k)


def eye_range_uncertainty(sel: Selection) -> dict:
    """The ``uncertainty`` entries of an eye-range parameter file: Gauss-Newton standard
    errors, profile-likelihood 95% intervals inside the reported ranges, identified flags
    (a parameter the data cannot identify has no interval)."""
    fit, ident = sel.eye_range, sel.identified
    out = {}
    for path in dict.fromkeys(p.path for p in L.EYE_RANGE_PARAMETERS):
        ks = [k for k, p in enumerate(L.EYE_RANGE_PARAMETERS) if p.path == path]
        std, lo, hi = [], [], []
        for k in ks:
            if ident[k]:
                std.append(float(fit.std[k]))
                low, high = eye_range_interval(sel, k)
                lo.append(low)
                hi.append(high)
            else:
                std.append(None)
                lo.append(None)
                hi.append(None)
        flags = [bool(ident[k]) for k in ks]
        if len(ks) == 1:
            out[path] = {"std": std[0], "ci95_low": lo[0], "ci95_high": hi[0],
                         "identified": flags[0]}
        else:
            out[path] = {"std": std, "ci95_low": lo, "ci95_high": hi, "identified": flags}
    return out


def eye_range_extra(sel: Selection) -> dict:
    """What an eye-range parameter file's provenance says of its own fit."""
    fit = sel.eye_range
    return {"share_fit": "eye-range model, the share fit's batched robust Levenberg-Marquardt "
                         f"(Huber {HUBER_K:g} sigma, channel offsets) on the smooth model "
                         "annealed over " + ", ".join(f"{t:g}" for t in TEMPERATURES_DEG)
                         + " deg, polished on the exact model; profile-likelihood intervals",
            "held_at_paper_point": {L.EYE_RANGE_LABELS[k]: sel.reasons[k]
                                    for k in range(_N) if not fit.free[k]},
            "not_identified": {L.EYE_RANGE_LABELS[k]: sel.reasons[k] or (
                "standard error above its limit, too few trials beside it, or (eye range) "
                "the eye reaches it on too few trials") for k in range(_N)
                if not sel.identified[k]},
            "beyond_reported_range": {
                L.EYE_RANGE_LABELS[k]: {"fitted": a, "written": b,
                                        "range": list(L.EYE_RANGE_PARAMETERS[k].domain.
                                                      report_range)}
                for k, (a, b) in beyond_reported(fit).items()},
            "noise_sigma_deg": {c.replace("_deg", ""): float(s)
                                for c, s in zip(_CHANNELS, fit.sigma)
                                if np.isfinite(fit.residuals[:, _CHANNELS.index(c)]).any()}}


def goodness(result, i):
    """Unit ``i``'s ``provenance.goodness_of_fit``: of the selected model."""
    if selected(result, i) is not None:
        return result.eye_range_goodness[i]
    return result.goodness[i] if result.goodness else None
