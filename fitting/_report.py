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
from ._model_report import FIGURE as MODEL_FIGURE
from ._model_report import figure_data as model_figure_data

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
    from ._groups import _ordered_groups

    groups = [result.group_of.get(u, "") for u in result.ids]
    names = _ordered_groups(result, groups)  # groups.csv's order, so every figure agrees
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
    if want(MODEL_FIGURE):
        d = model_figure_data(result)
        if d is not None:
            out.append((MODEL_FIGURE, "share_models", d))
    return out


_ORDER = ("share_yaw.png", "share_pitch.png", "residuals.png", "breakpoints.png", "groups.png",
          "timecourse.png", MODEL_FIGURE)
FIT_FIGURES = _ORDER[:4]
"""The figures drawn from the share fit alone (no group statistics, no timing): a
``render`` callable gets them as soon as the fit is done (:func:`render_figures`)."""


def _draw_here(name, kind, data):
    """The default ``render``: the figure drawn in this process when its PNG is asked for."""
    from . import _draw

    return lambda: _draw.png_bytes(_draw.render(kind, data))


def render_figures(result, render=None, *, which=None, group_table=None) -> tuple:
    """``(name, get_png)`` of each of the report's figures (of ``which``; default all).

    ``render``: a callable ``render(name, kind, data) -> get_png``, called once per figure
    with its file name, its kind and its drawing payload (:func:`figure_payloads`; what
    :func:`gazeshare.fitting._draw.render` draws) as soon as the payload is known; it
    returns a callable without arguments that gives the figure's PNG bytes, called once,
    when the file is written. It may draw elsewhere meanwhile (the command line's figure
    worker draws in other processes) but must give the bytes :mod:`._draw` draws. None:
    drawn in this process, when the PNG is asked for."""
    render = render or _draw_here
    return tuple((name, render(name, kind, data)) for name, kind, data in
                 figure_payloads(result, group_table=group_table, which=which))


def write_figures(result, folder, *, group_table=None, render=None) -> list:
    """Write the report's figures into ``folder``; return their file names.

    Figures already handed to a ``render`` callable (``result.started_figures``:
    :func:`gazeshare.fitting.calibrate` starts the share fit's right after it) are taken
    from there; the others go to ``render`` now (:func:`render_figures`; None: drawn
    here). The files are the same either way (the same drawing code, :mod:`._draw`)."""
    from gazeshare._io import atomic_write_bytes

    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    pending = dict(getattr(result, "started_figures", ()) or ())
    rest = {name for name in _ORDER if name not in pending}
    pending.update(render_figures(result, render, which=rest, group_table=group_table))
    names = sorted(pending, key=_ORDER.index)
    for name in names:
        atomic_write_bytes(folder / name, pending[name]())
    return names


def _fmt(x, digits=3):
    if x is None or (isinstance(x, float) and not np.isfinite(x)):
        return "-"
    if isinstance(x, (bool, np.bool_)):
        return "yes" if x else "no"
    if isinstance(x, (int, np.integer)):
        return str(int(x))
    return f"{float(x):.{digits}g}" if abs(float(x)) < 1000 else f"{float(x):.0f}"


def _cell(text) -> str:
    """Text for a Markdown table cell (a bar would end the cell)."""
    return str(text).replace("|", "\\|")


def _quality_lines(q) -> list:
    """Report lines for the importer's quality flags (``TableInfo.quality``)."""
    if not q:
        return []
    excl = q.get("exclude_flags") or []
    by = ", ".join(f"{f} {n}" for f, n in q.get("excluded_by_flag", {}).items()) or "none"
    lines = [f"- Importer trials: {q['trials']}; used: {q['used']}; left out: {q['excluded']}. "
             f"Excluding flags: {', '.join(excl) if excl else 'none'}. Trials left out "
             f"carrying each: {by}."]
    kept = q.get("kept_flags", {})
    if kept:
        lines.append("- Flags kept, with the used trials carrying each: "
                     + ", ".join(f"{f} {n}" for f, n in sorted(kept.items()))
                     + ". They say how far a trial is from the paper's protocol, not that it "
                     "is broken.")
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
    from ._truth import is_default_cohort, synth_folder

    if is_default_cohort(result.info):
        return "the embedded default cohort"
    folder = synth_folder(result.inputs)
    return None if folder is None else f"written by gazeshare synth in {folder}"


