"""Truth beside the fits: where the input is synthetic, compare each estimate with its truth.

Two inputs carry their truth: the embedded default cohort, and a folder written by
``gazeshare synth`` (its ``truth/cohort.csv``, one row per subject, columns named as the
``parameter`` column of ``validation.csv``). For a subject-level fit, :func:`truth_table`
gives one row per subject and parameter: the truth, the fit, the error, and whether the
95% interval covers the truth; :func:`coverage` sums that per parameter. A group or pooled
fit has no per-subject truth to compare with, so it gets none.
"""

from __future__ import annotations

import functools
import json
from pathlib import Path

import numpy as np
import pandas as pd

TRUTH_COLUMNS = ("unit", "group", "parameter", "truth", "fitted", "error", "ci95_low",
                 "ci95_high", "identified", "covered")

_OLD_NAMES = {"yaw_b1_deg": "b1_deg", "yaw_b2_deg": "b2_deg", "yaw_b3_deg": "b3_deg",
              "yaw_b4_deg": "b4_deg", "pitch_c1_deg": "c1_deg", "pitch_c2_deg": "c2_deg"}
"""The names of folders written before truth/cohort.csv took validation.csv's names."""


def synth_folder(inputs):
    """The ``gazeshare synth`` folder (known by its manifest) an input file lies in, or None."""
    for f in inputs:
        for folder in (Path(f).parent, Path(f).parent.parent):
            try:
                man = json.loads((folder / "manifest.json").read_text(encoding="utf-8"))
            except (OSError, ValueError):
                continue
            if isinstance(man, dict) and man.get("format") == "gazeshare.synthetic_cohort":
                return folder
    return None


DEFAULT_SOURCE = "default cohort (synthetic"
"""How the embedded default cohort's table names its source (``TableInfo.source``)."""


def is_default_cohort(info) -> bool:
    return info is not None and info.source.startswith(DEFAULT_SOURCE)


@functools.lru_cache(maxsize=1)
def _default_cohort_truth():
    from ._api import default_cohort

    return default_cohort().summary  # deterministic: the cohort calibrate fitted


def input_truth(result):
    """The input's truth, one row per subject (``subject`` and the parameter names), or
    None: the embedded default cohort's own (drawn again, deterministically), else the
    ``truth/cohort.csv`` of the ``gazeshare synth`` folder the inputs lie in."""
    if is_default_cohort(result.info):
        df = _default_cohort_truth().copy()
    else:
        folder = synth_folder(getattr(result, "inputs", ()) or ())
        path = folder / "truth" / "cohort.csv" if folder is not None else None
        if path is None or not path.is_file():
            return None
        try:
            df = pd.read_csv(path)
        except (OSError, ValueError):
            return None  # a damaged truth file leaves the fit without truth, not failed
        if "subject" not in df.columns:
            return None
    df = df.rename(columns=_OLD_NAMES)
    return df.assign(subject=df["subject"].astype(str))


def truth_table(result, validation) -> pd.DataFrame | None:
    """Truth against fit per subject and parameter (columns :data:`TRUTH_COLUMNS`), from the
    validation table's fits and intervals; None without truth or for a group or pooled fit."""
    if result.level != "subject":
        return None
    truth = input_truth(result)
    if truth is None:
        return None
    long = truth.melt(id_vars=["subject"], var_name="parameter", value_name="truth")
    long = long[long["parameter"].isin(set(validation["parameter"]))]
    long = long.assign(truth=pd.to_numeric(long["truth"], errors="coerce"))
    v = validation.assign(unit=validation["unit"].astype(str))
    df = v.merge(long.rename(columns={"subject": "unit"}), on=["unit", "parameter"],
                 how="inner")
    if not len(df):
        return None
    lo, hi = df["ci95_low"].to_numpy(float), df["ci95_high"].to_numpy(float)
    has_ci = df["identified"].to_numpy(bool) & np.isfinite(lo) & np.isfinite(hi)
    t = df["truth"].to_numpy(float)
    covered = np.where(has_ci, (lo <= t) & (t <= hi), np.nan)
    df = df.assign(error=df["fitted"] - df["truth"],
                   covered=pd.array([None if np.isnan(c) else bool(c) for c in covered],
                                    dtype="boolean"))
    return df[list(TRUTH_COLUMNS)].reset_index(drop=True)


def coverage(table) -> pd.DataFrame:
    """Per parameter, in the table's order: units compared, intervals given, intervals that
    cover the truth, their share, and the median absolute error over the units."""
    rows = []
    for p, g in table.groupby("parameter", sort=False):
        c = g["covered"].dropna()
        rows.append({"parameter": p, "units": len(g), "intervals": len(c),
                     "covered": int(c.sum()),
                     "coverage": float(c.mean()) if len(c) else float("nan"),
                     "median_abs_error": float(np.nanmedian(np.abs(g["error"])))})
    return pd.DataFrame(rows)
