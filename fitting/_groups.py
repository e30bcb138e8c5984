"""Group statistics: population mean and between-subject SD per parameter, group differences.

A group's subjects are fitted one by one *without* pooling (their estimates must not
borrow from each other), so subject ``i`` gives an estimate ``y_i`` of parameter ``k``
with its own within-subject standard error ``s_i``. The random-effects model

    y_i = mu + u_i + e_i,    u_i ~ N(0, tau^2)  (between subjects),
                             e_i ~ N(0, s_i^2)  (within the subject: measurement)

keeps the two apart: ``mu`` is the group's population mean, ``tau`` its between-subject
SD, ``s_i`` what the subject's own trials leave uncertain (``s_i``: the subject fit's
standard error, Gauss-Newton or bootstrap). Per group and parameter:

- ``mu`` estimated by the mean of the subject estimates, with the small-sample t
  interval ``mean +- t(k - 1) sd / sqrt(k)`` (``sd`` the SD of the subject estimates,
  ``k`` the subjects): every ``y_i`` has expectation ``mu`` whatever its own standard
  error, so the interval is exact for normal subject estimates with 2 subjects (t = 12.7)
  as with 20. (Inverse-variance weighted means with a Knapp-Hartung interval were
  measured too and rejected: with 2 subjects the plain Knapp-Hartung interval covered
  0.93 and its modified form 0.97-1.00 when the within-subject errors are comparable to
  the between-subject SD; this interval covered 0.945-0.960 in every case, see
  benchmarks/README.md.)
- ``tau^2`` by restricted maximum likelihood (REML, Fisher scoring from the
  DerSimonian-Laird start; Viechtbauer 2005, Stat Med 24:3093): the between-subject
  variance left after each subject's own ``s_i^2``, with a 95% interval by the
  Q-profile method (Viechtbauer 2007, Stat Med 26:37).

A difference between two groups (``older - adult``): the difference of the means, its
variance the sum of the two ``sd^2 / k``, Welch-Satterthwaite degrees of freedom, a t
interval and a two-sided t test (Welch's test: the groups may differ in their spread).
Welch's test is exact enough for equal or similar group sizes (false-positive rate
0.02-0.05 at 2, 5 and 20 subjects per group with normal data); with very few subjects
in a group much smaller than the other *and* more variable it is liberal (measured 0.10
for 2 against 5 subjects with a 4x larger SD in the 2). ``p_holm`` adjusts the p values
of all comparisons in the table together (Holm 1979) for a reader who scans many.

Only the subjects whose fit converged (and did not fail) and identifies the parameter enter it
(``n_subjects``); a group with one such subject has a mean but no interval.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import pandas as pd

from ._layout import PAPER_THETA, PARAM_LABELS

LEVEL = 0.95
_WEIGHTS = slice(6, 8)  # alpha, beta: intervals clipped to [0, 1]

GROUP_COLUMNS = ("kind", "group", "parameter", "n_subjects", "paper", "mean", "ci95_low",
                 "ci95_high", "df", "between_sd", "between_sd_ci95_low",
                 "between_sd_ci95_high", "within_se_rms", "subject_sd", "between_share", "verdict")
DIFF_COLUMNS = ("kind", "group", "parameter", "n_subjects_a", "n_subjects_b", "difference",
                "ci95_low",
                "ci95_high", "df", "t", "p_value", "p_holm", "verdict", "verdict_holm")


@dataclass(frozen=True)
class RandomEffects:
    """One group's random-effects estimate of one parameter (see the module doc)."""

    k: int
    mean: float
    var: float  # variance of the mean, sd^2 / k; NaN when k < 2
    df: int
    tau2: float
    tau2_low: float
    tau2_high: float
    within_se_rms: float
    subject_sd: float = float("nan")  # SD of the subject estimates (between + within)

    def interval(self, level=LEVEL):
        if self.k < 2 or not np.isfinite(self.var):
            return float("nan"), float("nan")
        from ._quantiles import t_ppf

        h = float(t_ppf(0.5 + level / 2, self.df)) * np.sqrt(self.var)
        return self.mean - h, self.mean + h


