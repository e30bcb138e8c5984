"""Coverage matrix of the calibration's 95% intervals, and the bias of its estimates.

Run: ``nice python benchmarks/bench_coverage.py [--subjects N] [--cells NAME,...]
[--bias N] [--intervals profile|wald] [--groups 2,5,20] [--min-intervals 200]
[--seeds 1,2] [--per-cohort] [--two-target N [--two-target-cells NAMES]]``. Every cell draws ``N`` synthetic subjects (default 256)
per seed with :func:`gazeshare.data_synthetic.sample_cohort` and fits them as ``gazeshare
calibrate`` does, in cohorts of 8 subjects whose groups are their own (one batched solve
per cell; what the fit computes over all its units, such as a held value's spread, then
comes from every subject of the cell: ``--per-cohort`` fits each cohort as its own run
instead, as a lab does). A cohort of 8 has three age groups of 2-3 subjects, too few for
partial pooling to shrink anyone (a group needs 5 subjects identifying a parameter), so
the cells "cohorts of 24" (groups of 8) are the ones where it does. Cells vary one
factor at a time around the CLI defaults (``gazeshare synth --endpoints``: 200 trials,
yaw +-180 deg, the default noise model; calibrate ``--by subject``, partial pooling),
plus the hardest combinations found.

Printed per cell and identified parameter: the coverage of the 95% interval
(target 0.92-0.98), the number of intervals, and the share of subjects whose
parameter was identified; then the bias table (mean error / standard error over
``--bias`` subjects, target < 0.1) and the false "inadequate" rate of the
goodness-of-fit check (the data follow the model, so every "inadequate" is false).

Every cell of one seed draws the same cohorts (the same truths and noise draws; only the
cell's factor differs), so that a factor's effect is not confounded with the draw. The
cells of one seed are therefore not independent evidence: a figure that one seed's
cohorts put at the band's edge sits there in every cell that shares them. More seeds give
independent cohorts and pool them.

``--two-target N`` adds the two-target cells of the eye-range model
(``benchmarks/_two_target.py``): 40 and 200 trials per block, eye and head only and with
the torso, ``N`` subjects each (``--cells -`` skips the others).
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import sys
import time

import numpy as np
import pandas as pd

from gazeshare.data_synthetic import NoiseModel, sample_cohort
from gazeshare.fitting import PARAM_LABELS, check_table, fit_share
from _truth import truth_matrix  # benchmarks/ is the script's folder on sys.path

NAMES = ("b1", "b2", "b3", "b4", "c1", "c2", "alpha", "beta")
BASE = dict(trials=200, yaw=180.0, noise=None, outliers=None, missing=None, eye_head=False,
            pooling="partial", cohort=8)
CELLS = {
    "defaults": {},
    "300 trials": dict(trials=300),
    "100 trials": dict(trials=100),
    "40 trials": dict(trials=40),
    "yaw +-150": dict(yaw=150.0),
    "yaw +-90": dict(yaw=90.0),
    "yaw +-60": dict(yaw=60.0),
    "noise 0.5": dict(noise=0.5),
    "noise 1": dict(noise=1.0),
    "noise 3": dict(noise=3.0),
    "0% outliers": dict(outliers=0.0),
    "5% outliers": dict(outliers=0.05),
    "10% NaN": dict(missing=0.10),
    "eye+head only": dict(eye_head=True),
    "pooling none": dict(pooling="none"),
    "noise 3 pooling none": dict(noise=3.0, pooling="none"),
    "40 trials pooling none": dict(trials=40, pooling="none"),
    "40 trials, yaw +-60": dict(trials=40, yaw=60.0),
    "40 trials, noise 3, 5% outliers": dict(trials=40, noise=3.0, outliers=0.05),
    # a cohort of 8 has 3 age groups of 2-3 subjects, and partial pooling shrinks only in
    # groups where at least 5 subjects identify a parameter: these cells have groups of 8
    "cohorts of 24": dict(cohort=24),
    "40 trials, cohorts of 24": dict(trials=40, cohort=24),
    "40 trials, noise 3, 5% outliers, cohorts of 24": dict(trials=40, noise=3.0, outliers=0.05,
                                                           cohort=24),
    "40 trials, noise 3, 5% outliers, cohorts of 24, pooling none": dict(
        trials=40, noise=3.0, outliers=0.05, cohort=24, pooling="none"),
}


def _args():
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--subjects", type=int, default=256, help="subjects per cell (default 256)")
    p.add_argument("--two-target", type=int, default=0, metavar="N",
                   help="subjects per two-target cell (the eye-range model; 0 skips them)")
    p.add_argument("--two-target-cells", default="", metavar="NAMES",
                   help="two-target cells to run, separated by ';' (default: all four)")
    p.add_argument("--cells", default="", help="comma list of cell names (default: all; "
                   "'-': none, only the bias table)")
    p.add_argument("--bias", type=int, default=1000,
                   help="subjects of the bias table (default 1000; 0 skips it)")
    p.add_argument("--seeds", default="1",
                   help="comma list of cohort seeds (default 1). Each seed draws its own "
                   "cohorts for every cell, fitted on their own (with the --min-intervals "
                   "top-up each), and the table pools them: '--seeds 1,2' has twice the "
                   "intervals of '--seeds 1', and its seed-1 half is that run's. The by-group "
                   "cells take as many more cohorts; the bias table uses seed 8 (the first "
                   "seed + 7)")
    p.add_argument("--per-cohort", action="store_true",
                   help="fit each cohort (8 subjects; 24 in the cohorts-of-24 cells) as its "
                   "own calibrate run, as a lab fits its subjects (default: one run per cell, "
                   "whose fit-wide statistics, such as a held value's spread from the units "
                   "that identify it, then come from all its subjects)")
    p.add_argument("--intervals", choices=("profile", "wald"), default="profile",
                   help="interval method of the fits (default: profile, as calibrate)")
    p.add_argument("--groups", default="2,5,20",
                   help="group sizes of the by-group cells ('' skips them; default 2,5,20)")
    p.add_argument("--min-intervals", type=int, default=MIN_INTERVALS,
                   help=f"draw more subjects (up to {MAX_SUBJECTS}) until every parameter "
                   f"identified in >= {MIN_SHARE * 100:.0f}%% of them has this many intervals "
                   f"(default {MIN_INTERVALS}; 0: exactly --subjects)")
    return p.parse_args()


def noise_model(cell) -> NoiseModel:
    n = NoiseModel()
    kw = {}
    if cell["noise"] is not None:  # endpoint noise on every channel
        kw.update(endpoint_eye_sd_deg=cell["noise"], endpoint_mocap_sd_deg=cell["noise"])
    if cell["outliers"] is not None:
        kw.update(endpoint_outlier_prob=cell["outliers"])
    if cell["missing"] is not None:
        kw.update(endpoint_missing_prob=cell["missing"])
    return dataclasses.replace(n, **kw)


def cohort_table(cell, n_subjects, seed):
    """``n_subjects`` subjects in cohorts of ``cell["cohort"]`` (8; their own groups), as
    one table."""
    frames, truths, ids = [], [], []
    noise = noise_model(cell)
    size = cell["cohort"]
    for c in range(-(-n_subjects // size)):
        co = sample_cohort(seed * 1000 + c, size, cell["trials"], endpoints_only=True,
                           yaw_range_deg=(-cell["yaw"], cell["yaw"]), noise=noise)
        df = co.endpoints.copy()
        df["subject"] = [f"c{c:03d}-{s}" for s in df["subject"].astype(str)]
        df["group"] = [f"c{c:03d}-{g}" for g in df["group"].astype(str)]
        frames.append(df)
        t = truth_matrix(co, list(co.truth))
        truths.append(t)
        ids += [f"c{c:03d}-{s}" for s in co.truth]
    df = pd.concat(frames, ignore_index=True)
    if cell["eye_head"]:  # head-in-world, as an eye tracker + head tracker give it
        df["head_yaw_deg"] = df["head_yaw_deg"] + df["torso_yaw_deg"]
        df["head_pitch_deg"] = df["head_pitch_deg"] + df["torso_pitch_deg"]
        df = df.drop(columns=["torso_yaw_deg", "torso_pitch_deg"])
    truth = dict(zip(ids, np.concatenate(truths)))
    return df, truth


MIN_INTERVALS = 200
# a parameter that a tenth of a design's subjects identify (b3 at 40 trials with yaw +-60,
# 11-16%) needs about 2,000 subjects for 200 intervals; rarer ones are shown with their count
MAX_SUBJECTS = 2048
MIN_SHARE = 0.10


def run_cell(name, cell, n_subjects, seeds, intervals="profile", min_intervals=0,
             per_cohort=False):
    """Fit one cell for each seed in ``seeds`` (an int or a list), each on its own, and pool
    the results; with ``min_intervals``, each seed draws more subjects (up to MAX_SUBJECTS)
    until every parameter identified in at least MIN_SHARE of them has that many intervals."""
    seeds = [seeds] if isinstance(seeds, int) else list(seeds)
    parts = [_run_seed(name, cell, n_subjects, s, intervals, min_intervals, per_cohort)
             for s in seeds]
    out = {k: np.concatenate([p[k] for p in parts]) for k in ("ident", "hit", "z")}
    out["secs"] = sum(p["secs"] for p in parts)
    out["failed"] = sum(p["failed"] for p in parts)
    out["subjects"] = sum(p["subjects"] for p in parts)
    w = np.array([p["subjects"] for p in parts], dtype=float)
    out["inadequate"] = float(np.dot(w, [p["inadequate"] for p in parts]) / w.sum())
    out["converged"] = float(np.dot(w, [p["converged"] for p in parts]) / w.sum())
    return out


def _fit(df, name, cell, intervals, per_cohort):
    """Fit the cell's table as one calibrate run, or (``per_cohort``) each cohort as its
    own run, as a lab fits its own subjects; the per-cohort results are stacked."""
    if not per_cohort:
        clean, info = check_table(df, name, csv=False)
        return fit_share(clean, info=info, by="subject", pooling=cell["pooling"],
                         intervals=intervals)
    parts = []
    cohort = df["subject"].astype(str).str.split("-").str[0]
    for c in pd.unique(cohort):
        part = df[cohort == c].copy()
        for col in ("subject", "group"):
            part[col] = part[col].astype(str)
        clean, info = check_table(part, f"{name} {c}", csv=False)
        parts.append(fit_share(clean, info=info, by="subject", pooling=cell["pooling"],
                               intervals=intervals, pad_units=cell["cohort"],
                               pad_trials=cell["trials"]))
    stack = lambda key: np.concatenate([getattr(r, key) for r in parts])  # noqa: E731
    return argparse.Namespace(
        ids=[i for r in parts for i in r.ids], goodness=[g for r in parts for g in r.goodness],
        **{k: stack(k) for k in ("identified", "ci_low", "ci_high", "theta", "std", "failed",
                                 "converged")})


def _run_seed(name, cell, n_subjects, seed, intervals, min_intervals, per_cohort=False):
    while True:
        df, truth = cohort_table(cell, n_subjects, seed)
        t = time.perf_counter()
        r = _fit(df, name, cell, intervals, per_cohort)
        secs = time.perf_counter() - t
        n_id = r.identified.sum(axis=0)
        share = n_id / len(r.ids)
        short = (share >= MIN_SHARE) & (n_id < min_intervals)
        if not short.any() or n_subjects >= MAX_SUBJECTS:
            break
        need = int(np.ceil(1.1 * min_intervals / share[short].min()))
        size = cell["cohort"]
        n_subjects = min(MAX_SUBJECTS, -(-max(need, n_subjects + size) // size) * size)
    tm = np.array([truth[u] for u in r.ids])
    hit = (tm >= r.ci_low) & (tm <= r.ci_high)
    z = (r.theta - tm) / r.std
    inadequate = np.mean([g["verdict"] == "inadequate" for g in r.goodness])
    return dict(ident=r.identified, hit=hit, z=z, secs=secs, inadequate=inadequate,
                failed=int(np.sum(r.failed)), converged=float(np.mean(r.converged)),
                subjects=len(r.ids))


def _cell_names(text, known):
    """``--cells``: names separated by commas; a name that has commas of its own ("40
    trials, noise 3, 5% outliers") is read as the longest run of pieces that names a cell."""
    names, parts = [], [p.strip() for p in text.split(",")]
    i = 0
    while i < len(parts):
        for j in range(len(parts), i, -1):
            name = ", ".join(parts[i:j])
            if name in known:
                names.append(name)
                i = j
                break
        else:
            raise SystemExit(f"bench_coverage: --cells: no cell named {parts[i]!r} "
                             f"(cells: {'; '.join(known)})")
    return names


def main():
    args = _args()
    import jax

    seeds = [int(x) for x in args.seeds.split(",") if x.strip()]
    cells = {k: {**BASE, **v} for k, v in CELLS.items()}
    if args.cells == "-":
        cells = {}
    elif args.cells:
        cells = {k: cells[k] for k in _cell_names(args.cells, cells)}
    print(f"# bench_coverage ({'float64' if jax.config.jax_enable_x64 else 'float32'}, "
          f"{os.cpu_count()} CPUs, load {os.getloadavg()[0]:.1f} at the start; "
          f"{args.subjects} subjects per cell and seed; seeds {','.join(map(str, seeds))}"
          + ("; each cohort fitted on its own" if args.per_cohort else "") + ")")
    print("\n## Coverage of the 95% intervals (identified parameters; target 0.92-0.98)")
    print("| cell | " + " | ".join(NAMES) + " | min n | subjects | inadequate | s |")
    print("|---|" + "---|" * (len(NAMES) + 4))
    t_all = time.perf_counter()
    for name, cell in cells.items():
        res = run_cell(name, cell, args.subjects, seeds, args.intervals, args.min_intervals,
                       args.per_cohort)
        parts, ns = [], []
        for k in range(len(NAMES)):
            m = res["ident"][:, k]
            n = int(m.sum())
            if n == 0:
                parts.append("n.i.")
                continue
            cov = res["hit"][m, k].mean()
            flag = "" if 0.92 <= cov <= 0.98 else "*"
            parts.append(f"{cov:.3f}{flag} ({n})")
            ns.append(n)
        print(f"| {name} | " + " | ".join(parts) + f" | {min(ns) if ns else 0} | "
              f"{res['subjects']} | {res['inadequate']:.3f} | {res['secs']:.0f} |", flush=True)
    print(f"\n(* outside 0.92-0.98; (n) intervals; n.i.: not identified in any subject; "
          f"inadequate: share of units the goodness-of-fit check calls inadequate, all "
          f"false here; total {time.perf_counter() - t_all:.0f} s)")

    if args.two_target:
        import _two_target as tt

        print("\n## Two-target design, eye-range model: coverage of the 95% intervals "
              "(profile likelihood, as calibrate writes them; identified parameters; "
              "target 0.92-0.98)")
        print("| cell | " + " | ".join(tt.NAMES) + " | subjects | s |")
        print("|---|" + "---|" * (len(tt.NAMES) + 2))
        bias_rows = []
        for name, cell in tt.CELLS.items():
            if args.two_target_cells and name not in args.two_target_cells.split(";"):
                continue
            res = tt.run_cell(cell, args.two_target, seeds[0])
            row, bias = tt.table_rows(name, res)
            print(row, flush=True)
            bias_rows.append(bias)
        print("\nBias: mean (estimate - truth) / SE over the identified intervals "
              "(target |x| < 0.1), +- its Monte Carlo SE; in brackets the mean error over "
              "the SD of the errors")
        print("| cell | " + " | ".join(tt.NAMES) + " |")
        print("|---|" + "---|" * len(tt.NAMES))
        print("\n".join(bias_rows))

    sizes = [int(x) for x in args.groups.split(",") if x.strip()]
    if sizes:
        from bench_groups import run_cohorts

        # 4 population-mean intervals per cohort pair (2 groups x null/effect cohorts)
        # seed s takes cohorts (s - 1) * per ... s * per - 1, so seed 1's are those of
        # earlier single-seed runs and every seed's are its own
        per = -(-args.min_intervals // 4) if args.min_intervals else 50
        t = time.perf_counter()
        res = pd.concat([run_cohorts(sizes, {n: per for n in sizes}, log=lambda *a: None,
                                     first=(s - 1) * per) for s in seeds], ignore_index=True)
        m = res[res["row"] == "mean"]
        print("\n## By group: coverage of the population-mean 95% interval "
              "(`--by group` statistics; target 0.92-0.98)")
        print("| cell | " + " | ".join(NAMES) + " | min n |")
        print("|---|" + "---|" * (len(NAMES) + 1))
        for n in sizes:
            x = m[m["n"] == n]
            parts, ns = [], []
            for p in PARAM_LABELS:
                y = x[x["parameter"] == p]["covered"].dropna()
                if not len(y):
                    parts.append("n.i.")
                    continue
                flag = "" if 0.92 <= y.mean() <= 0.98 else "*"
                parts.append(f"{y.mean():.3f}{flag} ({len(y)})")
                ns.append(len(y))
            print(f"| by group, {n} subjects | " + " | ".join(parts) + f" | "
                  f"{min(ns) if ns else 0} |", flush=True)
        print(f"({time.perf_counter() - t:.0f} s; cohorts of benchmarks/bench_groups.py)")

    if args.bias:
        cell = {**BASE, "pooling": "none"}
        res = run_cell("bias", cell, args.bias, seeds[0] + 7, args.intervals)
        print(f"\n## Bias over {args.bias} subjects (CLI-default design, no pooling): "
              "mean error in standard errors (target |x| < 0.1)")
        print("| parameter | mean (est - truth) / SE | SE of that mean | sd of z | n | "
              "coverage (SE) |")
        print("|---|---|---|---|---|---|")
        for k, nm in enumerate(NAMES):
            m = res["ident"][:, k] & np.isfinite(res["z"][:, k])
            zk = res["z"][m, k]
            cov = res["hit"][m, k].mean()
            print(f"| {nm} | {zk.mean():+.3f} | {zk.std(ddof=1) / np.sqrt(len(zk)):.3f} | "
                  f"{zk.std(ddof=1):.2f} | {len(zk)} | {cov:.3f} "
                  f"({np.sqrt(cov * (1 - cov) / len(zk)):.3f}) |")
        print(f"(converged {res['converged']:.3f}, failed {res['failed']}, {res['secs']:.0f} s)")


if __name__ == "__main__":
    sys.exit(main())
