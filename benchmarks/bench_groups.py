"""Group statistics on synthetic cohorts with a known age effect, and with none.

Each cohort has two age groups ("younger", "older") of N subjects (N = 2, 5, 20),
drawn by ``gazeshare.data_synthetic.sample_cohort`` with the CLI's defaults
(200 trials per subject over +-180 deg yaw, +-40 deg pitch, realistic noise). In
the *null* cohorts both groups share one population; in the *effect* cohorts the
older group's eye-only range is 4 deg smaller (b1 and b2; ``AgeGroup.eye_only_shift_deg``)
and its head weight beta 0.03 lower (``beta_shift``). Every subject of every cohort is
fitted in one batched unpooled solve (``fit_share(by="subject", pooling="none",
intervals="wald")``), then
each cohort gets :func:`gazeshare.fitting._groups.group_statistics`, as
``gazeshare calibrate --by group`` does.

The truth is the population: each group's mean parameter is the mean over 100,000
subjects drawn from it (``draw_subjects``, clipping and mover mixture included).
Printed per group size:

- coverage of each group's population-mean 95% interval (null and effect cohorts,
  both groups: 4 intervals per cohort and parameter), the column for the coverage
  matrix ("by group with 2, 5 and 20 subjects");
- null cohorts: how often ``older - younger`` reads *differs* (p < 0.05) per
  parameter, and how often any of the 8 does (uncorrected and Holm);
- effect cohorts: the mean estimated difference against the true one, the coverage
  of the difference interval, and the power (p < 0.05) for b1, b2 and beta.

    python benchmarks/bench_groups.py              # 500/500/300 cohorts of each kind
    python benchmarks/bench_groups.py --quick      # 40 cohorts of each kind
"""

from __future__ import annotations

import argparse
import os
import platform
import time

import numpy as np
import pandas as pd

from gazeshare.data_synthetic import AgeGroup, LabFormats, Population, sample_cohort
from gazeshare.data_synthetic import _seeding
from gazeshare.data_synthetic._population import draw_subjects
from gazeshare.fitting import PARAM_LABELS, check_table, fit_share
from gazeshare.fitting._groups import group_statistics

YOUNGER = AgeGroup("younger", (20.0, 40.0))
OLDER_NULL = AgeGroup("older", (60.0, 80.0))
OLDER_EFFECT = AgeGroup("older", (60.0, 80.0), eye_only_shift_deg=-4.0, beta_shift=-0.03)
DESIGNS = {"null": (YOUNGER, OLDER_NULL), "effect": (YOUNGER, OLDER_EFFECT)}


def population_means(group: AgeGroup, n=100_000) -> np.ndarray:
    """Mean of each parameter over ``n`` subjects drawn from one group."""
    s = draw_subjects(_seeding.seed_entropy(987654), n, Population(groups=(group,)))
    theta = np.column_stack([s.yaw_breakpoints_deg, s.pitch_breakpoints_deg, s.alpha, s.beta])
    return theta.mean(axis=0)


def cohort_table(kind, n_per_group, cohort, n_trials):
    """One cohort's endpoint table, subjects renamed ``<kind><n>-<cohort>-<subject>``."""
    seed = 1_000_000 * {"null": 1, "effect": 2}[kind] + 1000 * n_per_group + cohort
    c = sample_cohort(seed, 2 * n_per_group, n_trials, endpoints_only=True,
                      age_groups=DESIGNS[kind], lab=LabFormats(subjects=0))
    df = c.endpoints
    df = df.assign(subject=[f"{kind}{n_per_group}-{cohort}-{s}" for s in df["subject"]])
    return df, f"{kind}{n_per_group}-{cohort}"


