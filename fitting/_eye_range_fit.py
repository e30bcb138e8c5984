"""The data choose the share model: each unit fitted with the eye-range model and with the
paper's (eq. 3-8, the eye-range model held at its paper point), compared on held-out trials.

1. *Free parameters by design*: the twelve of :data:`gazeshare.fitting._layout.
   EYE_RANGE_PARAMETERS`, less what the data cannot inform: the pitch breakpoints without
   pitch shifts, beta, b3, b4 and the head-start gain without a torso (the head is then
   head-in-world; b4 is held at 180 deg, no root turn, when no root is measured, so the
   head-in-world carries the whole shift), the eye-start gain without recorded eye
   starts, the head-start gain without recorded head starts. The paper's candidate also
   holds the eye-range parameters at the paper's point.
2. *One fit* (:func:`fit_candidate`): scipy's bounded trust-region least squares
   (``least_squares``, Huber loss at 2.5 sigma) on the smooth JAX model (Jacobian by
   ``jax.jacfwd``), annealed over :data:`TEMPERATURES_DEG`, the noise sigma of each
   channel re-estimated (1.4826 MAD) after every stage; the residuals it reports are the
   exact numpy model's. Gauss-Newton covariance of the whitened residuals for the
   intervals.
3. *Held-out comparison* (:func:`select_model`): :data:`N_FOLDS`-fold cross-validation,
   folds interleaved within each block; both candidates refitted on each training part
   (warm-started, sigmas fixed at the eye-range fit's) and scored on the held-out trials
   by the Huber loss of their whitened residuals. The eye-range model is selected when
   its held-out loss is lower by more than :data:`SELECT_Z` standard errors of the paired
   per-trial differences (one-sided 5%): on data from the paper's model it is selected
   in at most about 5% of units (measured in ``benchmarks/bench_eye_range.py``).

Numpy, scipy and JAX; the model is :mod:`gazeshare.model`'s (one function, exact and
smooth).
"""

from __future__ import annotations

import functools
from dataclasses import dataclass, field

import numpy as np
import pandas as pd

from . import _layout as L
from ._starts import START_COLUMNS

N_FOLDS = 5
SELECT_Z = 1.6448536269514722
"""One-sided 95% point of the standard normal: the selection rule's threshold."""
HUBER_K = 2.5
TEMPERATURES_DEG = (1.0, 0.25, 0.05)
MIN_SIDE = 3  # trials on each side of a breakpoint for it to count as identified
_SIGMA_INIT = 2.0
_SIGMA_FLOOR = 0.05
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
    Gauss-Newton standard errors (NaN where held) and the exact model's residuals."""

    theta: np.ndarray
    free: np.ndarray
    sigma: np.ndarray  # (7,)
    std: np.ndarray
    residuals: np.ndarray  # (N, 7), NaN where not measured
    cost: float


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


def unit_trials(endpoints: pd.DataFrame, by: str, ids, fold_torso: bool,
                has_root: bool) -> list:
    """The :class:`Trials` of each unit of a checked endpoint table (level ``by``)."""
    df = endpoints
    col = (np.array(["pooled"] * len(df)) if by == "pooled"
           else df[by].astype(str).to_numpy())
    starts = np.nan_to_num(np.stack([
        pd.to_numeric(df[c], errors="coerce").to_numpy(dtype=float) if c in df.columns
        else np.zeros(len(df)) for c in START_COLUMNS], axis=-1))
    block = (df["block"].astype(str).to_numpy() if "block" in df.columns
             else np.array([""] * len(df)))
    obs = df[list(_CHANNELS)].to_numpy(dtype=float)
    out = []
    for u in ids:
        m = col == str(u)
        out.append(Trials(df["target_yaw_deg"].to_numpy(float)[m],
                          df["target_pitch_deg"].to_numpy(float)[m], starts[m],
                          df["importance_scale"].to_numpy(float)[m], obs[m], block[m],
                          bool(fold_torso), not has_root))
    return out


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


# Coordinates of the solver: b1, b2 - b1, then b3, b4 and c2 as fractions of the room
# above the breakpoint below them, so any box-bounded point is an ordered chain.
# The weights (alpha, beta, head_gain) are fitted a little beyond [0, 1] and clipped when
# written, as the paper's fit does: a weight near 1 is then an interior point, with an
# estimate that is not piled on the bound and an honest standard error.
_Z_LOW = np.array([0.5, 1.0, 0.0, 0.0, 0.5, 0.0, *L.WEIGHT.fit_range[:1] * 2]
                  + [p.domain.fit_range[0] for p in L.EYE_RANGE_ROWS])