def _reml_tau2(y, v, iters=200, tol=1e-12):
    """REML estimate of tau^2 (Fisher scoring, started at DerSimonian-Laird; >= 0)."""
    k = len(y)
    w = 1.0 / v
    mu = np.sum(w * y) / np.sum(w)
    q = np.sum(w * (y - mu) ** 2)
    c = np.sum(w) - np.sum(w ** 2) / np.sum(w)
    tau2 = max(0.0, (q - (k - 1)) / c) if c > 0 else 0.0
    for _ in range(iters):
        w = 1.0 / (v + tau2)
        mu = np.sum(w * y) / np.sum(w)
        new = np.sum(w ** 2 * ((y - mu) ** 2 - v)) / np.sum(w ** 2) + 1.0 / np.sum(w)
        new = max(new, 0.0)
        if abs(new - tau2) <= tol * max(1.0, tau2):
            tau2 = new
            break
        tau2 = new
    return tau2


def _q_gen(y, v, tau2):
    w = 1.0 / (v + tau2)
    mu = np.sum(w * y) / np.sum(w)
    return float(np.sum(w * (y - mu) ** 2))


def _q_profile(y, v, level=LEVEL):
    """Q-profile interval for tau^2: where the generalised Q statistic meets the
    chi-square quantiles with k - 1 degrees of freedom (Q falls as tau^2 grows)."""
    from ._numeric import brentq
    from ._quantiles import chi2_ppf

    k = len(y)
    lo_q = float(chi2_ppf(0.5 + level / 2, k - 1))  # Q = this at the lower bound
    hi_q = float(chi2_ppf(0.5 - level / 2, k - 1))  # ... and this at the upper
    big = 100.0 * (float(np.var(y, ddof=1)) + float(np.max(v))) + 1e-12

    def root(target):
        f0 = _q_gen(y, v, 0.0) - target
        if f0 <= 0:
            return 0.0
        hi = big
        while _q_gen(y, v, hi) - target > 0 and hi < 1e12 * big:
            hi *= 10.0
        return float(brentq(lambda t: _q_gen(y, v, t) - target, 0.0, hi,
                                     xtol=1e-14 * big, rtol=1e-10))

    return root(lo_q), root(hi_q)


def random_effects(y, se) -> RandomEffects:
    """Random-effects estimate from subject estimates ``y`` and their standard errors ``se``."""
    y = np.asarray(y, dtype=float)
    v = np.asarray(se, dtype=float) ** 2
    k = len(y)
    if k == 0:
        nan = float("nan")
        return RandomEffects(0, nan, nan, 0, nan, nan, nan, nan)
    # a zero or missing standard error would give one subject all the weight
    v = np.where(np.isfinite(v) & (v > 0), v, np.nan)
    floor = np.nanmin(v) if np.isfinite(v).any() else 1e-12
    v = np.where(np.isfinite(v), v, floor)
    within = float(np.sqrt(np.mean(v)))
    if k == 1:
        nan = float("nan")
        return RandomEffects(1, float(y[0]), nan, 0, nan, nan, nan, within)
    tau2 = _reml_tau2(y, v)
    mu = float(np.mean(y))
    var = float(np.var(y, ddof=1)) / k
    t_lo, t_hi = _q_profile(y, v)
    return RandomEffects(k, mu, var, k - 1, float(tau2), t_lo, t_hi, within,
                         float(np.std(y, ddof=1)))


def welch_difference(a: RandomEffects, b: RandomEffects, level=LEVEL):
    """``a.mean - b.mean``: (difference, low, high, df, t, p); NaN where either has k < 2."""
    nan = float("nan")
    if a.k < 2 or b.k < 2:
        return (a.mean - b.mean if a.k and b.k else nan), nan, nan, nan, nan, nan
    from ._quantiles import t_ppf, t_sf

    d = a.mean - b.mean
    var = a.var + b.var
    df = var ** 2 / (a.var ** 2 / a.df + b.var ** 2 / b.df)
    se = np.sqrt(var)
    h = float(t_ppf(0.5 + level / 2, df)) * se
    t = d / se
    p = float(2.0 * t_sf(abs(t), df))
    return d, d - h, d + h, float(df), float(t), p


def holm(p):
    """Holm's step-down adjusted p values (NaN stays NaN)."""
    p = np.asarray(p, dtype=float)
    out = np.full(p.shape, np.nan)
    ok = np.flatnonzero(np.isfinite(p))
    if not len(ok):
        return out
    order = ok[np.argsort(p[ok], kind="stable")]
    m = len(order)
    running = 0.0
    for r, i in enumerate(order):
        running = max(running, min(1.0, (m - r) * p[i]))
        out[i] = running
    return out