def expectation(result) -> str:
    """What the verdicts against the paper mean for this input (report and command line)."""
    src = synthetic_source(result)
    if src is not None:
        return (f"These subjects are synthetic ({src}). They were drawn around the paper's "
                "values, with alpha and beta below 1 on purpose, so most *differ* from the "
                "paper by design. Their truth is the test (see *Truth*).")
    return ("*Differs* compares a unit with the paper's values, which describe the paper's "
            "own subjects. People differ in how far they move eyes, head and torso, so a "
            "unit that differs is a finding about that unit, not an error.")


_REFERENCE = {"paper": "paper", "literature default": "literature default"}


def _share_rows(validation):
    return validation[validation["reference_source"] == "paper"]


def _timing_rows(validation):
    return validation[validation["reference_source"] != "paper"]


def _parameter_table(rows, truth, reference) -> list:
    """One row per parameter: the reference, median and range of the fits over the units,
    the verdict counts, and (with truth) how many intervals cover the truth."""
    cols = ["parameter", reference, "median fit", "range over units", "consistent", "differs",
            "not identified"] + (["truth covered"] if truth is not None else [])
    out = ["| " + " | ".join(cols) + " |", "|" + "---|" * len(cols)]
    cover = {}
    if truth is not None:
        from ._truth import coverage

        cover = {r["parameter"]: r for _, r in coverage(truth).iterrows()}
    for p, g in rows.groupby("parameter", sort=False):
        fit = g.loc[g["identified"].astype(bool), "fitted"].to_numpy(float)
        counts = g["verdict"].value_counts()
        cells = [p, _fmt(float(g["reference"].iloc[0])),
                 _fmt(float(np.median(fit))) if fit.size else "-",
                 f"{_fmt(float(fit.min()))} to {_fmt(float(fit.max()))}" if fit.size else "-",
                 str(int(counts.get("consistent", 0))), str(int(counts.get("differs", 0))),
                 str(int(counts.get("not identified", 0)))]
        if truth is not None:
            c = cover.get(p)
            cells.append(f"{c['covered']} of {c['intervals']}" if c is not None else "-")
        out.append("| " + " | ".join(cells) + " |")
    return out


def _shape(reason: str) -> str:
    """A reason with its numbers taken out, so that reasons of one kind count together."""
    import re

    return re.sub(r"[-+]?\d[\d.,e+-]*", "#", reason)


def _not_identified(validation):
    """(count, total, the commonest reason with an example) over unit-parameter pairs."""
    ni = validation[validation["verdict"] == "not identified"]
    if not len(ni):
        return 0, len(validation), ""
    notes = ni["note"].fillna("").astype(str)
    notes = notes.where(notes != "", "no reason recorded")
    shapes = notes.map(_shape)
    top = shapes.value_counts().index[0]
    example = notes[shapes == top].iloc[0]
    return len(ni), len(validation), example