_Z_HIGH = np.array([60.0, 110.0, 1.0, 1.0, 45.0, 1.0, *L.WEIGHT.fit_range[1:] * 2]
                   + [p.domain.fit_range[1] for p in L.EYE_RANGE_ROWS])


def theta_from_z(z, free, fixed, xp=np):
    """Natural parameters (12,) from solver coordinates ``z`` (12,): a held parameter is
    its ``fixed`` value, except a held b3/b4 is kept one degree above the breakpoint below
    it (it has no effect then, and the file needs an ordered chain)."""
    w = xp.where
    b1 = w(free[0], z[0], fixed[0])
    b2 = w(free[1], b1 + z[1], xp.maximum(fixed[1], b1 + 1.0))
    b3 = w(free[2], b2 + 1.0 + (178.0 - b2) * z[2], xp.maximum(fixed[2], b2 + 1.0))
    b4 = w(free[3], b3 + 1.0 + (179.0 - b3) * z[3], xp.maximum(fixed[3], b3 + 1.0))
    c1 = w(free[4], z[4], fixed[4])
    c2 = w(free[5], c1 + 1.0 + (89.0 - c1) * z[5], xp.maximum(fixed[5], c1 + 1.0))
    rest = [w(free[k], z[k], fixed[k]) for k in range(6, _N)]
    return xp.stack([b1, b2, b3, b4, c1, c2, *rest])


def z_from_theta(theta) -> np.ndarray:
    t = np.asarray(theta, float)
    z = t.copy()
    z[1] = t[1] - t[0]
    z[2] = (t[2] - t[1] - 1.0) / max(178.0 - t[1], 1e-6)
    z[3] = (t[3] - t[2] - 1.0) / max(179.0 - t[2], 1e-6)
    z[5] = (t[5] - t[4] - 1.0) / max(89.0 - t[4], 1e-6)
    return np.clip(z, _Z_LOW, _Z_HIGH)


_BUCKETS = (64, 128, 256, 512, 1024, 2048, 4096)


def _bucket(n):
    for b in _BUCKETS:
        if n <= b:
            return b
    return int(np.ceil(n / 4096) * 4096)


@functools.lru_cache(maxsize=None)
def _compiled():
    """The jitted whitened residuals and their Jacobian (one compile per padded size)."""
    import jax
    import jax.numpy as jnp

    from gazeshare.model import smooth_share_angles

    def resid(z, free, fixed, data, inv_sigma, t):
        yaw, pitch, starts, imp, obs, wt, fold_torso, fold_root = data
        theta = theta_from_z(z, free, fixed, jnp)
        a = smooth_share_angles(yaw, pitch, share_of(theta), importance=imp,
                                temperature_deg=t, eye_start_yaw_deg=starts[:, 0],
                                eye_start_pitch_deg=starts[:, 1],
                                head_start_yaw_deg=starts[:, 2])
        pred = _channels(a, fold_torso, fold_root, jnp)
        return ((pred - obs) * wt * inv_sigma).reshape(-1)

    def natural(theta, data, inv_sigma, t):
        return _natural_resid(theta, data, inv_sigma, t, resid)

    return jax.jit(resid), jax.jit(jax.jacfwd(resid)), jax.jit(jax.jacfwd(natural))


def _natural_resid(theta, data, inv_sigma, t, resid):
    """Residuals as a function of the natural parameters (for the covariance): every
    parameter enters as itself (``free`` all false, ``fixed`` = theta)."""
    import jax.numpy as jnp

    return resid(jnp.zeros(_N), jnp.zeros(_N, bool), theta, data, inv_sigma, t)


def _data(trials: Trials, n: int):
    m = len(trials)
    pad = n - m

    def p(x, value=0.0):
        x = np.asarray(x, float)
        return np.concatenate([x, np.full((pad,) + x.shape[1:], value)])

    obs = p(trials.obs, np.nan)
    wt = np.isfinite(obs).astype(float)
    return (p(trials.yaw), p(trials.pitch), p(trials.starts), p(trials.importance, 1.0),
            np.nan_to_num(obs), wt, float(trials.fold_torso), float(trials.fold_root))