def run_cohorts(sizes, counts, n_trials=200, log=print, first=0):
    """Fit the null and effect cohorts of each group size; one row per interval (see module
    doc). ``counts``: group size -> cohorts of each kind, numbered from ``first`` (cohort
    ``c`` is the same draw in every call). Also what the coverage matrix
    (benchmarks/bench_coverage.py, "by group with 2, 5 and 20 subjects") can call:
    ``res[res["row"] == "mean"].groupby(["n", "parameter"])["covered"].mean()``."""
    truth = {"younger": population_means(YOUNGER), "older-null": population_means(OLDER_NULL),
             "older-effect": population_means(OLDER_EFFECT)}
    true_diff = truth["older-effect"] - truth["younger"]
    log("true older - younger (effect cohorts): " + ", ".join(
        f"{p} {d:+.3f}" for p, d in zip(PARAM_LABELS, true_diff)))
    log("true older - younger (null cohorts):   " + ", ".join(
        f"{p} {d:+.3f}" for p, d in zip(PARAM_LABELS, truth["older-null"] - truth["younger"])))
    rows = []
    for n in sizes:
        tables, ids = [], []
        for kind in ("null", "effect"):
            for c in range(first, first + counts.get(n, 200)):
                df, cid = cohort_table(kind, n, c, n_trials)
                tables.append(df)
                ids.append((kind, cid))
        big = pd.concat(tables, ignore_index=True)
        big["group"] = big["group"].astype(str)
        t1 = time.perf_counter()
        clean, info = check_table(big, "bench", csv=False)
        # as `calibrate --by group` fits the subjects behind its statistics: the statistics
        # read estimates and standard errors, not per-subject intervals
        fit = fit_share(clean, info=info, by="subject", pooling="none", intervals="wald")
        t_fit = time.perf_counter() - t1
        cohort_of = np.array([u.rsplit("-", 1)[0] for u in fit.ids])
        for kind, cid in ids:
            sub = _subset(fit, cohort_of == cid)
            st = group_statistics(sub, pairs=[("older", "younger")])
            g = st.groups.set_index(["group", "parameter"])
            d = st.differences.set_index("parameter")
            for k, p in enumerate(PARAM_LABELS):
                for grp, key in (("younger", "younger"), ("older", f"older-{kind}")):
                    r = g.loc[(grp, p)]
                    given = bool(np.isfinite(r["ci95_low"]) and np.isfinite(r["ci95_high"]))
                    rows.append({"n": n, "kind": kind, "row": "mean", "parameter": p,
                                 "covered": (bool(r["ci95_low"] <= truth[key][k] <= r["ci95_high"])
                                             if given else np.nan),
                                 "k": int(r["n_subjects"])})
                dd = d.loc[p]
                if not np.isfinite(dd["p_value"]):  # a group without 2 identified subjects
                    rows.append({"n": n, "kind": kind, "row": "diff", "parameter": p,
                                 "covered": np.nan, "differs": np.nan, "differs_holm": np.nan,
                                 "estimate": np.nan, "true": np.nan, "cohort": cid})
                    continue
                true = true_diff[k] if kind == "effect" else truth["older-null"][k] - \
                    truth["younger"][k]
                rows.append({"n": n, "kind": kind, "row": "diff", "parameter": p,
                             "covered": bool(dd["ci95_low"] <= true <= dd["ci95_high"]),
                             "differs": bool(dd["p_value"] < 0.05),
                             "differs_holm": bool(dd["p_holm"] < 0.05),
                             "estimate": float(dd["difference"]), "true": float(true),
                             "cohort": cid})
        log(f"n = {n}: {len(fit.ids)} subjects fitted in {t_fit:.1f} s "
            f"({int((~fit.converged).sum())} not converged)")
    res = pd.DataFrame(rows)
    for c in ("covered", "differs", "differs_holm"):
        res[c] = res[c].astype(float)  # 1, 0, or NaN where no interval / test was possible
    return res


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--trials", type=int, default=200)
    ap.add_argument("--sizes", default="2,5,20")
    args = ap.parse_args()
    sizes = [int(x) for x in args.sizes.split(",")]
    counts = {2: 500, 5: 500, 20: 300}
    if args.quick:
        counts = {n: 40 for n in counts}
    print(f"# bench_groups: {platform.node()}, {os.cpu_count()} cores, load average "
          f"{os.getloadavg()[0]:.1f} at the start; {args.trials} trials per subject")
    t0 = time.perf_counter()
    res = run_cohorts(sizes, counts, args.trials)
    _print(res, sizes)
    print(f"\ntotal {time.perf_counter() - t0:.0f} s")


