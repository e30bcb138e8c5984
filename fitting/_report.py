"""The calibration report: Markdown with PNG figures, readable on its own.

Figures (written by :func:`write_figures`, matplotlib Agg):

- ``share_yaw.png`` / ``share_pitch.png``: measured eye/head/torso angles
  against the target (fig. 5/6 of the paper), the fitted curves of up to four
  units and the paper's curves (dashed);
- ``residuals.png``: residuals against the target angle per channel;
- ``breakpoints.png``: per-subject breakpoints and weights by group, with the
  paper's values (subject level only);
- ``groups.png``: group estimates with 95% intervals (when there are groups);
- ``timecourse.png``: a measured gaze shift against the fitted transition
  model (when timing was fitted).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ._share_fit import PARAM_LABELS
from ._solver import CHANNELS, PAPER_THETA

_JOINT_COLOURS = {"eye": "tab:blue", "head": "tab:orange", "torso": "tab:green",
                  "root": "tab:purple"}
_UNIT_COLOURS = ("tab:blue", "tab:orange", "tab:green", "tab:red", "tab:purple", "tab:brown",
                 "tab:pink", "tab:olive", "tab:cyan", "#1a1a1a")
"""Distinct colours for the units with most trials (one per unit, at most 10); the rest
are drawn light grey and counted in the legend."""
_OTHER = "0.72"
_PAPER_STYLE = dict(color="k", ls="--", lw=1.0)
_AXIS_LABELS = ("b1 (deg)", "b2 (deg)", "b3 (deg)", "b4 (deg)", "c1 (deg)", "c2 (deg)",
                "alpha (eye share, 0-1)", "beta (head share, 0-1)")
_TITLES = ("b1: eye share starts to fall", "b2: eye share reaches 0", "b3: torso joins",
           "b4: root turns beyond", "c1: eye pitch share falls", "c2: eye pitch share 0",
           "alpha: eye weight", "beta: head weight")
_DPI = 100


def _figure(rows, cols, size, right):
    """A matplotlib Figure on the Agg canvas (no pyplot) with fixed margins; ``right``:
    inches kept free at the right for the figure legend."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=size, dpi=_DPI)
    FigureCanvasAgg(fig)
    axes = fig.subplots(rows, cols, squeeze=False)
    w, h = size
    fig.subplots_adjust(left=0.75 / w, right=1.0 - (right + 0.15) / w, bottom=0.75 / h,
                        top=1.0 - 0.45 / h, wspace=0.42 * 4.2 / (w / cols) if cols > 1 else 0.2,
                        hspace=0.55)
    return fig, axes


def _save(fig, path):
    from gazeshare.model import atomic_path

    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=_DPI, format="png", pil_kwargs={"compress_level": 3})


def _shown_units(result, k=4):
    order = np.argsort(-np.asarray(result.n_trials), kind="stable")
    return [result.ids[i] for i in order[:k]]


def _unit_word(result):
    return {"subject": "subject", "group": "group", "pooled": "unit"}[result.level]


def _colours(result):
    """unit -> colour for the (at most 10) units with most trials, in table order."""
    shown = set(_shown_units(result, len(_UNIT_COLOURS)))
    units = [u for u in result.ids if u in shown]
    return {u: _UNIT_COLOURS[i] for i, u in enumerate(units)}


def _legend(fig, handles, title=None):
    fig.legend(handles=handles, loc="upper right", bbox_to_anchor=(0.995, 0.97), fontsize=7,
               title=title, title_fontsize=7, frameon=False)


def _unit_handles(result, colours, marker=".", line=True, n_other=None):
    from matplotlib.lines import Line2D

    hs = [Line2D([], [], color=c, marker=marker, ms=6, ls="-" if line else "none", lw=1.2,
                 label=str(u)) for u, c in colours.items()]
    n_other = len(result.ids) - len(colours) if n_other is None else n_other
    if n_other > 0:
        hs.append(Line2D([], [], color=_OTHER, marker=marker, ms=6, ls="none",
                         label=f"other {_unit_word(result)}s ({n_other})"))
    return hs