def _robust_sigma(resid, old):
    out = old.copy()
    for c in range(resid.shape[1]):
        r = resid[:, c]
        r = r[np.isfinite(r)]
        if len(r) >= 10:
            out[c] = max(1.4826 * np.median(np.abs(r - np.median(r))), _SIGMA_FLOOR)
    return out


def _float64():
    """A context in which JAX computes in float64 (scipy's solver reads its residuals and
    Jacobian to its own tolerances; float32 would stop it early), without changing the
    process's default (the batched solver's programs are float32 unless x64 is on)."""
    import jax

    if hasattr(jax, "enable_x64"):
        return jax.enable_x64(True)
    from jax.experimental import enable_x64  # older JAX

    return enable_x64()


def fit_candidate(trials: Trials, free, fixed, starts, **kw) -> CandidateFit:
    """Fit the free parameters (``free`` (12,) bool) from the best of ``starts`` (K, 12)
    natural points; the others are held at ``fixed``. ``sigma`` (7,) fixed noise (None:
    estimated after every stage); ``temperatures``, ``max_nfev`` (per stage), ``pad`` (the
    least padded size: fold fits share their unit's compile)."""
    with _float64():
        return _fit_candidate(trials, free, fixed, starts, **kw)


def _fit_candidate(trials: Trials, free, fixed, starts, *, sigma=None,
                   temperatures=TEMPERATURES_DEG, max_nfev=80, pad=0) -> CandidateFit:
    from scipy.optimize import least_squares

    resid, jac, jac_nat = _compiled()
    free = np.asarray(free, bool)
    fixed = np.asarray(fixed, float)
    n = _bucket(max(len(trials), pad))
    data = _data(trials, n)
    est = sigma is None
    sig = np.full(7, _SIGMA_INIT) if est else np.asarray(sigma, float)
    idx = np.flatnonzero(free)

    def solve(z0, t, nfev):
        full = np.array(z0, float)

        def f(x):
            full[idx] = x
            return np.asarray(resid(full, free, fixed, data, 1.0 / sig, t), dtype=float)

        def j(x):
            full[idx] = x
            return np.asarray(jac(full, free, fixed, data, 1.0 / sig, t), dtype=float)[:, idx]

        if not len(idx):
            return full, 0.0
        r = least_squares(f, full[idx], jac=j, bounds=(_Z_LOW[idx], _Z_HIGH[idx]),
                          method="trf", loss="huber", f_scale=HUBER_K, max_nfev=nfev,
                          x_scale="jac")
        full[idx] = r.x
        return full, float(r.cost)

    zs = [z_from_theta(np.where(free, s, fixed)) for s in np.atleast_2d(starts)]
    if len(zs) > 1:  # the best start after a short solve at the hottest temperature
        tried = [solve(z, temperatures[0], 15) for z in zs]
        z = min(tried, key=lambda zc: zc[1])[0]
    else:
        z = zs[0]
    cost = np.nan
    for t in temperatures:
        z, cost = solve(z, t, max_nfev)
        if est:
            theta = np.asarray(theta_from_z(z, free, fixed))
            sig = _robust_sigma(predict_exact(theta, trials) - trials.obs, sig)
    theta = np.asarray(theta_from_z(z, free, fixed))
    res = predict_exact(theta, trials) - trials.obs
    std = _std(theta, free, data, sig, temperatures[-1], jac_nat, res / sig)
    return CandidateFit(theta, free, sig, std, res, cost)


def _std(theta, free, data, sig, t, jac_nat, whitened):
    """Gauss-Newton standard errors of the free parameters (Huber's M-estimator scale:
    sum psi^2 / (n - p) over the mean psi' squared)."""
    j = np.asarray(jac_nat(theta, data, 1.0 / sig, t))[:, free]
    r = whitened[np.isfinite(whitened)]
    std = np.full(_N, np.nan)
    p = int(free.sum())
    if not p or len(r) <= p:
        return std
    psi = np.clip(r, -HUBER_K, HUBER_K)
    dpsi = np.mean(np.abs(r) <= HUBER_K)
    scale = np.sum(psi ** 2) / (len(r) - p) / max(dpsi, 1e-3) ** 2
    # a direction the data do not constrain (an eigenvalue of J'J near 0, e.g. a breakpoint
    # with no trial near it, a weight on its bound) has no finite variance: a parameter
    # that loads on it gets an infinite standard error (not identified), rather than the
    # garbage an inverse of a near-singular matrix gives every parameter
    h = j.T @ j
    w, v = np.linalg.eigh(h)
    flat = w <= 1e-8 * max(float(w.max()), 1e-300)
    var = (v[:, ~flat] ** 2) @ (1.0 / w[~flat]) * scale
    var[(v[:, flat] ** 2).sum(axis=1) > 1e-6] = np.inf
    std[free] = np.sqrt(var)
    return std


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
    eye_start = trials.starts[:, 0]
    if np.std(eye_start) < 1.0:
        hold("eye_start_gain", "no eye start recorded (or every trial starts alike)")
    if not trials.fold_torso and np.std(trials.starts[:, 2]) < 1.0:
        hold("head_start_gain", "no head-on-torso start recorded")
    free_paper = free.copy()
    free_paper[_EXTRA] = False
    return free, free_paper, fixed, why


