"""The calibration report: Markdown with PNG figures, readable on its own.

Figures (written by :func:`write_figures`; drawn from plain payloads by
:mod:`gazeshare.fitting._draw`, matplotlib Agg):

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

from gazeshare.model import CHANNELS, PITCH_CHANNELS, YAW_CHANNELS, channel_index

from ._layout import PAPER_THETA, PARAM_LABELS

_UNIT_COLOURS = ("tab:blue", "tab:orange", "tab:green", "tab:red", "tab:purple", "tab:brown",
                 "tab:pink", "tab:olive", "tab:cyan", "#1a1a1a")
"""Distinct colours for the units with most trials (one per unit, at most 10); the rest
are drawn light grey and counted in the legend."""
_OTHER = "0.72"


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


def _legend_units(result, colours):
    """The unit entries of a figure legend (see :func:`gazeshare.fitting._draw._unit_handles`)."""
    return {"units": [(str(u), c) for u, c in colours.items()],
            "n_other": len(result.ids) - len(colours), "word": _unit_word(result)}


def _points_by_colour(result, colours, x, y, ok):
    """[(colour, xs, ys, is_coloured)]: one artist per coloured unit, one for the rest."""
    out, others_x, others_y = [], [], []
    for ui, unit in enumerate(result.ids):
        m = ok[ui]
        if unit in colours:
            out.append((colours[unit], x[ui, m], y[ui, m], True))
        elif m.any():
            others_x.append(x[ui, m])
            others_y.append(y[ui, m])
    if others_x:
        out.append((_OTHER, np.concatenate(others_x), np.concatenate(others_y), False))
    return out


# Each figure: a payload of arrays and labels (here, from the fit), drawn by
# gazeshare.fitting._draw (in this process or in a figure worker).

def _share_data(result, axis):
    from gazeshare.model import share_angles

    units = result.units
    chans = channel_index(*(YAW_CHANNELS if axis == "yaw" else PITCH_CHANNELS))
    ang = units.yaw if axis == "yaw" else units.pitch
    lim = 180.0 if axis == "yaw" else 90.0
    span = float(np.nanmax(np.abs(ang))) if ang.size else lim
    grid = np.linspace(-min(span, lim), min(span, lim), 361)
    zeros = np.zeros_like(grid)
    colours = _colours(result)
    rows = np.arange(units.obs.shape[1])[None, :] < np.asarray(units.n_trials)[:, None]
    a = share_angles(grid, zeros) if axis == "yaw" else share_angles(zeros, grid)
    preds = {u: (result.predict(u, grid, zeros) if axis == "yaw"
                 else result.predict(u, zeros, grid)) for u in colours}
    panels = []
    for c in chans:
        joint = CHANNELS[c].split("_")[0]
        ok = units.valid[..., c] & rows
        # offsets_deg is the mean of measured - model per channel: the tracker's zero
        y = units.obs[..., c] - result.offsets_deg[:, None, c]
        paper = a[c]  # ShareAngles are in CHANNELS order
        folded = result.fold_torso and joint == "head"
        if folded:
            paper = paper + a[CHANNELS.index(CHANNELS[c].replace("head_", "torso_"))]
        name = f"{joint} {axis}"
        if folded:
            name += " (+ torso)"
        panels.append({"measured": bool(ok.any()),
                       "points": _points_by_colour(result, colours, ang, y, ok),
                       "lines": [(col, preds[u][:, c]) for u, col in colours.items()],
                       "paper": paper, "name": name})
    from ._draw import share_size

    return {"axis": axis, "grid": grid, "size": share_size(len(chans)),
            "panels": panels, "legend": _legend_units(result, colours)}


def _residual_data(result):
    units = result.units
    resid = np.full(units.obs.shape, np.nan)
    for i, unit in enumerate(result.ids):
        pred = result.predict(unit, units.yaw[i], units.pitch[i], units.importance[i])
        resid[i] = units.obs[i] - result.offsets_deg[i] - pred
    colours = _colours(result)
    panels = []
    for c in channel_index(*YAW_CHANNELS, *PITCH_CHANNELS):
        axis = "yaw" if CHANNELS[c] in YAW_CHANNELS else "pitch"
        ang = units.yaw if axis == "yaw" else units.pitch
        r = resid[..., c]
        ok = np.isfinite(r)
        ylim = None
        if ok.any():
            q = np.nanpercentile(np.abs(r[ok]), 99.5)
            ylim = (-max(q, 1.0) * 1.2, max(q, 1.0) * 1.2)
        panels.append({"points": _points_by_colour(result, colours, ang, r, ok), "axis": axis,
                       "name": CHANNELS[c].replace("_deg", "").replace("_", " "),
                       "ylim": ylim})
    return {"panels": panels, "legend": _legend_units(result, colours)}


def _breakpoint_data(result):
    groups = [result.group_of.get(u, "") for u in result.ids]
    names = list(dict.fromkeys(groups))
    gi = np.array([names.index(g) for g in groups])
    colours = _colours(result)
    rng = np.random.default_rng(0)  # jitter only, fixed
    return {"x": gi + rng.uniform(-0.18, 0.18, len(gi)), "names": names,
            "colours": np.array([colours.get(u, _OTHER) for u in result.ids], dtype=object),
            "theta": np.asarray(result.theta), "std": np.asarray(result.std),
            "ci_low": np.asarray(result.ci_low), "ci_high": np.asarray(result.ci_high),
            "identified": np.asarray(result.identified), "paper": list(map(float, PAPER_THETA)),
            "legend": _legend_units(result, colours)}


def _group_data(group_table):
    names = list(dict.fromkeys(group_table["unit"]))
    pos = {g: i for i, g in enumerate(names)}
    panels = []
    for k in range(len(PARAM_LABELS)):
        rows = group_table[group_table["parameter"] == PARAM_LABELS[k]]
        rows = rows.drop_duplicates("unit")
        panels.append((rows["unit"].map(pos).to_numpy(float), rows["fitted"].to_numpy(float),
                       rows["ci95_low"].to_numpy(float), rows["ci95_high"].to_numpy(float)))
    return {"names": names, "panels": panels, "paper": list(map(float, PAPER_THETA))}


def _timecourse_data(result):
    timing = result.timing
    unit = next((u for u in _shown_units(result, len(result.ids)) if u in timing.example), None)
    if unit is None:
        return None
    ex = timing.example[unit]
    return {"unit": str(unit), "channels": list(CHANNELS),
            "example": {k: np.asarray(ex[k]) for k in ("times", "measured", "model", "target")}}


def figure_payloads(result, *, group_table=None, which=None) -> list:
    """[(file name, kind, payload)] of the report's figures, in the report's order.

    ``which``: restrict to these file names (the others are not computed)."""
    want = (lambda name: True) if which is None else (lambda name: name in which)
    out = []
    if want("share_yaw.png"):
        out.append(("share_yaw.png", "share", _share_data(result, "yaw")))
    if want("share_pitch.png") and np.isfinite(
            result.units.obs[..., channel_index(*PITCH_CHANNELS)]).any():
        out.append(("share_pitch.png", "share", _share_data(result, "pitch")))
    if want("residuals.png"):
        out.append(("residuals.png", "residuals", _residual_data(result)))
    if want("breakpoints.png") and result.level == "subject" and len(result.ids) > 1:
        out.append(("breakpoints.png", "breakpoints", _breakpoint_data(result)))
    if want("groups.png") and group_table is not None and len(set(group_table["unit"])) > 1:
        out.append(("groups.png", "groups", _group_data(group_table)))
    if want("timecourse.png") and result.timing is not None:
        d = _timecourse_data(result)
        if d is not None:
            out.append(("timecourse.png", "timecourse", d))
    return out


_ORDER = ("share_yaw.png", "share_pitch.png", "residuals.png", "breakpoints.png", "groups.png",
          "timecourse.png")
FIT_FIGURES = _ORDER[:4]
"""The figures drawn from the share fit alone (no group statistics, no timing): a figure
worker can start on them as soon as the fit is done."""


def write_figures(result, folder, *, group_table=None, worker=None) -> list:
    """Write the report's figures into ``folder``; return their file names.

    ``worker``: an optional figure worker (:class:`gazeshare.cli._figure_worker.FigureWorker`)
    that draws them in another process; figures it already holds (``worker.submitted``)
    are taken from it, the rest are sent to it. Without one they are drawn here. The
    files are the same either way (the same drawing code, :mod:`._draw`)."""
    from . import _draw
    from gazeshare._io import atomic_write_bytes

    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    if worker is None:
        names = []
        for name, kind, data in figure_payloads(result, group_table=group_table):
            _draw._save(_draw.render(kind, data), folder / name)
            names.append(name)
        return names
    names = [name for name in FIT_FIGURES if name in worker.submitted]
    rest = [name for name in _ORDER if name not in names]
    for name, kind, data in figure_payloads(result, group_table=group_table, which=set(rest)):
        worker.submit(name, kind, data)
        names.append(name)
    names.sort(key=_ORDER.index)
    for name in names:
        atomic_write_bytes(folder / name, worker.fetch(name))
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
            out.append("Not identified by the unit's own data (held in the solve, at the prior "
                       "or its posterior mean, unless the data reject that; no interval):")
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
        for e in info.empty:
            where = f"Block {e['block']} of {e['source']}" if e["block"] else e["source"]
            out.append(f"- {where}: no trial left, all {e['trials']} left out ({e['reason']}); "
                       "the other tables and blocks are fitted")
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
    if result.bootstrap:
        unc = f"parametric bootstrap ({result.bootstrap} refits, percentile intervals)"
    elif getattr(result, "profile", None) is not None:
        unc = ("95% profile-likelihood intervals (each parameter fixed on a grid, the others "
               "refitted; the robust likelihood ratio's signed root against Student's t with "
               "the degrees of freedom of the noise estimates behind it), widened by what the "
               "held parameters leave uncertain")
    else:
        unc = ("Gauss-Newton covariance at the optimum (Student's t with the degrees of "
               "freedom of the noise estimates behind it), widened by what the held "
               "parameters leave uncertain")
    out.append(f"- Uncertainty: {unc}; a parameter this unit's data do not constrain is "
               "marked *not identified* (with the reason) and held in the solve: at the prior "
               "(the paper's value, or the group's under partial pooling), or where this "
               "unit's data resolve it, at its posterior mean given them and that prior; one "
               "whose value rests on held parameters more than on the data keeps its fitted "
               "value, flagged, without an interval")
    out.extend(_model_check_lines(result))
    from ._model_report import report_lines as _share_model_lines

    out.extend(_share_model_lines(result, figures))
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
                   "open circles: not identified (held at the prior, or fitted without an "
                   "interval); black dashed: the paper.")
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