def _direction_lines(rows, reference_word) -> list:
    """The parameters where most units differ from the reference, largest first."""
    found = []
    for p, g in rows.groupby("parameter", sort=False):
        d = g[g["verdict"] == "differs"]
        if len(d) * 2 <= len(g):
            continue
        ref = float(g["reference"].iloc[0])
        med = float(np.median(d["fitted"].to_numpy(float)))
        rel = abs(med - ref) / max(abs(ref), 1e-9)
        found.append((rel, f"{p} {'lower' if med < ref else 'higher'} ({_fmt(med)} against "
                           f"{_fmt(ref)}, {len(d)} of {len(g)})"))
    found.sort(key=lambda x: -x[0])
    if not found:
        return [f"- Against the {reference_word}: no parameter differs in most units."]
    words = [f for _, f in found]
    lines, chunk = [], []
    for w in words:  # a few parameters per line keeps every sentence short
        chunk.append(w)
        if len(chunk) == 3:
            lines.append(chunk)
            chunk = []
    if chunk:
        lines.append(chunk)
    head = f"- Most units differ from the {reference_word} in"
    return [f"{head if k == 0 else '- Also'}: " + "; ".join(c) + "." for k, c in
            enumerate(lines[:2])]


def _chosen_check(result, i) -> dict:
    """Unit ``i``'s model check of the share model its file holds."""
    from ._eye_range_fit import goodness

    return goodness(result, i) or {}


def _eye_range_units(result) -> int:
    return sum(s.selected == "eye_range" for s in (getattr(result, "selection", None) or ()))


def _adequacy_line(result, n, word) -> str:
    """How many units the share model in their files describes (without the final stop)."""
    chosen = [_chosen_check(result, i).get("verdict") for i in range(n)]
    line = f"- The share model is adequate for {chosen.count('adequate')} of {n} {word}s"
    m = _eye_range_units(result)
    if not m:
        return line
    paper = [x.get("verdict") for x in (result.goodness or [])]
    return (f"- The share model in the files (the eye-range model for {m} of {n} {word}s) is "
            f"adequate for {chosen.count('adequate')} of them; the paper's model alone for "
            f"{paper.count('adequate')}")


def summary_lines(result, validation, truth=None) -> list:
    """The report's opening summary (at most 10 lines)."""
    from ._truth import input_truth

    n = len(result.ids)
    word = _unit_word(result)
    info = result.info
    levels = {"pooled": "one parameter set for all subjects", "subject": "one set per subject",
              "group": "one set per group"}
    src = f" from {info.source}" if info is not None else ""
    out = [f"- Fitted: {n} {word}{'s' if n != 1 else ''}, {levels[result.level]}"
           f"{' (partial pooling)' if result.pooling == 'partial' else ''}, "
           f"{int(np.sum(result.n_trials))} trials{src}."]
    if result.timing is not None:
        tv = [result.timing.verdict(i)["verdict"] for i in range(len(result.timing.ids))]
        out.append(f"- Timing fitted for {len(result.timing.ids)} {word}s; the transition model "
                   f"is adequate for {tv.count('adequate')} of them.")
    else:
        note = getattr(result.info, "timing_note", "") or "not requested"
        out.append(f"- Timing not fitted: {note}.")
    failed = int(np.sum(result.failed)) if result.failed is not None else 0
    out.append(_adequacy_line(result, n, word)
               + (f"; {failed} fits failed." if failed else "."))
    out.extend(_direction_lines(_share_rows(validation), "paper"))
    if truth is not None:
        c = truth["covered"].dropna()
        out.append(f"- Against the truth: {int(c.sum())} of {len(c)} 95% intervals cover it "
                   f"({c.mean():.0%}); per parameter below, per unit in `truth.csv`.")
    elif result.level != "subject" and input_truth(result) is not None:
        out.append(f"- The input knows each subject's truth, but a {result.level} fit has no "
                   "per-subject values to compare with it (fit --by subject).")
    k, total, why = _not_identified(validation)
    if k:
        out.append(f"- Not identified: {k} of {total} {word}-parameter pairs. Commonest "
                   f"reason: {why.split(';')[0]}.")
    out.append(f"- {expectation(result).split('. ')[0]}.")
    return out[:10]