_EYE_RANGE_STARTS = np.array([
    [10.0, 35.0, 60.0, 150.0, 10.0, 20.0, 0.95, 0.95, 0.5, 0.7, 45.0, 0.2],
    [6.0, 25.0, 50.0, 130.0, 8.0, 18.0, 0.9, 0.9, 0.2, 0.8, 60.0, 0.0],
    [15.0, 60.0, 90.0, 165.0, 12.0, 25.0, 1.0, 0.9, 0.8, 0.6, 35.0, 0.4],
])


def _paper_starts():
    from ._solver import DEFAULT_STARTS

    pts = np.tile(L.EYE_RANGE_PAPER_POINT, (len(DEFAULT_STARTS[:6]), 1))
    pts[:, :8] = DEFAULT_STARTS[:6]
    return pts


def identified(fit: CandidateFit, trials: Trials) -> np.ndarray:
    """(12,) bool: free, a finite standard error below the layout's limit, trials on both
    sides of a breakpoint, and an eye motor range the eye reached."""
    limit = np.array([p.unidentified_std for p in L.EYE_RANGE_PARAMETERS])
    ok = fit.free & np.isfinite(fit.std) & (fit.std < limit)
    ax, ay = np.abs(trials.yaw), np.abs(trials.pitch)
    for k in range(6):
        a = ax if k < 4 else ay
        v = fit.theta[k]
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


def _scale(r):
    r = r[np.isfinite(r)]
    return float(1.4826 * np.median(np.abs(r - np.median(r)))) if len(r) else float("nan")


def _overall(res) -> float:
    s = [_scale(res[:, c]) for c in range(res.shape[1]) if np.isfinite(res[:, c]).sum()]
    return round(float(np.sqrt(np.mean(np.square(s)))), 4) if s else float("nan")


def select_model(trials: Trials, seed: int = 0) -> Selection:
    """Fit both candidates to the unit's trials and choose between them on held-out
    trials (see the module doc)."""
    free_e, free_p, fixed, why = design(trials)
    ext = fit_candidate(trials, free_e, fixed, _EYE_RANGE_STARTS)
    pap = fit_candidate(trials, free_p, fixed, _paper_starts())
    sigma = ext.sigma
    fold = _folds(trials, seed)
    held = {"paper": np.full(trials.obs.shape, np.nan),
            "eye_range": np.full(trials.obs.shape, np.nan)}
    for k in range(N_FOLDS):
        train, test = fold != k, fold == k
        if not test.any() or train.sum() < 8:
            continue
        tr, te = trials.take(train), trials.take(test)
        for name, full, free in (("paper", pap, free_p), ("eye_range", ext, free_e)):
            f = fit_candidate(tr, free, fixed, full.theta[None], sigma=sigma,
                              temperatures=TEMPERATURES_DEG[-1:], max_nfev=25,
                              pad=len(trials))
            held[name][test] = predict_exact(f.theta, te) - te.obs
    ok = np.isfinite(held["paper"]).any(axis=1) & np.isfinite(held["eye_range"]).any(axis=1)
    loss = {name: np.nansum(_huber(r / sigma), axis=1)[ok] for name, r in held.items()}
    d = loss["paper"] - loss["eye_range"]
    n = int(ok.sum())
    z = float(np.mean(d) / (np.std(d, ddof=1) / np.sqrt(n))) if n > 2 and np.std(d) > 0 \
        else 0.0
    summary = {}
    for name, r in held.items():
        chans = {_CHANNELS[c].replace("_deg", ""): round(_scale(r[ok, c]), 4)
                 for c in range(7) if np.isfinite(r[ok, c]).sum()}
        summary[name] = {"heldout_scale_deg": _overall(r[ok]), "channels": chans,
                         "heldout_loss": round(float(np.sum(loss[name])), 3)}
    selected = "eye_range" if z > SELECT_Z else "paper"
    return Selection(selected, pap, ext, summary, z, n, identified(ext, trials), why)