def _subset(fit, mask):
    """The units of ``fit`` where ``mask`` holds, as a FitResult for group_statistics."""
    import dataclasses

    idx = np.flatnonzero(mask)
    ids = [fit.ids[i] for i in idx]
    ends = fit.endpoints
    ends = ends[ends["subject"].isin(ids)]
    return dataclasses.replace(
        fit, ids=ids, theta=fit.theta[idx], std=fit.std[idx], identified=fit.identified[idx],
        converged=fit.converged[idx], group_of={u: fit.group_of[u] for u in ids}, endpoints=ends,
        failed=None if getattr(fit, "failed", None) is None else fit.failed[idx])


def _print(res, sizes):
    m = res[res["row"] == "mean"]
    print("\n## Coverage of the population-mean 95% interval (target 0.92-0.98)")
    print("(over the intervals given; a group with fewer than 2 subjects identifying the "
          "parameter has none: counted apart)")
    print("| subjects per group | intervals per parameter (min) | "
          + " | ".join(PARAM_LABELS) + " | all | groups without an interval |")
    print("|---|---|" + "---|" * (len(PARAM_LABELS) + 2))
    for n in sizes:
        x = m[m["n"] == n]
        cov = x.groupby("parameter")["covered"].mean()
        cnt = x.groupby("parameter")["covered"].count()
        print(f"| {n} | {int(cnt.min())} | " + " | ".join(f"{cov[p]:.3f}" for p in PARAM_LABELS)
              + f" | {x['covered'].mean():.3f} | {int(x['covered'].isna().sum())} |")
    d = res[res["row"] == "diff"]
    print("\n## Null cohorts (no age effect): older - younger reads *differs* (p < 0.05)")
    print("| subjects per group | cohorts | " + " | ".join(PARAM_LABELS)
          + " | any of 8 | any of 8 (Holm) |")
    print("|---|---|" + "---|" * (len(PARAM_LABELS) + 2))
    for n in sizes:
        x = d[(d["n"] == n) & (d["kind"] == "null")]
        x = x.dropna(subset=["differs"])
        fpr = x.groupby("parameter")["differs"].mean()
        anyp = (x.groupby("cohort")["differs"].max() > 0).mean()
        anyh = (x.groupby("cohort")["differs_holm"].max() > 0).mean()
        print(f"| {n} | {x['cohort'].nunique()} | "
              + " | ".join(f"{fpr[p]:.3f}" for p in PARAM_LABELS)
              + f" | {anyp:.3f} | {anyh:.3f} |")
    print("\n## Effect cohorts (older: b1, b2 -4 deg, beta -0.03): recovery")
    print("| subjects per group | parameter | true | mean estimate | interval coverage | "
          "power (p < 0.05) | power (Holm) |")
    print("|---|---|---|---|---|---|---|")
    for n in sizes:
        x = d[(d["n"] == n) & (d["kind"] == "effect")]
        for p in PARAM_LABELS:
            y = x[x["parameter"] == p].dropna(subset=["differs"])
            if not len(y):
                continue
            print(f"| {n} | {p} | {y['true'].iloc[0]:+.3f} | {y['estimate'].mean():+.3f} | "
                  f"{y['covered'].mean():.3f} | {y['differs'].mean():.3f} | "
                  f"{y['differs_holm'].mean():.3f} |")
    print("\n(null cohorts: difference-interval coverage "
          + ", ".join(f"n={n}: {d[(d['n'] == n) & (d['kind'] == 'null')]['covered'].mean():.3f}"
                      for n in sizes) + "; comparisons not estimable: "
          + ", ".join(f"n={n}: {int(d[d['n'] == n]['covered'].isna().sum())}" for n in sizes)
          + ")")


if __name__ == "__main__":
    main()