def _paper_handle(label="paper's model"):
    from matplotlib.lines import Line2D

    return Line2D([], [], label=label, **_PAPER_STYLE)


def _points_by_colour(result, colours, x, y, ok):
    """Yield (colour, xs, ys, is_coloured): one artist per coloured unit, one for the rest."""
    others_x, others_y = [], []
    for ui, unit in enumerate(result.ids):
        m = ok[ui]
        if unit in colours:
            yield colours[unit], x[ui, m], y[ui, m], True
        elif m.any():
            others_x.append(x[ui, m])
            others_y.append(y[ui, m])
    if others_x:
        yield _OTHER, np.concatenate(others_x), np.concatenate(others_y), False


def _share_figure(result, axis, path):
    from gazeshare.model import share_angles

    units = result.units
    chans = ([0, 1, 2, 6] if axis == "yaw" else [3, 4, 5])
    ang = units.yaw if axis == "yaw" else units.pitch
    lim = 180.0 if axis == "yaw" else 90.0
    span = float(np.nanmax(np.abs(ang))) if ang.size else lim
    grid = np.linspace(-min(span, lim), min(span, lim), 361)
    zeros = np.zeros_like(grid)
    fig, axes = _figure(1, len(chans), (3.3 * len(chans) + 1.6, 3.4), right=1.6)
    colours = _colours(result)
    rows = np.arange(units.obs.shape[1])[None, :] < np.asarray(units.n_trials)[:, None]
    a = share_angles(grid, zeros) if axis == "yaw" else share_angles(zeros, grid)
    preds = {u: (result.predict(u, grid, zeros) if axis == "yaw"
                 else result.predict(u, zeros, grid)) for u in colours}
    for ax, c in zip(axes[0], chans):
        joint = CHANNELS[c].split("_")[0]
        ok = units.valid[..., c] & rows
        # offsets_deg is the mean of measured - model per channel: the tracker's zero
        y = units.obs[..., c] - result.offsets_deg[:, None, c]
        if not ok.any():
            ax.text(0.5, 0.5, "not measured\nin this table", ha="center", va="center",
                    transform=ax.transAxes, color="0.4")
        for col, xs, ys, coloured in _points_by_colour(result, colours, ang, y, ok):
            ax.plot(xs, ys, ".", ms=2.5 if coloured else 1.5, alpha=0.35 if coloured else 0.3,
                    color=col, zorder=2 if coloured else 1)
        for u, col in colours.items():
            ax.plot(grid, preds[u][:, c], "-", lw=1.3, color=col, zorder=3)
        paper = {0: a.eye_yaw_deg, 1: a.head_yaw_deg, 2: a.torso_yaw_deg, 3: a.eye_pitch_deg,
                 4: a.head_pitch_deg, 5: a.torso_pitch_deg, 6: a.root_yaw_deg}[c]
        if result.fold_torso and c in (1, 4):
            paper = paper + (a.torso_yaw_deg if c == 1 else a.torso_pitch_deg)
        ax.plot(grid, paper, zorder=4, **_PAPER_STYLE)
        name = f"{joint} {axis}"
        if result.fold_torso and c in (1, 4):
            name += " (+ torso)"
        ax.set_title(name, fontsize=10)
        ax.set_xlabel(f"target {axis} (deg)")
        ax.set_ylabel(f"{name} (deg)")
        ax.grid(alpha=0.3)
    _legend(fig, _unit_handles(result, colours) + [_paper_handle()],
            title=f"{_unit_word(result)}: dots measured\n(offsets removed),\nline fitted")
    _save(fig, path)