# ---------------------------------------------------------------------------
# On a calibration: every unit, and what its parameter file says.

SHARE_MODEL_CHOICES = ("auto", "paper", "eye_range")


def select_units(result, *, share_model: str = "auto") -> tuple:
    """Fit both candidates to every unit of ``result`` (a :class:`FitResult` of the
    paper's model) and choose: ``(selection, goodness)``, per unit a :class:`Selection`
    and the verdict on its eye-range fit (the :class:`Calibration` record keeps them);
    ``(None, ())`` when not compared. ``share_model="eye_range"`` writes the eye-range
    model whatever the data say (the comparison is still recorded); ``"paper"`` skips the
    comparison."""
    if share_model not in SHARE_MODEL_CHOICES:
        raise ValueError(f"share_model must be one of {SHARE_MODEL_CHOICES}, got "
                         f"{share_model!r}")
    if share_model == "paper" or result.endpoints is None:
        return None, ()
    from ._goodness import judge
    from ._starts import has_start_columns, unit_starts

    info = result.info
    trials = unit_trials(result.endpoints, result.level, result.ids, result.fold_torso,
                         bool(info.has_root) if info is not None else False)
    sels = []
    for i, tr in enumerate(trials):
        sel = select_model(tr, seed=i)
        if share_model == "eye_range":
            sel.selected = "eye_range"
        sels.append(sel)
    units = result.units
    pred = np.zeros(units.obs.shape)
    for i, (tr, sel) in enumerate(zip(trials, sels)):
        pred[i, :len(tr)] = predict_exact(sel.eye_range.theta, tr)
    starts = (unit_starts(result.endpoints, result.level, result.ids, units.yaw.shape[1])
              if has_start_columns(result.endpoints) else None)
    return tuple(sels), tuple(judge(result.ids, units, pred, np.zeros(units.obs.shape[::2]),
                                    None, starts, model="the eye-range model"))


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


def eye_range_share(sel: Selection):
    """The chosen eye-range parameters as plain floats (:class:`ShareParams`), the weights
    clipped to [0, 1]."""
    return share_of([float(x) for x in reported(sel.eye_range.theta)])


def eye_range_interval(sel: Selection, k: int) -> tuple:
    """The 95% interval of parameter ``k`` of an identified eye-range fit, ``theta +- 1.96
    std`` inside the parameter's reported range: what the file and the report both give."""
    a, b = L.EYE_RANGE_PARAMETERS[k].domain.report_range
    theta, h = float(sel.eye_range.theta[k]), L.Z95 * float(sel.eye_range.std[k])
    return float(np.clip(theta - h, a, b)), float(np.clip(theta + h, a, b))


def eye_range_uncertainty(sel: Selection) -> dict:
    """The ``uncertainty`` entries of an eye-range parameter file: Gauss-Newton standard
    errors, 95% intervals ``theta +- 1.96 std`` inside the reported ranges, identified
    flags (a parameter the data cannot identify has no interval)."""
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
    return {"share_fit": "eye-range model, scipy least_squares (trf, Huber 2.5 sigma) on the "
                         "smooth model annealed over " + ", ".join(
                             f"{t:g}" for t in TEMPERATURES_DEG) + " deg; residuals of the "
                         "exact model; Gauss-Newton intervals",
            "held_at_paper_point": {L.EYE_RANGE_LABELS[k]: sel.reasons[k]
                                    for k in range(_N) if not fit.free[k]},
            "not_identified": {L.EYE_RANGE_LABELS[k]: sel.reasons[k] or (
                "standard error above its limit, too few trials beside it, or (eye range) "
                "the eye reaches it on too few trials") for k in range(_N)
                if not sel.identified[k]},
            "noise_sigma_deg": {c.replace("_deg", ""): float(s)
                                for c, s in zip(_CHANNELS, fit.sigma)
                                if np.isfinite(fit.residuals[:, _CHANNELS.index(c)]).any()}}


def goodness(result, i):
    """Unit ``i``'s ``provenance.goodness_of_fit``: of the selected model."""
    if selected(result, i) is not None:
        return result.eye_range_goodness[i]
    return result.goodness[i] if result.goodness else None
