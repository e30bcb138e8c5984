"""Two-target coverage cells (the eye-range model): shared by bench_coverage.py and
bench_eye_range.py.

Each cell draws subjects from the eye-range population
(:class:`gazeshare.data_synthetic.EyeRangePopulation`) and runs the two-target design on
them (six blocks, A = 20 ... 150 deg, alternating shifts between +-A/2); each subject is
fitted with the eye-range model as ``gazeshare calibrate`` fits it
(:func:`gazeshare.fitting._eye_range_fit.fit_candidates` with the calibration's design and
starts), and every identified parameter's 95% interval is checked against the truth.
"""

from __future__ import annotations

import time

import numpy as np

from gazeshare.data_synthetic import EyeRangePopulation, TwoTargetDesign, sample_two_target
from gazeshare.data_synthetic._two_target import truth_vector
from gazeshare.fitting import _eye_range_fit as E
from gazeshare.fitting import _layout as L
from gazeshare.fitting import check_table

CELLS = {
    "two-target, 40/block, eye+head": dict(trials=40, torso=False),
    "two-target, 200/block, eye+head": dict(trials=200, torso=False),
    "two-target, 40/block, with torso": dict(trials=40, torso=True),
    "two-target, 200/block, with torso": dict(trials=200, torso=True),
}
NAMES = L.EYE_RANGE_LABELS


def cohort_table(cell, n_subjects, seed, model="eye_range"):
    """(checked endpoint table, its info, truth vectors by subject) of one cell's cohort."""
    design = TwoTargetDesign(trials_per_block=cell["trials"], torso=cell["torso"])
    c = sample_two_target(seed, n_subjects, design, EyeRangePopulation(model=model))
    table, info = check_table(c.endpoints, "two-target cohort", csv=False)
    return table, info, {s: truth_vector(t) for s, t in c.truth.items()}


def run_cell(cell, n_subjects, seed):
    """Per subject: identified (12,), interval hit (12,), z = (est - truth) / SE (12,), from
    the eye-range candidate of the calibration's model selection (every unit in one
    batched fit)."""
    t0 = time.perf_counter()
    table, info, truth = cohort_table(cell, n_subjects, seed)
    ids = list(truth)
    ud = E.units_of(table, "subject", ids, info.fold_torso)
    units = E.unit_trials(ud, table, "subject", info.has_root)
    des = E.designs(units)
    fits = E.with_profiles(ud, des, E.fit_candidates(ud, des)["eye_range"], range(len(ids)))
    ident, hit, z, err = [], [], [], []
    for tr, fit, s in zip(units, fits, ids):
        ident.append(E.identified(fit, tr))
        hit.append((fit.lo <= truth[s]) & (truth[s] <= fit.hi))
        z.append((fit.theta - truth[s]) / fit.std)
        err.append(fit.theta - truth[s])
    return {"ident": np.array(ident), "hit": np.array(hit), "z": np.array(z),
            "err": np.array(err), "secs": time.perf_counter() - t0, "subjects": len(units)}


def table_rows(name, res) -> tuple:
    """(coverage row, bias row) of a cell, Markdown. A bias cell is the mean z (estimate -
    truth over the unit's own SE) with its Monte Carlo standard error, then the mean error
    over the standard deviation of the errors (the standardized bias of simulation studies:
    it does not move where a unit's SE is smaller exactly when its error is negative)."""
    cov, bias = [], []
    for k in range(len(NAMES)):
        m = res["ident"][:, k] & np.isfinite(res["z"][:, k])
        n = int(m.sum())
        if not n:
            cov.append("n.i.")
            bias.append("n.i.")
            continue
        c = res["hit"][m, k].mean()
        cov.append(f"{c:.3f}{'' if 0.92 <= c <= 0.98 else '*'} ({n})")
        zk, ek = res["z"][m, k], res["err"][m, k]
        mc = zk.std() / np.sqrt(n)
        std_bias = ek.mean() / ek.std() if n > 1 and ek.std() > 0 else float("nan")
        bias.append(f"{zk.mean():+.2f}" + ("" if abs(zk.mean()) < 0.1 else "*")
                    + f" ±{mc:.2f} ({std_bias:+.2f})")
    return (f"| {name} | " + " | ".join(cov) + f" | {res['subjects']} | {res['secs']:.0f} |",
            f"| {name} | " + " | ".join(bias) + " |")