@dataclass(frozen=True)
class GroupStats:
    """The population table (one row per group and parameter) and the differences."""

    groups: pd.DataFrame
    differences: pd.DataFrame
    n_subjects: dict  # group -> subjects fitted
    excluded: dict = field(default_factory=dict)  # group -> subjects whose fit failed
    estimates: dict = field(default_factory=dict)  # (group, k) -> RandomEffects
    subject_fit: str = ""  # how the subject estimates were made (for the report)

    def table(self) -> pd.DataFrame:
        """``groups.csv``: the group rows, then the difference rows (``kind`` says which)."""
        cols = list(dict.fromkeys(GROUP_COLUMNS + DIFF_COLUMNS))
        parts = [df.reindex(columns=cols) for df in (self.groups, self.differences) if len(df)]
        return pd.concat(parts, ignore_index=True) if parts else pd.DataFrame(columns=cols)

    def figure_table(self) -> pd.DataFrame:
        """The group rows in the columns the report's group figure reads."""
        return self.groups.rename(columns={"group": "unit", "mean": "fitted"})


def _verdict(k, paper, lo, hi):
    if k < 2 or not (np.isfinite(lo) and np.isfinite(hi)):
        return "no interval (fewer than 2 subjects)" if k < 2 else "not identified"
    return "consistent" if lo <= paper <= hi else "differs"


def group_statistics(subjects, *, pairs=None) -> GroupStats | None:
    """Population statistics of each group from an unpooled subject-level :class:`FitResult`.

    ``pairs``: which differences, as ``(a, b)`` group names (``a - b``); default every
    pair, older minus younger: groups ordered by their subjects' mean ``age_years`` where
    the table has ages, else in the order they first appear. Returns None when no group
    has a subject.
    """
    if subjects.level != "subject" or subjects.pooling != "none":
        raise ValueError("group statistics need an unpooled subject-level fit "
                         "(fit_share(..., by='subject', pooling='none'))")
    groups = np.array([subjects.group_of.get(u, "") for u in subjects.ids], dtype=object)
    names = _ordered_groups(subjects, groups)
    if not names:
        return None
    ok = np.asarray(subjects.converged, bool)
    failed = getattr(subjects, "failed", None)
    if failed is not None:
        ok = ok & ~np.asarray(failed, bool)
    rows = []
    est = {}
    n_subj = {}
    excluded = {}
    for g in names:
        m = groups == g
        n_subj[g] = int(m.sum())
        excluded[g] = int((m & ~ok).sum())
        for k, p in enumerate(PARAM_LABELS):
            sel = m & ok & subjects.identified[:, k] & np.isfinite(subjects.theta[:, k])
            re = random_effects(subjects.theta[sel, k], subjects.std[sel, k])
            est[(g, k)] = re
            lo, hi = re.interval()
            if k in (6, 7):
                lo, hi = max(lo, 0.0), min(hi, 1.0)
            elif np.isfinite(lo):
                lo = max(lo, 0.0)
            sd = np.sqrt(re.tau2) if np.isfinite(re.tau2) else float("nan")
            share = (re.tau2 / (re.tau2 + re.within_se_rms ** 2)
                     if re.k >= 2 and re.tau2 + re.within_se_rms ** 2 > 0 else float("nan"))
            rows.append({"kind": "group", "group": g, "parameter": p, "n_subjects": re.k,
                         "paper": float(PAPER_THETA[k]), "mean": re.mean,
                         "ci95_low": lo, "ci95_high": hi,
                         "df": re.df if re.k >= 2 else float("nan"), "between_sd": sd,
                         "between_sd_ci95_low": np.sqrt(re.tau2_low),
                         "between_sd_ci95_high": np.sqrt(re.tau2_high),
                         "within_se_rms": re.within_se_rms, "subject_sd": re.subject_sd,
                         "between_share": share,
                         "verdict": _verdict(re.k, PAPER_THETA[k], lo, hi)})
    if pairs is None:
        pairs = [(names[j], names[i]) for i in range(len(names)) for j in range(i + 1,
                                                                               len(names))]
    drows = []
    for a, b in pairs:
        for k, p in enumerate(PARAM_LABELS):
            ea, eb = est[(a, k)], est[(b, k)]
            d, lo, hi, df, t, pv = welch_difference(ea, eb)
            drows.append({"kind": "difference", "group": f"{a} - {b}", "parameter": p,
                          "n_subjects_a": ea.k, "n_subjects_b": eb.k, "difference": d,
                          "ci95_low": lo, "ci95_high": hi, "df": df, "t": t, "p_value": pv})
    diffs = pd.DataFrame(drows, columns=[c for c in DIFF_COLUMNS
                                         if c not in ("p_holm", "verdict", "verdict_holm")])
    if len(diffs):
        diffs["p_holm"] = holm(diffs["p_value"].to_numpy())
        diffs["verdict"] = [_diff_verdict(x) for x in diffs["p_value"]]
        diffs["verdict_holm"] = [_diff_verdict(x) for x in diffs["p_holm"]]
    return GroupStats(groups=pd.DataFrame(rows, columns=list(GROUP_COLUMNS)),
                      differences=diffs, n_subjects=n_subj, excluded=excluded, estimates=est)