def _residual_figure(result, path):
    from matplotlib.lines import Line2D

    units = result.units
    resid = np.full(units.obs.shape, np.nan)
    for i, unit in enumerate(result.ids):
        pred = result.predict(unit, units.yaw[i], units.pitch[i], units.importance[i])
        resid[i] = units.obs[i] - result.offsets_deg[i] - pred
    colours = _colours(result)
    fig, axes = _figure(2, 4, (14.0, 6.0), right=0.0)
    for k, c in enumerate([0, 1, 2, 6, 3, 4, 5]):
        ax = axes.flat[k]
        axis = "yaw" if c in (0, 1, 2, 6) else "pitch"
        ang = units.yaw if axis == "yaw" else units.pitch
        r = resid[..., c]
        ok = np.isfinite(r)
        for col, xs, ys, coloured in _points_by_colour(result, colours, ang, r, ok):
            ax.plot(xs, ys, ".", ms=2 if coloured else 1.5, alpha=0.5 if coloured else 0.3,
                    color=col, zorder=2 if coloured else 1)
        ax.axhline(0, color="k", lw=0.8)
        name = CHANNELS[c].replace("_deg", "").replace("_", " ")
        ax.set_title(name, fontsize=10)
        ax.set_xlabel(f"target {axis} (deg)")
        ax.set_ylabel(f"{name}: measured - fit (deg)", fontsize=8)
        ax.grid(alpha=0.3)
        if ok.any():
            q = np.nanpercentile(np.abs(r[ok]), 99.5)
            ax.set_ylim(-max(q, 1.0) * 1.2, max(q, 1.0) * 1.2)
        else:
            ax.text(0.5, 0.5, "not measured\nin this table", ha="center", va="center",
                    transform=ax.transAxes, color="0.4")
    legend_ax = axes.flat[-1]
    legend_ax.axis("off")
    hs = _unit_handles(result, colours, line=False)
    hs.append(Line2D([], [], color="k", lw=0.8, label="zero (measured = fit)"))
    legend_ax.legend(handles=hs, loc="center", fontsize=7, frameon=False,
                     title=f"{_unit_word(result)} (dots: residuals,\nmeasured - fitted, "
                     "offsets removed)", title_fontsize=7)
    _save(fig, path)


def _breakpoint_figure(result, path):
    from matplotlib.lines import Line2D

    groups = [result.group_of.get(u, "") for u in result.ids]
    names = list(dict.fromkeys(groups))
    gi = np.array([names.index(g) for g in groups])
    colours = _colours(result)
    col = [colours.get(u, _OTHER) for u in result.ids]
    fig, axes = _figure(1, 8, (17.5, 3.8), right=1.5)
    rng = np.random.default_rng(0)  # jitter only, fixed
    x = gi + rng.uniform(-0.18, 0.18, len(gi))
    any_prior = False
    col = np.array(col, dtype=object)
    for k, ax in enumerate(axes[0]):
        ident = result.identified[:, k]
        # one artist for the bars and one for the points of each panel (cheap to draw)
        half = 1.96 * np.nan_to_num(result.std[:, k])
        ax.vlines(x[ident], (result.theta[:, k] - half)[ident],
                  (result.theta[:, k] + half)[ident], colors=list(col[ident]), lw=0.8)
        ax.scatter(x[ident], result.theta[ident, k], s=14, c=list(col[ident]), zorder=3)
        if (~ident).any():
            any_prior = True
            ax.plot(x[~ident], result.theta[~ident, k], "o", ms=4, mfc="none", mec="0.35",
                    mew=0.8)
        _style_parameter_axis(ax, k, names)
    hs = _unit_handles(result, colours, marker="o", line=False)
    hs.append(Line2D([], [], color="0.3", marker="o", ms=4, ls="-", lw=0.8,
                     label="estimate, 95% interval"))
    if any_prior:
        hs.append(Line2D([], [], color="0.35", marker="o", mfc="none", ms=4, ls="none",
                         label="not identified\n(prior value kept)"))
    hs.append(_paper_handle("paper's value"))
    _legend(fig, hs, title=f"{_unit_word(result)}")
    _save(fig, path)


def _style_parameter_axis(ax, k, names):
    """One parameter per panel: the paper's value dashed, one tick per group, y unit."""
    ax.axhline(PAPER_THETA[k], **_PAPER_STYLE)
    ax.set_xticks(range(len(names)))
    ax.set_xticklabels(names, rotation=45, fontsize=7)
    ax.set_xlim(-0.6, len(names) - 0.4)
    ax.set_title(_TITLES[k], fontsize=8)
    ax.set_ylabel(_AXIS_LABELS[k], fontsize=8)
    ax.set_xlabel("group", fontsize=8)
    ax.grid(alpha=0.3)


