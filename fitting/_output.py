"""Writing a calibration: parameter files, tables, report, figures, all or nothing.

Layout of the output folder ``DIR``::

    DIR/params.json              pooled level, or
    DIR/params/<unit>.json       one per subject / group
    DIR/validation.csv           parameter, paper value, fit, 95% interval, verdict
    DIR/estimates.csv            every unit and parameter with std and identified flag
    DIR/groups.csv               population mean, between-subject SD per group; differences
    DIR/truth.csv                truth, fit, error, covered, per subject (synthetic inputs)
    DIR/report.md, DIR/figures/*.png
    DIR/calibration.json         manifest, written last

Atomicity: everything is written into a hidden sibling folder
``.DIR.XXXXXXXX.gz-tmp`` which is put at ``DIR`` only when complete (the
manifest is its last file), by :func:`gazeshare._io.swap_in_dir`: crash-safe
at every instant, ``DIR`` holds the old calibration or the new one. A failure removes
the temporary folder; a killed run's leftovers are removed by the next write into the
same parent folder. So a ``DIR`` that exists is always complete. An existing ``DIR`` is replaced only
if it is empty or a previous calibration (has ``calibration.json``);
anything else is refused.
"""

from __future__ import annotations

import json
import os
import re
import shutil
from pathlib import Path

import numpy as np
import pandas as pd

from gazeshare.errors import InputError
from gazeshare._io import atomic_write_text
from gazeshare._io import new_temp_dir, swap_in_dir
from gazeshare.model import file_record, make_provenance, save_params

from ._layout import HUMAN_RANGE, PARAM_LABELS
from gazeshare.model import CHANNELS

from ._eye_range_fit import (HUBER_K, TEMPERATURES_DEG, eye_range_extra, eye_range_share,
                             eye_range_uncertainty, selected)
from ._eye_range_fit import goodness as eye_goodness
from ._validate import validate_against_paper

MANIFEST = "calibration.json"


def safe_name(unit: str) -> str:
    """A file name for a unit id (letters, digits, ``._-``; others become ``_``)."""
    name = re.sub(r"[^A-Za-z0-9._-]", "_", str(unit)).strip(".") or "unit"
    return name[:100]


def group_table(result) -> pd.DataFrame | None:
    """The group rows of ``groups.csv`` (population mean with its 95% interval and the
    between-subject SD per group and parameter, :mod:`gazeshare.fitting._groups`) in the
    columns the report's group figure reads (``unit``, ``parameter``, ``fitted``,
    ``ci95_low``, ``ci95_high``, ...). From ``result.group_stats`` (set by
    :func:`calibrate`), else computed from ``result`` itself when it is an unpooled
    subject-level fit; None otherwise (a pooled fit, or partially pooled subjects, whose
    estimates borrow from each other and cannot measure the spread)."""
    stats = getattr(result, "group_stats", None)
    if stats is None and result.level == "subject" and result.pooling == "none":
        from ._groups import group_statistics

        stats = group_statistics(result)
    return None if stats is None else stats.figure_table()


def _held_sd(result, i):
    """How uncertain each held value was taken to be (its spread went into the other
    parameters' intervals), with where that spread came from."""
    sd = getattr(result, "held_sd", None)
    if sd is None or result.free is None:
        return {}
    post = getattr(result, "held_posterior", None)

    def held_at(k):  # the prior's value, or its posterior mean given this unit's data
        return "posterior mean" if post is not None and post[i, k] else "prior"

    return {PARAM_LABELS[k]: {"sd": float(sd[i, k]), "from": str(result.held_source[i, k]),
                              "held_at": held_at(k)}
            for k in range(len(PARAM_LABELS)) if not result.free[i, k] and np.isfinite(sd[i, k])}


def _samples_per_unit(result) -> dict | None:
    """Unit -> recording samples, counted in one pass (None without recordings)."""
    if result.info is None or result.recordings is None:
        return None
    rec = result.recordings
    if result.level == "pooled":
        return {str(u): len(rec) for u in result.ids}
    return rec[result.level].astype(str).value_counts().to_dict()