def _ordered_groups(subjects, groups):
    names = list(dict.fromkeys(groups))
    ends = subjects.endpoints
    if ends is None or "age_years" not in ends.columns or "group" not in ends.columns:
        return names
    age = pd.to_numeric(ends["age_years"], errors="coerce")
    mean_age = age.groupby(ends["group"].astype(str)).mean()
    key = {g: mean_age.get(g, np.nan) for g in names}
    if not all(np.isfinite(v) for v in key.values()):
        return names
    return sorted(names, key=lambda g: key[g])


def _diff_verdict(p):
    if not np.isfinite(p):
        return "not estimable"
    return "differs" if p < 1.0 - LEVEL else "no difference shown"


def _f(x, digits=3):
    if x is None or (isinstance(x, float) and not np.isfinite(x)):
        return "-"
    return f"{float(x):.{digits}g}" if abs(float(x)) < 1000 else f"{float(x):.0f}"


def report_lines(stats: GroupStats) -> list:
    """Markdown lines of the report's group section."""
    out = ["## Groups: population mean, between-subject SD, differences", ""]
    if stats.subject_fit:
        out.append(stats.subject_fit)
        out.append("")
    out.append("Each group's subjects are fitted one by one without pooling. Per parameter, a "
               "random-effects model separates two sources of spread. *within SE* is each "
               "subject's own standard error, RMS over subjects. *between SD* is the spread "
               "between subjects (REML, with a Q-profile 95% interval). The population mean "
               "is the mean of the subject estimates, with a t interval on n - 1 degrees of "
               "freedom. It is valid for small groups, and wide: with 2 subjects t = 12.7. "
               "*between share*: between SD^2 / (between SD^2 + within SE^2).")
    failed = {g: n for g, n in stats.excluded.items() if n}
    if failed:
        out.append("")
        out.append("Subjects left out because their fit failed or did not converge: "
                   + ", ".join(f"{g} {n}" for g, n in failed.items()))
    out.append("")
    cols = ["group", "parameter", "n", "mean", "95% interval", "between SD (95%)",
            "within SE", "between share", "vs paper"]
    out.append("| " + " | ".join(cols) + " |")
    out.append("|" + "---|" * len(cols))
    for _, r in stats.groups.iterrows():
        out.append(f"| {r['group']} | {r['parameter']} | {r['n_subjects']} | {_f(r['mean'])} | "
                   f"[{_f(r['ci95_low'])}, {_f(r['ci95_high'])}] | {_f(r['between_sd'])} "
                   f"[{_f(r['between_sd_ci95_low'])}, {_f(r['between_sd_ci95_high'])}] | "
                   f"{_f(r['within_se_rms'])} | {_f(r['between_share'], 2)} | {r['verdict']} |")
    d = stats.differences
    if len(d):
        out.append("")
        out.append(f"Group differences: a Welch t test on the two population means, with "
                   f"Welch-Satterthwaite df. There are {len(d)} comparisons. At the 5% level "
                   "about 1 in 20 true nulls reads *differs* by chance. `p_holm` (Holm) "
                   "controls the chance of any false *differs* among them all.")
        out.append("")
        cols = ["difference", "parameter", "estimate", "95% interval", "df", "p", "p (Holm)",
                "verdict"]
        out.append("| " + " | ".join(cols) + " |")
        out.append("|" + "---|" * len(cols))
        for _, r in d.iterrows():
            out.append(f"| {r['group']} | {r['parameter']} | {_f(r['difference'])} | "
                       f"[{_f(r['ci95_low'])}, {_f(r['ci95_high'])}] | {_f(r['df'], 2)} | "
                       f"{_f(r['p_value'], 2)} | {_f(r['p_holm'], 2)} | {r['verdict']} |")
    out.append("")
    out.append("Also as `groups.csv` (`kind` = group or difference).")
    return out