def _method_lines(result) -> list:
    """How the data were read and fitted (short sentences, one topic per bullet)."""
    info = result.info
    out = []
    if info is not None:
        out.append(f"- Input: {info.source} ({info.kind}).")
        out.append(_joints_line(info))
        if info.dropped_rows:
            out.append(f"- Rows left out (no finite target or measured angle): "
                       f"{info.dropped_rows}.")
        if info.share_table:
            out.append(f"- Share fit from: {info.share_table}.")
        if info.kind == "recordings":
            out.append("- Settled pose of a recorded trial: the median of its last 0.3 s. "
                       "A trial is kept when every channel's slope there is below 10 deg/s. "
                       f"Trials still moving at their end, left out: {info.unsettled_trials}.")
        out.extend(_quality_lines(info.quality))
        from ._starts import report_lines as _start_lines

        out.extend(_start_lines(info.starts))
        for e in info.empty:
            where = f"Block {e['block']} of {e['source']}" if e["block"] else e["source"]
            out.append(f"- {where}: no trial left, all {e['trials']} left out ({e['reason']}). "
                       "The other tables and blocks are fitted.")
        if result.timing is not None:
            out.append(f"- Timing fit from: {info.timing_table or 'the recording table'}.")
    for note in result.notes:
        out.append(f"- Note: {note}.")
    n_bad = int((~result.converged).sum())
    out.append("- Solver: Levenberg-Marquardt (optimistix.least_squares, our damping and "
               "stopping rule) on the smooth share model, annealed over "
               f"{', '.join(f'{t:g}' for t in result.options.temperatures_deg)} deg. "
               f"It is polished on the exact piecewise model, {result.options.loss} loss. "
               f"Units not converged: {n_bad}.")
    if result.bootstrap:
        unc = f"parametric bootstrap, {result.bootstrap} refits, percentile intervals"
    elif getattr(result, "profile", None) is not None:
        unc = "95% profile-likelihood intervals (robust likelihood ratio against Student's t)"
    else:
        unc = "Gauss-Newton covariance at the optimum, against Student's t"
    out.append(f"- Uncertainty: {unc}. Intervals are widened by what the held parameters "
               "leave uncertain.")
    out.append("- *Not identified*: the unit's own data do not constrain the parameter. It is "
               "held in the solve at its prior, or at its posterior mean where the data "
               "resolve it, and gets no interval.")
    return out


def _joints_line(info) -> str:
    """The measured joints, said per axis where only one is measured."""
    parts = []
    for j in info.joints:
        axes = info.axes.get(j, ()) if isinstance(info.axes, dict) else ()
        parts.append(j if not axes or len(axes) > 1 else f"{j} ({axes[0]} only)")
    line = f"- Measured joints: {', '.join(parts) if parts else 'none'}"
    line += "; root yaw measured." if info.has_root else "."
    missing = missing_joint_columns(info)
    if missing:
        line += f" Missing: {', '.join(missing)}."
    return line


def missing_joint_columns(info) -> list:
    """The angle columns of measured joints that a table lacks where another joint has that
    axis (a head with pitch but no yaw beside an eye with both): the CLI warns once on these.
    A joint with no column at all (no torso, no eye tracker) is a design the notes explain."""
    axes = info.axes if isinstance(info.axes, dict) else {}
    union = {a for j in info.joints for a in axes.get(j, ())}
    return [f"{j}_{a}_deg" for j in info.joints for a in ("yaw", "pitch")
            if a in union and a not in axes.get(j, ())]