def _provenance(result, unit, i, inputs, samples):
    """Unit ``i``'s provenance; ``inputs`` the input files' records (hashed once for every
    file), ``samples`` :func:`_samples_per_unit`."""
    info = result.info
    counts = {"trials": int(result.n_trials[i]),
              "subjects": len(result.units.subjects[i])}
    if samples is not None:
        counts["samples"] = int(samples.get(str(unit), 0))
    solver = {"name": solver_name(result.options),
              "options": {"temperatures_deg": list(result.options.temperatures_deg),
                          "loss": result.options.loss,
                          "loss_scale_sigma": result.options.loss_scale,
                          "max_steps": result.options.max_steps,
                          "fit_offsets": result.options.fit_offsets,
                          "starts": "grid"},
              "converged": bool(result.converged[i])}
    notes = "; ".join(result.notes) if result.notes else None
    extra = {"level": result.level, "pooling": result.pooling, "unit": str(unit),
             "group": result.group_of.get(unit, ""),
             "measured_joints": list(info.joints) if info is not None else [],
             "torso_folded_into_head": bool(result.fold_torso),
             "uncertainty": ("parametric bootstrap" if result.bootstrap else
                             "profile likelihood" if getattr(result, "profile", None) is not None
                             else "gauss-newton"),
             "held_parameter_sd": _held_sd(result, i),
             "bootstrap_refits": int(result.bootstrap),
             "noise_sigma_deg": {c: float(s) for c, s in
                                 zip((c.removesuffix("_deg") for c in CHANNELS),
                                     result.sigma_deg[i])},
             "timing_fitted": bool(result.timing is not None and unit in result.timing.ids)}
    if extra["timing_fitted"]:
        j = result.timing.ids.index(unit)
        extra["timing_goodness_of_fit"] = result.timing.verdict(j)
        if result.timing.basis is not None:
            extra["timing_held"] = result.timing.basis[j]
    sel = selected(result, i)
    rms = float(np.nan_to_num(result.rms_deg[i]))
    if sel is None:
        extra.update(identification_extra(result, i))
    else:
        extra.update(eye_range_extra(sel))
        # the paper fit's pooling notes do not apply: the eye-range fit is per unit
        notes = "; ".join([n for n in (info.notes if info is not None else ())]
                          + ["eye-range model fitted to this unit alone (no pooling)"])
        r = sel.eye_range.residuals
        rms = float(np.sqrt(np.nanmean(r[np.isfinite(r)] ** 2)))
        solver = {"name": "gazeshare batched robust Levenberg-Marquardt (optimistix), "
                          "eye-range fit",
                  "options": {"temperatures_deg": list(TEMPERATURES_DEG), "loss": "huber",
                              "loss_scale_sigma": HUBER_K}}
    prov = make_provenance(inputs, counts=counts, residual_rms_deg=rms, solver=solver,
                           notes=notes, extra=extra, goodness_of_fit=eye_goodness(result, i))
    sels = getattr(result, "selection", None)
    if sels:
        prov["model_selection"] = sels[i].record()
    return prov


def solver_name(options) -> str:
    del options
    return ("optimistix.least_squares, Levenberg-Marquardt (gazeshare.fitting ShareLM: "
            "Marquardt-scaled damping, step cap, statistical stopping rule; vmapped), "
            "polished on the exact piecewise model")


def identification_extra(result, i) -> dict:
    """What the file needs to be checked on its own: why a parameter is not identified,
    which were held at the prior in the solve, which estimates fall outside the human
    range, and the channel offsets and residuals the file's values produce (exact model,
    see docs/calibration.md)."""
    names = [c.removesuffix("_deg") for c in CHANNELS]
    valid = np.isfinite(result.units.obs[i])  # this unit's (every unit's costs U times more)
    out = {"held_at_prior": [p for k, p in enumerate(PARAM_LABELS)
                             if result.free is not None and not result.free[i, k]],
           "not_identified": {p: (result.reasons[i, k] or "not identified")
                              for k, p in enumerate(PARAM_LABELS)
                              if not result.identified[i, k]},
           "outside_human_range": {
               p: {"value": float(result.theta[i, k]), "range": [float(x) for x in
                                                                 HUMAN_RANGE[k]]}
               for k, p in enumerate(PARAM_LABELS)
               if result.out_of_range is not None and result.out_of_range[i, k]},
           "held_prior_rejected_by_data": bool(result.held_rejected[i])
           if result.held_rejected is not None else False,
           "channel_offsets_deg": {n: float(result.offsets_deg[i, c])
                                   for c, n in enumerate(names) if valid[:, c].any()},
           "residuals": "exact model (eq. 3-8) minus measured, plus the channel offset; "
                        "residual_rms_deg over every measured sample"}
    return out


def inadequate_units(result) -> list:
    """Units whose data their selected share model does not describe (goodness of fit)."""
    out = []
    for i, u in enumerate(result.ids):
        g = eye_goodness(result, i)
        if g and g.get("verdict") == "inadequate" and not (
                result.failed is not None and result.failed[i]):
            out.append(str(u))
    return out


def _prepare_target(out_dir: Path, replace: bool = False):
    if out_dir.exists():
        if not out_dir.is_dir():
            raise InputError(f"{out_dir}: exists and is not a folder")
        contents = list(out_dir.iterdir())
        if contents and not replace and not (out_dir / MANIFEST).is_file():
            raise InputError(f"{out_dir}: exists, is not empty and is not a gazeshare "
                             "calibration folder; choose another -o")


def write_calibration(result, out_dir, *, figures: bool = True, progress=None,
                      replace: bool = False, render=None) -> Path:
    """Write the calibration of ``result`` into ``out_dir`` (see module doc); return it.

    ``progress``: optional callable ``progress(step_name)`` (the CLI's bar). An existing
    non-empty ``out_dir`` that is not an earlier calibration is refused unless ``replace``
    (the CLI decides with its overwrite rule, docs/conventions.md). ``render``: optional
    callable ``render(name, kind, data) -> get_png`` that draws the report's figures (the
    contract: :func:`gazeshare.fitting._report.render_figures`); None draws them here. The
    files are the same either way.
    """
    out_dir = Path(out_dir)
    _prepare_target(out_dir, replace)
    tmp = new_temp_dir(out_dir)
    try:
        files = _write_all(result, tmp, figures=figures, progress=progress, render=render)
        _swap_in(tmp, out_dir, replace)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return out_dir


