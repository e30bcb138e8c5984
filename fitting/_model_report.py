"""The report's share-model section: which model the held-out trials chose per unit, the
eye-range estimates, and a figure of both models' curves over each unit's data with the
start-position effect (``share_models.png``)."""

from __future__ import annotations

import numpy as np

from . import _layout as L

FIGURE = "share_models.png"
_MAX_PANELS = 12
_STARTS_SHOWN_DEG = (-20.0, 0.0, 20.0)


def _fmt(x, digits=3):
    if x is None or (isinstance(x, float) and not np.isfinite(x)):
        return "-"
    return f"{x:.{digits}g}"


def report_lines(result, figures=()) -> list:
    """Markdown lines of the section (none when the comparison was not run)."""
    sels = getattr(result, "selection", None)
    if not sels:
        return []
    from ._eye_range_fit import HUBER_K, N_FOLDS, SELECT_Z

    out = ["", "## Share model: paper or eye-range, chosen on held-out trials",
           "Every unit is fitted twice, by the same fitter. One fit is the paper's eq. 3-8. "
           "The other is the eye-range model (docs/share-model.md): eq. 3-8 plus an eye-only "
           "range that moves with the eye's start, a head gain beyond it and the eye's motor "
           f"range. Both are scored by {N_FOLDS}-fold cross-validation, with folds interleaved "
           f"within blocks. The score is the Huber loss (k = {HUBER_K} sigma) of the whitened "
           "held-out residuals. The eye-range model is chosen when its held-out loss is lower "
           f"by more than {SELECT_Z:.3f} standard errors of the paired per-trial differences "
           "(one-sided 5%). The parameter file holds the chosen model, and its model check "
           "judges that model.", "",
           "| unit | chosen | z | held-out scale paper (deg) | held-out scale eye-range "
           "(deg) | verdict on the chosen model |", "|---|---|---|---|---|---|"]
    from ._eye_range_fit import beyond_reported, eye_range_interval, goodness

    for i, (u, s) in enumerate(zip(result.ids, sels)):
        g = goodness(result, i) or {}
        out.append(f"| {u} | **{s.selected}** | {s.z:.2f} | "
                   f"{_fmt(s.heldout['paper']['heldout_scale_deg'])} | "
                   f"{_fmt(s.heldout['eye_range']['heldout_scale_deg'])} | "
                   f"{g.get('verdict', '-')} |")
    labels = L.EYE_RANGE_LABELS
    out += ["", "Eye-range estimates. Where the unit's file holds the eye-range model, each "
            "has its 95% profile-likelihood interval; the other units' files hold the "
            "paper's model, and their eye-range fits are shown without one. "
            "`(not identified)`: held, or not identified by the unit's data; `(file: x)`: "
            "fitted outside the parameter's range (eye-range files), the file holds x.", "",
            "| unit | " + " | ".join(labels) + " |", "|---|" + "---|" * len(labels)]
    for u, s in zip(result.ids, sels):
        f = s.eye_range
        cells = []
        beyond = beyond_reported(f) if s.selected == "eye_range" else {}
        for k in range(len(labels)):
            v = _fmt(float(f.theta[k]))
            if k in beyond:  # enough digits to show it past the range
                v = f"{beyond[k][0]:.5g} (file: {_fmt(beyond[k][1])})"
            if not s.identified[k]:
                v += " (not identified)"
            elif f.lo is not None:
                lo, hi = eye_range_interval(s, k)
                v += f" [{_fmt(lo)}, {_fmt(hi)}]"
            cells.append(v)
        out.append(f"| {u} | " + " | ".join(cells) + " |")
    if FIGURE in figures:
        out += ["", "Eye change against the shift, per unit (first "
                f"{_MAX_PANELS}): dots, the measured trials, coloured by the eye's start "
                "toward the target; dashed, the paper's fit; solid, the eye-range fit at "
                "the eye starts " + ", ".join(f"{s:+g}" for s in _STARTS_SHOWN_DEG)
                + " deg (the start-position effect; the head takes the rest of the shift).",
                f"![share models](figures/{FIGURE})"]
    return out


def figure_data(result) -> dict | None:
    """The payload of ``share_models.png`` (plain arrays and labels, drawn by
    :func:`gazeshare.fitting._draw.render`, kind ``"share_models"``), or None when no
    model selection was made. Per panel (the first :data:`_MAX_PANELS` units): the
    measured eye change toward the target against ``|shift|``, each trial's eye start
    toward the target, and both fits' curves (the eye-range fit at the starts
    :data:`_STARTS_SHOWN_DEG`, the paper's with the eye at rest)."""
    sels = getattr(result, "selection", None)
    if not sels:
        return None
    from ._eye_range_fit import _EYE_X as eye, predict_exact, unit_trials

    info = result.info
    trials = unit_trials(result.units, result.endpoints, result.level,
                         bool(info.has_root) if info is not None else False)
    panels = []
    for i in range(min(len(sels), _MAX_PANELS)):
        tr, s = trials[i], sels[i]
        ok = np.isfinite(tr.obs[:, eye])
        grid = np.linspace(0.5, max(np.max(np.abs(tr.yaw)), 1.0), 160)
        panels.append({
            "x": np.abs(tr.yaw[ok]), "y": (np.sign(tr.yaw) * tr.obs[:, eye])[ok],
            "toward": (tr.starts[:, 0] * np.sign(tr.yaw))[ok], "grid": grid,
            "curves": [predict_exact(s.eye_range.theta, _grid_trials(tr, grid, st))[:, eye]
                       for st in _STARTS_SHOWN_DEG],
            "paper": predict_exact(s.paper.theta, _grid_trials(tr, grid, 0.0))[:, eye],
            "title": f"{result.ids[i]}: chosen {s.selected}"})
    return {"panels": panels, "starts": _STARTS_SHOWN_DEG}


def _grid_trials(tr, grid, eye_start):
    from ._eye_range_fit import Trials

    m = len(grid)
    starts = np.zeros((m, 3))
    starts[:, 0] = eye_start
    return Trials(grid, np.zeros(m), starts, np.ones(m), np.full((m, 7), np.nan),
                  np.array([""] * m), tr.fold_torso, tr.fold_root)