def _group_figure(group_table, path):
    from matplotlib.lines import Line2D

    names = list(dict.fromkeys(group_table["unit"]))
    fig, axes = _figure(1, 8, (17.5, 3.8), right=1.5)
    no_ci = False
    pos = {g: i for i, g in enumerate(names)}
    for k, ax in enumerate(axes[0]):
        rows = group_table[group_table["parameter"] == PARAM_LABELS[k]]
        rows = rows.drop_duplicates("unit")
        gx = rows["unit"].map(pos).to_numpy(float)
        y = rows["fitted"].to_numpy(float)
        lo = rows["ci95_low"].to_numpy(float)
        hi = rows["ci95_high"].to_numpy(float)
        ci = np.isfinite(lo) & np.isfinite(hi)
        ax.vlines(gx[ci], lo[ci], hi[ci], colors="tab:blue", lw=1.0)
        ax.plot(gx[ci], y[ci], "s", ms=5, color="tab:blue", zorder=3)
        if (~ci).any():
            no_ci = True
            ax.plot(gx[~ci], y[~ci], "s", ms=5, mfc="none", mec="tab:blue", zorder=3)
        _style_parameter_axis(ax, k, names)
    hs = [Line2D([], [], color="tab:blue", marker="s", ms=5, ls="-", lw=1,
                 label="group estimate,\n95% interval")]
    if no_ci:
        hs.append(Line2D([], [], color="tab:blue", marker="s", mfc="none", ms=5, ls="none",
                         label="no interval\n(see groups.csv)"))
    hs.append(_paper_handle("paper's value"))
    _legend(fig, hs)
    _save(fig, path)


def _timecourse_figure(result, path):
    from matplotlib.lines import Line2D

    timing = result.timing
    unit = next((u for u in _shown_units(result, len(result.ids)) if u in timing.example), None)
    if unit is None:
        return False
    ex = timing.example[unit]
    fig, axes = _figure(1, 2, (12.0, 3.9), right=1.4)
    for ax, chans, title in ((axes[0, 0], [0, 1, 2, 6], "yaw"), (axes[0, 1], [3, 4, 5], "pitch")):
        for c in chans:
            joint = CHANNELS[c].split("_")[0]
            m = np.isfinite(ex["measured"][:, c])
            if not m.any():
                continue
            ax.plot(ex["times"][m], ex["measured"][m, c], ".", ms=3, alpha=0.5,
                    color=_JOINT_COLOURS[joint])
            ax.plot(ex["times"], ex["model"][:, c], "-", lw=1.4, color=_JOINT_COLOURS[joint])
        gaze = np.nansum(ex["model"][:, chans], axis=1)
        ax.plot(ex["times"], gaze, "k:", lw=1)
        ax.set_title(f"{unit}: target {title} {ex['target'][0 if title == 'yaw' else 1]:.1f} deg",
                     fontsize=10)
        ax.set_xlabel("time from target onset (s)")
        ax.set_ylabel(f"{title} angle (deg)")
        ax.grid(alpha=0.3)
    hs = [Line2D([], [], color=_JOINT_COLOURS[j], marker=".", ms=6, lw=1.4, label=j)
          for j in ("eye", "head", "torso", "root")]
    hs.append(Line2D([], [], color="0.4", marker=".", ls="none", ms=6, label="dots: measured"))
    hs.append(Line2D([], [], color="0.4", lw=1.4, label="line: fitted model"))
    hs.append(Line2D([], [], color="k", ls=":", lw=1, label="gaze (model sum)"))
    _legend(fig, hs)
    _save(fig, path)
    return True


def write_figures(result, folder, *, group_table=None) -> list:
    """Write the report's figures into ``folder``; return their file names."""
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    names = []
    _share_figure(result, "yaw", folder / "share_yaw.png")
    names.append("share_yaw.png")
    if np.isfinite(result.units.obs[..., 3:6]).any():
        _share_figure(result, "pitch", folder / "share_pitch.png")
        names.append("share_pitch.png")
    _residual_figure(result, folder / "residuals.png")
    names.append("residuals.png")
    if result.level == "subject" and len(result.ids) > 1:
        _breakpoint_figure(result, folder / "breakpoints.png")
        names.append("breakpoints.png")
    if group_table is not None and len(set(group_table["unit"])) > 1:
        _group_figure(group_table, folder / "groups.png")
        names.append("groups.png")
    if result.timing is not None and _timecourse_figure(result, folder / "timecourse.png"):
        names.append("timecourse.png")
    return names