def _model_check_lines(result) -> list:
    """The goodness-of-fit verdicts of the share model and, if fitted, the timing model."""
    out = ["", "## Does the model describe the data?"]
    sels = getattr(result, "selection", None) if _eye_range_units(result) else None
    out.append("Share model: each unit's residuals are compared with those of a flexible share "
               "curve (isotonic or single-peaked, cross-validated). *Inadequate* means the "
               "model leaves more than measurement noise."
               + (" Each unit is judged with the model its file holds (*model*); the "
                  "paper's model's verdict on the same unit is the column after the reason."
                  if sels else ""))
    timing = result.timing
    if timing is not None:
        out.append("Timing model: each channel's residual while the joints move is compared "
                   "with its residual while they are still. *Inadequate* means more than twice "
                   "the still noise, and above 0.5 deg.")
    out.append("")
    failed = result.failed if result.failed is not None else np.zeros(len(result.ids), bool)
    cols = (["unit"] + (["model"] if sels else []) + [
        "share model", "model residual (deg)", "flexible-curve residual (deg)", "reason"]
        + (["paper's model"] if sels else [])
        + (["timing model", "timing reason"] if timing is not None else []))
    out.append("| " + " | ".join(cols) + " |")
    out.append("|" + "---|" * len(cols))
    bold = lambda v: "**inadequate**" if v == "inadequate" else v  # noqa: E731
    for i, u in enumerate(result.ids):
        g = _chosen_check(result, i)
        verdict = "FIT FAILED" if failed[i] else bold(g.get("verdict", "-"))
        cells = ([str(u)] + ([sels[i].selected] if sels else [])
                 + [verdict, _fmt(g.get("residual_scale_deg")), _fmt(g.get("noise_deg")),
                    _cell(g.get("reason", ""))])
        if sels:
            paper = result.goodness[i] if result.goodness else {}
            cells.append("FIT FAILED" if failed[i] else bold(paper.get("verdict", "-")))
        if timing is not None:
            tv = (timing.verdict(timing.ids.index(u)) if u in timing.ids
                  else {"verdict": "-", "reason": ""})
            cells += [bold(tv["verdict"]), _cell(tv["reason"])]
        out.append("| " + " | ".join(cells) + " |")
    if failed.any():
        out.append("")
        out.append("Failed fits (no parameter file written): "
                   + ", ".join(str(u) for u, f in zip(result.ids, failed) if f))
    if result.out_of_range is not None and result.out_of_range.any():
        out.append("")
        out.append("Estimates outside the plausible human range (reported as fitted, "
                   "flagged): " + ", ".join(
                       f"{u} {PARAM_LABELS[k]} = {_fmt(result.theta[i, k])}"
                       for i, u in enumerate(result.ids) for k in range(len(PARAM_LABELS))
                       if result.out_of_range[i, k]))
    return out


def _reason_lines(validation) -> list:
    """Why parameters are not identified: one row per parameter and kind of reason."""
    ni = validation[validation["verdict"] == "not identified"]
    if not len(ni):
        return []
    out = ["", "## Not identified", "Held in the solve, with no interval. "
           "Per unit in `validation.csv`, column `note`.", "",
           "| parameter | units | reason (first unit) |", "|---|---|---|"]
    notes = ni["note"].fillna("").astype(str).where(lambda x: x != "", "no reason recorded")
    for (p, _), g in ni.assign(note=notes, shape=notes.map(_shape)).groupby(
            ["parameter", "shape"], sort=False):
        out.append(f"| {p} | {len(g)} | {_cell(g['note'].iloc[0])} |")
    return out


def _truth_lines(truth) -> list:
    from ._truth import coverage

    out = ["", "## Truth", "The input carries its truth, so each fit is compared with it. "
           "A 95% interval should cover the truth in about 95% of cases.", "",
           "| parameter | units | intervals | cover the truth | coverage | median abs error |",
           "|---|---|---|---|---|---|"]
    for _, r in coverage(truth).iterrows():
        out.append(f"| {r['parameter']} | {r['units']} | {r['intervals']} | {r['covered']} | "
                   f"{_fmt(r['coverage'], 2)} | {_fmt(r['median_abs_error'])} |")
    out.append("")
    out.append("Per unit and parameter: `truth.csv` (truth, fit, error, interval, covered).")
    return out