def _write_all(result, tmp: Path, *, figures, progress, render=None):
    step = progress or (lambda name: None)
    files = []
    if result.level == "pooled":
        targets = [(result.ids[0], "params.json")]
    else:
        used = {}
        targets = []
        for u in result.ids:
            name = safe_name(u)
            if name in used:
                used[name] += 1
                name = f"{name}-{used[name]}"
            used.setdefault(name, 0)
            targets.append((u, f"params/{name}.json"))
    failed = (np.zeros(len(result.ids), bool) if result.failed is None
              else np.asarray(result.failed, bool))
    inputs = result.inputs or ()
    inputs = [file_record(p) for p in ([inputs] if isinstance(inputs, (str, os.PathLike))
                                       else inputs)]
    samples = _samples_per_unit(result)
    for i, (unit, rel) in enumerate(targets):
        if failed[i]:  # a failed fit is reported, never written as if fitted
            continue
        params, unc = result.params(unit), result.uncertainty(unit)
        sel = selected(result, i)
        if sel is not None:  # the data chose the eye-range model (docs/calibration.md)
            params = params.replace(share=eye_range_share(sel))
            unc = {**{k: v for k, v in unc.items() if not k.startswith("share.")},
                   **eye_range_uncertainty(sel)}
        # (every file here: no fsync of its own; swap_in_dir syncs the whole folder before
        # it is renamed in)
        save_params(tmp / rel, params, uncertainty=unc,
                    provenance=_provenance(result, unit, i, inputs, samples), overwrite=True,
                    durable=False)
        files.append(rel)
    step("parameter files")
    validation = validate_against_paper(result)
    _put(tmp / "validation.csv", validation.to_csv(index=False))
    _put(tmp / "estimates.csv", result.table().to_csv(index=False))
    files += ["validation.csv", "estimates.csv"]
    from ._truth import truth_table

    truth = truth_table(result, validation)
    if truth is not None:
        _put(tmp / "truth.csv", truth.to_csv(index=False))
        files.append("truth.csv")
    stats = getattr(result, "group_stats", None)
    gt = stats.figure_table() if stats is not None else None
    if stats is not None:
        _put(tmp / "groups.csv", stats.table().to_csv(index=False))
        files.append("groups.csv")
    step("tables")
    fig_names = []
    if figures:
        from ._report import write_figures

        fig_names = write_figures(result, tmp / "figures", group_table=gt, render=render)
        files += [f"figures/{n}" for n in fig_names]
    step("figures")
    from ._report import report_markdown

    _put(tmp / "report.md", report_markdown(result, validation, fig_names, group_stats=stats,
                                            files=files, truth=truth))
    files.append("report.md")
    manifest = {"format": "gazeshare.calibration", "schema_version": 1, "level": result.level,
                "pooling": result.pooling, "units": [str(u) for u in result.ids],
                "params": {str(u): rel for i, (u, rel) in enumerate(targets) if not failed[i]},
                "failed_units": [str(u) for i, (u, _) in enumerate(targets) if failed[i]],
                "inadequate_units": inadequate_units(result),
                "share_models": {str(u): (s.selected if s is not None else "paper")
                                 for u, s in zip(result.ids, getattr(result, "selection", None)
                                                 or [None] * len(result.ids))},
                "files": files,
                "timing": result.timing is not None,
                "timing_not_fitted": getattr(result.info, "timing_note", ""),
                "truth": truth is not None, "bootstrap": int(result.bootstrap),
                "provenance": make_provenance(result.inputs)}
    info = result.info
    if info is not None:
        manifest["input"] = {"source": info.source, "kind": info.kind,
                             "measured_joints": list(info.joints),
                             "torso_folded_into_head": bool(result.fold_torso),
                             "share_fit_from": info.share_table,
                             "timing_fit_from": info.timing_table if result.timing is not None
                             else "", "trials_used": int(np.sum(result.n_trials))}
        if info.quality:
            manifest["input"]["quality"] = info.quality
        if info.starts:
            manifest["input"]["starts"] = info.starts
        if info.empty:
            manifest["input"]["empty_blocks"] = [dict(e) for e in info.empty]
    _put(tmp / MANIFEST, json.dumps(manifest, indent=2) + "\n")
    step("report")
    return files


def _put(path: Path, text: str) -> None:
    """Write a file of the temporary folder: no fsync of its own (:func:`_swap_in` syncs
    the whole folder before it is renamed in)."""
    atomic_write_text(path, text, durable=False)


def _swap_in(tmp: Path, out_dir: Path, replace: bool = False):
    if out_dir.exists():
        _prepare_target(out_dir, replace)  # re-check: it may have changed while we worked
    swap_in_dir(tmp, out_dir)