def _fmt(x, digits=3):
    if x is None or (isinstance(x, float) and not np.isfinite(x)):
        return "-"
    if isinstance(x, (bool, np.bool_)):
        return "yes" if x else "no"
    if isinstance(x, (int, np.integer)):
        return str(int(x))
    return f"{float(x):.{digits}g}" if abs(float(x)) < 1000 else f"{float(x):.0f}"


def _md_table(df, columns):
    lines = ["| " + " | ".join(columns) + " |", "|" + "---|" * len(columns)]
    for _, row in df.iterrows():
        lines.append("| " + " | ".join(_fmt(row[c]) if not isinstance(row[c], str) else row[c]
                                       for c in columns) + " |")
    return "\n".join(lines)


def _quality_lines(q) -> list:
    """Report lines for the importer's quality flags (``TableInfo.quality``)."""
    if not q:
        return []
    excl = q.get("exclude_flags") or []
    by = ", ".join(f"{f} {n}" for f, n in q.get("excluded_by_flag", {}).items()) or "none"
    lines = [f"- Importer trials: {q['trials']}; used: {q['used']}; left out: {q['excluded']} "
             f"(excluding flags: {', '.join(excl) if excl else 'none'}; trials left out "
             f"carrying each: {by})"]
    kept = q.get("kept_flags", {})
    if kept:
        lines.append("- Flags kept (used trials carrying each; they describe how far a trial "
                     "is from the paper's protocol, not a broken measurement): "
                     + ", ".join(f"{f} {n}" for f, n in sorted(kept.items())))
    per = q.get("per_subject", {})
    if len(per) > 1:
        lines.append("- Per subject (used / trials): " + ", ".join(
            f"{s} {v['used']}/{v['trials']}" for s, v in per.items()))
    if q.get("subjects_without_trials"):
        lines.append("- Subjects left out (no trial without an excluding flag): "
                     + ", ".join(q["subjects_without_trials"]))
    return lines


def synthetic_source(result):
    """Where a synthetic input came from (the embedded default cohort, or a folder written
    by ``gazeshare synth``, known by its manifest), or None for measured data."""
    import json

    info = result.info
    if info is not None and info.source.startswith("default cohort (synthetic"):
        return "the embedded default cohort"
    for f in result.inputs:
        for folder in (Path(f).parent, Path(f).parent.parent):
            man = folder / "manifest.json"
            try:
                if json.loads(man.read_text(encoding="utf-8")).get("format") == \
                        "gazeshare.synthetic_cohort":
                    return f"written by gazeshare synth in {folder}"
            except (OSError, ValueError, AttributeError):
                continue
    return None


def expectation(result) -> str:
    """One sentence on what the verdicts mean for this input (report and command line)."""
    src = synthetic_source(result)
    if src is not None:
        return (f"these subjects are synthetic ({src}): each was drawn from its group's "
                "distribution around the paper's values, with alpha and beta below the "
                "paper's 1 on purpose, so most *differ* from the paper by design; 'differs' "
                "compares them with the paper, not with the truth they were drawn from "
                "(truth/cohort.csv beside a synth table).")
    return ("'differs' compares each unit with the paper's values, which describe the "
            "paper's own subjects; people differ in how far they move eyes, head and torso, "
            "so a subject that differs is a finding about that subject, not an error.")