def _timing_lines(result, figures) -> list:
    out = ["", "## Timing (transition model, sec. 3.3)",
           "Fitted on whole time series, with each trial's onset as a nuisance parameter. "
           "The paper gives no timing numbers: the reference values are literature defaults "
           "(`TransitionParams`). Standard errors are clustered by trial (the samples of a "
           "trial are not independent; the trials are), with the share parameters' own "
           "uncertainty added."]
    n_eye = _eye_range_units(result)
    if n_eye:
        out.append(f"Each unit's timing holds the share model the data chose for it: the "
                   f"eye-range model for {n_eye} unit(s), with each trial from its recorded "
                   "start pose.")
    if getattr(result.share, "fold_torso", False):
        out.append("The head is measured in the world and no torso column: the head and the "
                   "torso are timed as one joint, so the head's fields are those of the head "
                   "in the world and the torso's are not fitted.")
    if "timecourse.png" in figures:
        out += ["", "![timecourse](figures/timecourse.png)",
                "Dots: measured; lines: the fitted model; dotted: the model's gaze."]
    return out


def report_markdown(result, validation, figures, *, group_stats=None, files=(),
                    truth=None) -> str:
    """The report text (Markdown); ``figures`` are names under ``figures/``."""
    out = ["# gazeshare calibration report", "", "## Summary", ""]
    out += summary_lines(result, validation, truth)
    out += ["", "## Parameters",
            "Median and range of the identified fits over the units, with verdict counts. "
            "The full per-unit table is `validation.csv`.", ""]
    out += _parameter_table(_share_rows(validation), truth, "paper")
    timing_rows = _timing_rows(validation)
    if len(timing_rows):
        out += [""]
        out += _parameter_table(timing_rows, truth, "literature default")
    out += ["", f"What to expect: {expectation(result)}"]
    if truth is not None:
        out += _truth_lines(truth)
    out += ["", "## Input and method"]
    out += _method_lines(result)
    out += _model_check_lines(result)
    from ._model_report import report_lines as share_model_lines

    out += share_model_lines(result, figures)
    out += _reason_lines(validation)
    out += ["", "## Share curves (paper fig. 5/6)",
            f"Dots: measured settled angles, channel offsets removed, one colour per "
            f"{_unit_word(result)} (the {len(_UNIT_COLOURS)} with most trials; the others "
            "grey). Lines: their fitted curves. Black dashed: the paper's model."]
    for name in ("share_yaw.png", "share_pitch.png"):
        if name in figures:
            out.append(f"![{name}](figures/{name})")
    out += ["", "## Residuals"]
    rms = ", ".join(f"{u}: {r:.2f}" for u, r in list(zip(result.ids, result.rms_deg))[:12])
    out.append(f"RMS residual (deg): {rms}" + (" ..." if len(result.ids) > 12 else ""))
    out += ["", "Estimated noise per channel (deg, first units):", ""]
    out.append("| unit | " + " | ".join(c.replace("_deg", "") for c in CHANNELS) + " |")
    out.append("|---|" + "---|" * len(CHANNELS))
    for i, u in enumerate(result.ids[:12]):
        out.append(f"| {u} | " + " | ".join(
            _fmt(s) if result.units.valid[i, :, k].any() else "-"
            for k, s in enumerate(result.sigma_deg[i])) + " |")
    if "residuals.png" in figures:
        out += ["", "![residuals](figures/residuals.png)"]
    if "breakpoints.png" in figures:
        out += ["", "## Per-subject parameters",
                "Each point a subject with its 95% interval, colours as above, grouped. Open "
                "circles: not identified. Black dashed: the paper.",
                "![breakpoints](figures/breakpoints.png)"]
    if group_stats is not None:
        from ._groups import report_lines

        out.append("")
        out.extend(report_lines(group_stats))
        if "groups.png" in figures:
            out += ["", "![groups](figures/groups.png)"]
    if result.timing is not None:
        out += _timing_lines(result, figures)
    if files:
        out += ["", "## Files"]
        out += [f"- `{f}`" for f in files]
    out.append("")
    return "\n".join(out)
