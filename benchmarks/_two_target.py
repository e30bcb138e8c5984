"""Two-target coverage cells (the eye-range model): shared by bench_coverage.py and
bench_eye_range.py.

Each cell draws subjects from the eye-range population
(:class:`gazeshare.data_synthetic.EyeRangePopulation`) and runs the two-target design on
them (six blocks, A = 20 ... 150 deg, alternating shifts between +-A/2); each subject is
fitted with the eye-range model as ``gazeshare calibrate`` fits it
(:func:`gazeshare.fitting._eye_range_fit.fit_candidate` with the calibration's design and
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


def cohort_units(cell, n_subjects, seed, model="eye_range"):
    """(trials per unit, truth vectors) of one cell's cohort."""
    design = TwoTargetDesign(trials_per_block=cell["trials"], torso=cell["torso"])
    c = sample_two_target(seed, n_subjects, design, EyeRangePopulation(model=model))
    table, info = check_table(c.endpoints, "two-target cohort", csv=False)
    units = E.unit_trials(table, "subject", list(c.truth), info.fold_torso, info.has_root)
    return units, [truth_vector(c.truth[s]) for s in c.truth]


def run_cell(cell, n_subjects, seed):
    """Per subject: identified (12,), interval hit (12,), z = (est - truth) / SE (12,)."""
    t0 = time.perf_counter()
    units, truths = cohort_units(cell, n_subjects, seed)
    ident, hit, z = [], [], []
    for tr, truth in zip(units, truths):
        free, _, fixed, _ = E.design(tr)
        fit = E.fit_candidate(tr, free, fixed, E._EYE_RANGE_STARTS)
        ok = E.identified(fit, tr)
        h = L.Z95 * fit.std
        ident.append(ok)
        hit.append(np.abs(fit.theta - truth) <= h)
        z.append((fit.theta - truth) / fit.std)
    return {"ident": np.array(ident), "hit": np.array(hit), "z": np.array(z),
            "secs": time.perf_counter() - t0, "subjects": len(units)}


def table_rows(name, res) -> tuple:
    """(coverage row, bias row) of a cell, Markdown."""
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
        zk = res["z"][m, k]
        bias.append(f"{zk.mean():+.2f}" + ("" if abs(zk.mean()) < 0.1 else "*"))
    return (f"| {name} | " + " | ".join(cov) + f" | {res['subjects']} | {res['secs']:.0f} |",
            f"| {name} | " + " | ".join(bias) + " |")