def _model_check_lines(result) -> list:
    """The goodness-of-fit verdicts, failed fits and why parameters are not identified."""
    out = ["", "## Does the paper's model describe the data?"]
    out.append("Each unit's residuals from the fitted exact model are compared, channel by "
               "channel, with those of a flexible share curve (isotonic or single-peaked share "
               "against |target|, cross-validated); *inadequate* means the model leaves more "
               "than measurement noise (docs/calibration.md).")
    out.append("")
    failed = result.failed if result.failed is not None else np.zeros(len(result.ids), bool)
    out.append("| unit | verdict | model residual (deg) | flexible-curve residual (deg) | "
               "reason |")
    out.append("|---|---|---|---|---|")
    for i, u in enumerate(result.ids):
        g = result.goodness[i] if result.goodness else {}
        verdict = "FIT FAILED" if failed[i] else g.get("verdict", "-")
        if verdict == "inadequate":
            verdict = "**inadequate**"
        out.append(f"| {u} | {verdict} | {_fmt(g.get('residual_scale_deg'))} | "
                   f"{_fmt(g.get('noise_deg'))} | {g.get('reason', '')} |")
    if failed.any():
        out.append("")
        out.append("Failed fits (no parameter file written): "
                   + ", ".join(str(u) for u, f in zip(result.ids, failed) if f))
    if result.reasons is not None:
        rows = [(u, PARAM_LABELS[k], result.reasons[i, k])
                for i, u in enumerate(result.ids) for k in range(len(PARAM_LABELS))
                if not result.identified[i, k] and result.reasons[i, k]]
        if rows:
            out.append("")
            out.append("Not identified by the unit's own data (held at the prior in the solve "
                       "unless the data reject that; no interval):")
            out.append("")
            out.append("| unit | parameter | reason |")
            out.append("|---|---|---|")
            for u, p, why in rows[:200]:
                out.append(f"| {u} | {p} | {why} |")
            if len(rows) > 200:
                out.append(f"\n({len(rows) - 200} more in validation.csv, column note)")
    if result.out_of_range is not None and result.out_of_range.any():
        out.append("")
        out.append("Estimates outside the plausible human range (reported as fitted, "
                   "flagged): " + ", ".join(
                       f"{u} {PARAM_LABELS[k]} = {_fmt(result.theta[i, k])}"
                       for i, u in enumerate(result.ids) for k in range(len(PARAM_LABELS))
                       if result.out_of_range[i, k]))
    return out


