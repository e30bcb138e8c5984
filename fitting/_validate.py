"""Validation against the paper: one row per unit and fitted parameter.

Verdicts: ``consistent`` (the reference value lies in the fitted 95% interval),
``differs`` (it does not), ``not identified`` (this unit's data do not constrain the
parameter; ``note`` says why), ``fit failed``. ``model_fit`` is the unit's
goodness-of-fit verdict (``adequate``/``inadequate``/``failed``): the share model's for the
share parameters, the transition model's for the timing ones. ``reference`` is the value
compared with and ``reference_source`` says what it is: ``paper`` for the share parameters,
``literature default`` for the timing ones (the defaults of
:class:`gazeshare.model.TransitionParams`; the paper gives no timing numbers).
"""

from __future__ import annotations

import numpy as np
import pandas as pd

from ._layout import PAPER_THETA, PARAM_LABELS

VALIDATION_COLUMNS = ("unit", "group", "parameter", "reference", "reference_source", "fitted",
                      "ci95_low", "ci95_high", "std", "identified", "verdict", "n_trials",
                      "model_fit", "note")


def _verdict(ident, ref, lo, hi):
    if not ident or not (np.isfinite(lo) and np.isfinite(hi)):
        return "not identified"
    return "consistent" if lo <= ref <= hi else "differs"


def validate_against_paper(result) -> pd.DataFrame:
    """The validation table of a :class:`FitResult` or a :class:`Calibration` (columns
    :data:`VALIDATION_COLUMNS`); a calibration's, computed once by :func:`calibrate`, is
    returned as it is (a copy)."""
    done = getattr(result, "validation", None)
    if done is not None:
        return done.copy()
    rows = []
    failed = getattr(result, "failed", None)
    goodness = getattr(result, "goodness", None) or []
    reasons = getattr(result, "reasons", None)
    out_of_range = getattr(result, "out_of_range", None)
    for i, unit in enumerate(result.ids):
        group = result.group_of.get(unit, "")
        unit_failed = failed is not None and bool(failed[i])
        model_fit = ("failed" if unit_failed else
                     goodness[i]["verdict"] if i < len(goodness) else "")
        for k, name in enumerate(PARAM_LABELS):
            lo, hi = float(result.ci_low[i, k]), float(result.ci_high[i, k])
            ident = bool(result.identified[i, k])
            note = []
            if unit_failed:
                note.append("fit failed: not written")
            if reasons is not None and not ident and reasons[i, k]:
                note.append(str(reasons[i, k]))
            if out_of_range is not None and out_of_range[i, k]:
                note.append("outside the human range")
            rows.append({
                "unit": unit, "group": group, "parameter": name,
                "reference": float(PAPER_THETA[k]), "reference_source": "paper",
                "fitted": float(result.theta[i, k]), "ci95_low": lo, "ci95_high": hi,
                "std": float(result.std[i, k]), "identified": ident,
                "verdict": ("fit failed" if unit_failed
                            else _verdict(ident, PAPER_THETA[k], lo, hi)),
                "n_trials": int(result.n_trials[i]), "model_fit": model_fit,
                "note": "; ".join(note)})
        timing = getattr(result, "timing", None)
        if timing is not None and unit in timing.ids:
            rows.extend(timing.validation_rows(unit, group))
    return pd.DataFrame(rows, columns=list(VALIDATION_COLUMNS))
