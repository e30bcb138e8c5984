"""The population: how one subject's share and timing parameters are drawn.

Every number below is a modelling choice documented in docs/synthetic-data.md;
the literature gives the directions and rough sizes, not these exact values.

- Head-movement propensity (Fuller 1992, "Head movement propensity", Exp Brain
  Res 92:152-164): people range from "head movers" to "non-movers". A subject
  is a mover with probability ``head_mover_fraction`` (per age group); the
  latent propensity ``p`` is ``+1`` (mover) or ``-1`` (non-mover) plus
  ``propensity_sd`` noise. Movers have a smaller eye-only range (b1, b2 lower),
  a lower eye weight alpha, a higher head weight beta and an earlier head.
- Eye-only range varies by subject (Stahl 1999, "Amplitude of human head
  movements associated with horizontal saccades", Exp Brain Res 126:41-54):
  b1 has its own subject spread on top of the propensity effect.
- Age groups (the paper cites [12] Tabuchi et al. 1983 and [13] Yamada, NHK
  STRL, for large age differences): ASSUMPTIONS, see :data:`DEFAULT_GROUPS`.
- Timing slows with age at both ends of life (U-shaped saccade latency:
  Munoz et al. 1998, Exp Brain Res 121:391-400; Fischer et al. 1997); peak
  saccade velocity falls in older adults; upward gaze range shrinks with age
  (Huaman & Sharpe 1993; Chamberlain 1971), hence smaller pitch breakpoints and
  E_max for the older group.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
import pandas as pd

from gazeshare.model import Params, ShareParams, TransitionParams

from . import _seeding


@dataclass(frozen=True)
class AgeGroup:
    """An age group and how it shifts the population (all shifts are assumptions).

    ``age_range_years`` is ``[low, high)``; ``weight`` its share of the cohort.
    """

    name: str
    age_range_years: tuple
    weight: float = 1.0
    head_mover_fraction: float = 0.5
    eye_only_shift_deg: float = 0.0
    alpha_shift: float = 0.0
    beta_shift: float = 0.0
    pitch_breakpoint_scale: float = 1.0
    eye_max_shift_deg: float = 0.0

    def __post_init__(self):
        lo, hi = self.age_range_years
        if not (0 <= lo < hi <= 120):
            raise ValueError(f"age group {self.name!r}: age_range_years must satisfy "
                             f"0 <= low < high <= 120, got {self.age_range_years!r}")
        if not self.name or not self.name.replace("_", "").replace("-", "").isalnum():
            raise ValueError(f"age group name {self.name!r} must be letters, digits, _ or -")
        if not (self.weight > 0 and 0 <= self.head_mover_fraction <= 1):
            raise ValueError(f"age group {self.name!r}: weight must be > 0 and "
                             "head_mover_fraction in [0, 1]")


DEFAULT_GROUPS = (
    # ASSUMPTION ([12] Tabuchi et al. 1983, eye-head coordination in children): children
    # recruit the head earlier and more often, so more movers, a smaller eye-only range
    # and a lower eye weight; their saccades are slower to start (timing, below).
    AgeGroup("child", (7.0, 13.0), weight=1.0, head_mover_fraction=0.65,
             eye_only_shift_deg=-1.5, alpha_shift=-0.01),
    AgeGroup("adult", (20.0, 60.0), weight=1.0, head_mover_fraction=0.5),
    # ASSUMPTION ([13] Yamada, NHK STRL, head-eye coordination by age): older adults have a
    # smaller oculomotor range (E_max -4 deg, pitch breakpoints x0.85: restricted upgaze)
    # and a stiffer neck (beta -0.02: more torso), and are slower (timing, below).
    AgeGroup("older", (60.0, 81.0), weight=1.0, head_mover_fraction=0.45,
             eye_only_shift_deg=-1.0, beta_shift=-0.02, pitch_breakpoint_scale=0.85,
             eye_max_shift_deg=-4.0),
)


def without_group_effects(groups=DEFAULT_GROUPS) -> tuple:
    """The same groups (names, ages, weights) with every group effect removed: one
    population for all (head movers 50 %, no shift of share, E_max or pitch range).
    Timing still slows with age, which is a function of the age, not of the group. A
    cohort drawn so has no age effect on the share ratios: what a test of group
    differences must not find (``gazeshare synth --age-effects none``)."""
    return tuple(AgeGroup(g.name, g.age_range_years, weight=g.weight) for g in groups)


@dataclass(frozen=True)
class Population:
    """Means, spreads and effects of the subject parameters (degrees, seconds)."""

    groups: tuple = DEFAULT_GROUPS
    propensity_sd: float = 0.35
    # share breakpoints (yaw b1..b4, pitch c1..c2); gaps keep them ordered
    b1_mean_deg: float = 15.0
    b1_sd_deg: float = 2.0
    b1_per_propensity_deg: float = -2.5
    b2_gap_mean_deg: float = 15.0
    b2_gap_sd_deg: float = 2.5
    b2_gap_per_propensity_deg: float = -1.0
    b3_mean_deg: float = 50.0
    b3_sd_deg: float = 4.0
    b4_mean_deg: float = 130.0
    b4_sd_deg: float = 7.0
    c1_mean_deg: float = 10.0
    c1_sd_deg: float = 1.5
    c1_per_propensity_deg: float = -1.0
    c2_gap_mean_deg: float = 10.0
    c2_gap_sd_deg: float = 1.5
    min_gap_deg: float = 5.0
    # weights
    alpha_mean: float = 0.93
    alpha_sd: float = 0.02
    alpha_per_propensity: float = -0.025
    beta_mean: float = 0.94
    beta_sd: float = 0.02
    beta_per_propensity: float = 0.02
    weight_range: tuple = (0.75, 0.99)
    # timing: (mean, coefficient of variation); drawn log-normally
    eye_peak_velocity_deg_s: tuple = (500.0, 0.10)
    eye_velocity_scale_deg: tuple = (14.0, 0.10)
    eye_max_deg: tuple = (45.0, 0.06)
    eye_max_pitch_deg: tuple = (40.0, 0.06)
    head_latency_s: tuple = (0.04, 0.25)
    head_duration_base_s: tuple = (0.20, 0.12)
    head_duration_per_deg_s: tuple = (0.004, 0.12)
    torso_latency_s: tuple = (0.10, 0.20)
    torso_duration_base_s: tuple = (0.30, 0.12)
    torso_duration_per_deg_s: tuple = (0.005, 0.12)
    root_latency_s: tuple = (0.15, 0.20)
    root_duration_base_s: tuple = (0.50, 0.12)
    root_duration_per_deg_s: tuple = (0.01, 0.12)
    t0_s: tuple = (0.25, 0.15)
    head_latency_per_propensity_s: float = -0.008
    # age: latencies and durations scale by timing_scale(age); velocity falls with age
    child_slowing_per_year: float = 0.02
    child_slowing_below_years: float = 20.0
    older_slowing_per_year: float = 0.008
    older_slowing_above_years: float = 50.0
    older_velocity_loss_per_year: float = 0.004

    def __post_init__(self):
        if not self.groups:
            raise ValueError("a population needs at least one age group")
        names = [g.name for g in self.groups]
        if len(set(names)) != len(names):
            raise ValueError(f"age group names must be distinct, got {names}")
        lo, hi = self.weight_range
        if not (0.0 <= lo < hi <= 1.0):
            raise ValueError(f"weight_range must be within [0, 1], got {self.weight_range!r}")

    def timing_scale(self, age_years):
        """Factor on latencies and durations: 1 for young adults, larger for children and older."""
        age = np.asarray(age_years, dtype=float)
        return (1.0 + self.child_slowing_per_year * np.maximum(self.child_slowing_below_years - age, 0)
                + self.older_slowing_per_year * np.maximum(age - self.older_slowing_above_years, 0))

    def velocity_scale(self, age_years):
        age = np.asarray(age_years, dtype=float)
        return 1.0 - self.older_velocity_loss_per_year * np.maximum(
            age - self.older_slowing_above_years, 0)


# Timing fields drawn per subject, and whether they slow with age.
TIMING_FIELDS = {
    "eye_peak_velocity_deg_s": "velocity",
    "eye_velocity_scale_deg": None,
    "eye_max_deg": None,
    "eye_max_pitch_deg": None,
    "head_latency_s": "slow",
    "head_duration_base_s": "slow",
    "head_duration_per_deg_s": "slow",
    "torso_latency_s": "slow",
    "torso_duration_base_s": "slow",
    "torso_duration_per_deg_s": "slow",
    "root_latency_s": "slow",
    "root_duration_base_s": "slow",
    "root_duration_per_deg_s": "slow",
    "t0_s": "slow",
}
_ROUND = {"eye_peak_velocity_deg_s": 1, "eye_velocity_scale_deg": 2, "eye_max_deg": 2,
          "eye_max_pitch_deg": 2, "head_duration_per_deg_s": 6, "torso_duration_per_deg_s": 6,
          "root_duration_per_deg_s": 6}
_N_NORMAL = 32
_N_UNIFORM = 4
_GOLDEN = (math.sqrt(5.0) - 1.0) / 2.0


@dataclass(frozen=True)
class Subjects:
    """Drawn subjects: ids, group, age and every parameter as arrays over subjects."""

    ids: tuple
    group: np.ndarray
    age_years: np.ndarray
    head_mover: np.ndarray
    head_propensity: np.ndarray
    timing_scale: np.ndarray
    yaw_breakpoints_deg: np.ndarray  # (n, 4)
    pitch_breakpoints_deg: np.ndarray  # (n, 2)
    alpha: np.ndarray
    beta: np.ndarray
    timing: dict = field(default_factory=dict)  # TransitionParams field -> (n,)

    def __len__(self):
        return len(self.ids)

    def params(self, i: int) -> Params:
        """Subject ``i`` as a :class:`Params` (plain Python floats)."""
        share = ShareParams(
            yaw_breakpoints_deg=tuple(float(x) for x in self.yaw_breakpoints_deg[i]),
            pitch_breakpoints_deg=tuple(float(x) for x in self.pitch_breakpoints_deg[i]),
            alpha=float(self.alpha[i]), beta=float(self.beta[i]))
        timing = {k: float(v[i]) for k, v in self.timing.items()}
        return Params(share=share, transition=TransitionParams(**timing))

    def summary(self) -> pd.DataFrame:
        """One row per subject: group, age, propensity and every drawn parameter."""
        cols = {
            "subject": list(self.ids),
            "group": list(self.group),
            "age_years": self.age_years,
            "head_mover": self.head_mover.astype(bool),
            "head_propensity": self.head_propensity,
            "timing_scale": self.timing_scale,
        }
        # the names gazeshare calibrate's validation.csv and truth.csv use
        for k, name in enumerate(("b1_deg", "b2_deg", "b3_deg", "b4_deg")):
            cols[name] = self.yaw_breakpoints_deg[:, k]
        for k, name in enumerate(("c1_deg", "c2_deg")):
            cols[name] = self.pitch_breakpoints_deg[:, k]
        cols["alpha"] = self.alpha
        cols["beta"] = self.beta
        for k, v in self.timing.items():
            cols[k] = v
        return pd.DataFrame(cols)


def subject_ids(n_subjects: int) -> tuple:
    width = max(4, len(str(max(n_subjects - 1, 0))))
    return tuple(f"s{i:0{width}d}" for i in range(n_subjects))


def draw_subjects(entropy: tuple, n_subjects: int, population: Population) -> Subjects:
    """Draw ``n_subjects`` subjects; subject ``i`` depends only on ``entropy`` and ``i``."""
    pop = population
    n = int(n_subjects)
    z = np.empty((n, _N_NORMAL))
    u = np.empty((n, _N_UNIFORM))
    for i in range(n):
        rng = _seeding.stream(entropy, i, _seeding.PARAMS)
        z[i] = rng.standard_normal(_N_NORMAL)
        u[i] = rng.random(_N_UNIFORM)

    # Groups interleave by a golden-ratio sequence: balanced in any prefix of subjects.
    weights = np.array([g.weight for g in pop.groups], dtype=float)
    edges = np.cumsum(weights / weights.sum())
    frac = ((np.arange(n) + 0.5) * _GOLDEN) % 1.0
    gi = np.minimum(np.searchsorted(edges, frac, side="right"), len(pop.groups) - 1)
    g = [pop.groups[k] for k in gi]
    lo = np.array([x.age_range_years[0] for x in g])
    hi = np.array([x.age_range_years[1] for x in g])
    age = np.round(lo + u[:, 0] * (hi - lo), 1)
    age = np.minimum(age, np.round(hi - 0.1, 1))
    mover = u[:, 1] < np.array([x.head_mover_fraction for x in g])
    p = np.where(mover, 1.0, -1.0) + pop.propensity_sd * z[:, 0]

    def col(attr):
        return np.array([getattr(x, attr) for x in g], dtype=float)

    gap = pop.min_gap_deg
    b1 = np.clip(pop.b1_mean_deg + pop.b1_sd_deg * z[:, 1] + pop.b1_per_propensity_deg * p
                 + col("eye_only_shift_deg"), 5.0, 25.0)
    b2 = b1 + np.maximum(pop.b2_gap_mean_deg + pop.b2_gap_sd_deg * z[:, 2]
                         + pop.b2_gap_per_propensity_deg * p, gap)
    b3 = np.maximum(pop.b3_mean_deg + pop.b3_sd_deg * z[:, 3], b2 + gap)
    b4 = np.clip(pop.b4_mean_deg + pop.b4_sd_deg * z[:, 4], b3 + 6 * gap, 175.0)
    pscale = col("pitch_breakpoint_scale")
    c1 = np.clip((pop.c1_mean_deg + pop.c1_sd_deg * z[:, 5] + pop.c1_per_propensity_deg * p)
                 * pscale, 3.0, 20.0)
    c2 = c1 + np.maximum((pop.c2_gap_mean_deg + pop.c2_gap_sd_deg * z[:, 6]) * pscale, gap * 0.8)
    yaw_bp = np.round(np.stack([b1, b2, b3, b4], axis=1), 2)
    pitch_bp = np.round(np.stack([c1, c2], axis=1), 2)

    wlo, whi = pop.weight_range
    alpha = np.round(np.clip(pop.alpha_mean + pop.alpha_sd * z[:, 7] + pop.alpha_per_propensity * p
                             + col("alpha_shift"), wlo, whi), 4)
    beta = np.round(np.clip(pop.beta_mean + pop.beta_sd * z[:, 8] + pop.beta_per_propensity * p
                            + col("beta_shift"), wlo, whi), 4)

    tscale = np.round(pop.timing_scale(age), 4)
    vscale = pop.velocity_scale(age)
    timing = {}
    for k, (name, kind) in enumerate(TIMING_FIELDS.items()):
        mean, cv = getattr(pop, name)
        sigma = math.sqrt(math.log1p(cv * cv))
        value = mean * np.exp(sigma * z[:, 9 + k] - 0.5 * sigma * sigma)
        if name == "head_latency_s":
            value = np.maximum(value + pop.head_latency_per_propensity_s * p, 0.005)
        if name in ("eye_max_deg", "eye_max_pitch_deg"):
            value = np.clip(value + col("eye_max_shift_deg"), 25.0, 60.0)
        if kind == "slow":
            value = value * tscale
        elif kind == "velocity":
            value = value * vscale
        timing[name] = np.round(value, _ROUND.get(name, 4))

    return Subjects(ids=subject_ids(n), group=np.array([x.name for x in g], dtype=object),
                    age_years=age, head_mover=mover, head_propensity=np.round(p, 4),
                    timing_scale=tscale, yaw_breakpoints_deg=yaw_bp,
                    pitch_breakpoints_deg=pitch_bp, alpha=alpha, beta=beta, timing=timing)