def report_markdown(result, validation, figures, *, group_stats=None, files=()) -> str:
    """The report text (Markdown); ``figures`` are names under ``figures/``."""
    info = result.info
    out = ["# gazeshare calibration report", ""]
    levels = {"pooled": "one parameter set for all subjects (pooled)",
              "subject": "one parameter set per subject", "group": "one parameter set per group"}
    out.append(f"- Level: {levels[result.level]}"
               + (", partial pooling toward each group" if result.pooling == "partial" else ""))
    out.append(f"- Units: {len(result.ids)}; trials used: {int(np.sum(result.n_trials))}")
    if info is not None:
        out.append(f"- Input: {info.source} ({info.kind}); measured joints: "
                   f"{', '.join(info.joints)}" + ("; root yaw measured" if info.has_root else ""))
        if info.dropped_rows:
            out.append(f"- Rows without finite target or any measured angle, left out: "
                       f"{info.dropped_rows}")
        if info.share_table:
            out.append(f"- Share fit from: {info.share_table}")
        if info.kind == "recordings":
            out.append("- Settled pose of each recorded trial: median of its last 0.3 s, "
                       "accepted when the median-based slope of every channel is below 10 "
                       f"deg/s; trials still moving at their end, left out: "
                       f"{info.unsettled_trials}")
        out.extend(_quality_lines(info.quality))
        from ._starts import report_lines as _start_lines

        out.extend(_start_lines(info.starts))
        if result.timing is not None:
            out.append(f"- Timing fit from: {info.timing_table or 'the recording table'}")
        elif info.timing_table:
            out.append("- Timing: not fitted (pass --timing to fit it from "
                       f"{info.timing_table})")
    for note in result.notes:
        out.append(f"- Note: {note}")
    n_bad = int((~result.converged).sum())
    method = "Levenberg-Marquardt (optimistix.least_squares with our damping and stopping rule)"
    out.append(f"- Solver: {method} on the smooth share model, annealed "
               f"over {', '.join(f'{t:g}' for t in result.options.temperatures_deg)} deg, "
               "then polished on the exact piecewise model (the reported optimum), "
               f"{result.options.loss} loss; units not converged (a Gauss-Newton step would still "
               f"lower the whitened loss by more than 0.01): {n_bad}")
    unc = (f"parametric bootstrap ({result.bootstrap} refits, percentile intervals)"
           if result.bootstrap else "Gauss-Newton covariance at the optimum")
    out.append(f"- Uncertainty: {unc}; a parameter this unit's data do not constrain is "
               "marked *not identified* (with the reason) and held at the prior in the solve "
               "(the paper's value, or the group's under partial pooling)")
    out.extend(_model_check_lines(result))
    out.append("")
    out.append("## Verdicts")
    counts = validation.groupby(["parameter", "verdict"]).size().unstack(fill_value=0)
    cols = [c for c in ("consistent", "differs", "not identified") if c in counts.columns]
    out.append("Units per parameter whose 95% interval contains the paper's value "
               "(*consistent*), excludes it (*differs*), or that cannot be estimated:")
    out.append("")
    out.append(f"What to expect: {expectation(result)}")
    out.append("")
    out.append("| parameter | " + " | ".join(cols) + " |")
    out.append("|---|" + "---|" * len(cols))
    for p, row in counts.iterrows():
        out.append(f"| {p} | " + " | ".join(str(int(row[c])) for c in cols) + " |")
    out.append("")
    out.append("## Share curves (paper fig. 5/6)")
    out.append("Dots: measured settled angles (channel offsets removed), one colour per "
               f"{_unit_word(result)} (the {len(_UNIT_COLOURS)} with most trials; the others "
               "grey); lines: their fitted curves in the same colour; black dashed: the "
               "paper's model.")
    for name in ("share_yaw.png", "share_pitch.png"):
        if name in figures:
            out.append(f"![{name}](figures/{name})")
    out.append("")
    out.append("## Residuals")
    rms = ", ".join(f"{u}: {r:.2f}" for u, r in list(zip(result.ids, result.rms_deg))[:12])
    out.append(f"RMS residual (deg): {rms}" + (" ..." if len(result.ids) > 12 else ""))
    out.append("")
    out.append("Estimated noise per channel (deg, first units): ")
    out.append("")
    out.append("| unit | " + " | ".join(c.replace("_deg", "") for c in CHANNELS) + " |")
    out.append("|---|" + "---|" * len(CHANNELS))
    for i, u in enumerate(result.ids[:12]):
        out.append(f"| {u} | " + " | ".join(
            _fmt(s) if result.units.valid[i, :, k].any() else "-"
            for k, s in enumerate(result.sigma_deg[i])) + " |")
    out.append("")
    out.append("![residuals](figures/residuals.png)")
    if "breakpoints.png" in figures:
        out.append("")
        out.append("## Per-subject parameters")
        out.append("Each point a subject (95% interval bars, colours as above), grouped; "
                   "open circles: not identified (the prior value kept); black dashed: the "
                   "paper.")
        out.append("![breakpoints](figures/breakpoints.png)")
    if group_stats is not None:
        from ._groups import report_lines

        out.append("")
        out.extend(report_lines(group_stats))
        if "groups.png" in figures:
            out.append("")
            out.append("![groups](figures/groups.png)")
    if result.timing is not None:
        out.append("")
        out.append("## Timing (transition model, sec. 3.3)")
        out.append("Fitted on whole time series with the trial onsets as nuisance parameters; "
                   "compared with the literature defaults (the paper gives none).")
        if "timecourse.png" in figures:
            out.append("")
            out.append("![timecourse](figures/timecourse.png)")
            out.append("Dots: measured; lines: the fitted model; dotted: model gaze.")
    out.append("")
    out.append("## Validation table")
    out.append("Also as `validation.csv`.")
    out.append("")
    show = validation if len(validation) <= 400 else validation.head(400)
    out.append(_md_table(show, ["unit", "parameter", "paper", "fitted", "ci95_low", "ci95_high",
                                "verdict"]))
    if len(validation) > 400:
        out.append(f"\n({len(validation) - 400} more rows in validation.csv)")
    if files:
        out.append("")
        out.append("## Files")
        for f in files:
            out.append(f"- `{f}`")
    out.append("")
    return "\n".join(out)
