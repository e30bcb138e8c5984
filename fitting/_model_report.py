"""The report's share-model section: which model the held-out trials chose per unit, the
eye-range estimates, and a figure of both models' curves over each unit's data with the
start-position effect (``share_models.png``)."""

from __future__ import annotations

from pathlib import Path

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
            "`(not identified)`: held, or not identified by the unit's data; "
            "`(file: x)`: fitted outside the parameter's range, the file holds x.", "",
            "| unit | " + " | ".join(labels) + " |", "|---|" + "---|" * len(labels)]
    for u, s in zip(result.ids, sels):
        f = s.eye_range
        cells = []
        beyond = beyond_reported(f)
        for k in range(len(labels)):
            v = _fmt(float(f.theta[k]))
            if k in beyond:
                v += f" (file: {_fmt(beyond[k][1])})"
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


def write_figure(result, folder) -> list:
    """Draw ``share_models.png`` into ``folder``; returns the file names written."""
    sels = getattr(result, "selection", None)
    if not sels:
        return []
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from ._eye_range_fit import _EYE_X as eye, predict_exact, unit_trials

    info = result.info
    trials = unit_trials(result.endpoints, result.level, result.ids, result.fold_torso,
                         bool(info.has_root) if info is not None else False)
    from matplotlib.lines import Line2D

    from ._draw import FONT_PT, WIDTH_IN

    n = min(len(sels), _MAX_PANELS)
    cols = min(n, 3)
    rows = -(-n // cols)
    cmap = plt.get_cmap("coolwarm")
    with plt.rc_context({"font.size": FONT_PT}):
        fig, axes = plt.subplots(rows, cols, figsize=(WIDTH_IN, 2.4 * rows + 1.0),
                                 squeeze=False, sharex=True, layout="constrained")
        for i in range(n):
            ax = axes[i // cols][i % cols]
            tr, s = trials[i], sels[i]
            ok = np.isfinite(tr.obs[:, eye])
            toward = tr.starts[:, 0] * np.sign(tr.yaw)
            sc = ax.scatter(np.abs(tr.yaw[ok]), (np.sign(tr.yaw) * tr.obs[:, eye])[ok], s=10,
                            c=toward[ok], cmap=cmap, vmin=-30, vmax=30, edgecolors="0.3",
                            linewidths=0.3, zorder=1)
            grid = np.linspace(0.5, max(np.max(np.abs(tr.yaw)), 1.0), 160)
            for start in _STARTS_SHOWN_DEG:
                g = _grid_trials(tr, grid, start)
                ax.plot(grid, predict_exact(s.eye_range.theta, g)[:, eye], "-",
                        color=_start_colour(cmap, start), lw=1.6, zorder=2)
            g0 = _grid_trials(tr, grid, 0.0)
            ax.plot(grid, predict_exact(s.paper.theta, g0)[:, eye], "k--", lw=1.2, zorder=3)
            ax.set_title(f"{result.ids[i]}: chosen {s.selected}", fontsize=FONT_PT)
            ax.grid(alpha=0.3)
        for j in range(n, rows * cols):
            axes[j // cols][j % cols].set_visible(False)
        for c in range(cols):  # the lowest panel drawn in each column
            axes[(n - 1 - c) // cols][c].set_xlabel("|shift| (deg)")
        fig.supylabel("eye change toward the target (deg)")
        fig.colorbar(sc, ax=axes, shrink=0.8, label="eye start toward the target (deg)")
        handles = [Line2D([], [], color=_start_colour(cmap, st), lw=1.6,
                          label=f"eye-range model, eye start {st:+g} deg")
                   for st in _STARTS_SHOWN_DEG]
        handles.append(Line2D([], [], color="k", ls="--", lw=1.2,
                              label="paper's model (eq. 3-8, no start)"))
        fig.legend(handles=handles, loc="outside lower center", ncols=2, frameon=False)
        Path(folder).mkdir(parents=True, exist_ok=True)
        fig.savefig(Path(folder) / FIGURE, dpi=150)
    plt.close(fig)
    return [FIGURE]


def _start_colour(cmap, start_deg):
    """The colour of the dots at this start, but a mid grey at 0, where the colour map's
    near-white would vanish against the page."""
    return "0.45" if start_deg == 0 else cmap((start_deg + 30) / 60)


def _grid_trials(tr, grid, eye_start):
    from ._eye_range_fit import Trials

    m = len(grid)
    starts = np.zeros((m, 3))
    starts[:, 0] = eye_start
    return Trials(grid, np.zeros(m), starts, np.ones(m), np.full((m, 7), np.nan),
                  np.array([""] * m), tr.fold_torso, tr.fold_root)
