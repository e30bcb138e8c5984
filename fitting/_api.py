"""The calibration job: load measurements, fit, (time), write. The CLI is a shell over this.

>>> from gazeshare.fitting import calibrate, write_calibration   # doctest: +SKIP
>>> result = calibrate(["cohort/endpoints.csv"], by="subject")  # doctest: +SKIP
>>> write_calibration(result, "calib")                          # doctest: +SKIP
"""

from __future__ import annotations

import contextlib
import dataclasses
import os
from pathlib import Path

import numpy as np
import pandas as pd

from gazeshare.errors import InputError

from ._starts import MAX_START_DEG, START_COLUMNS, start_filter
from ._starts import merge_summaries as merge_starts
from ._tables import (EXCLUDE_FLAGS, check_table, looks_like_table, parse_flags,
                      quality_filter, read_table, trial_key, unique_trials)

@dataclasses.dataclass(frozen=True)
class Calibration:
    """The result of :func:`calibrate`: the share fit and what the calibration adds to it.

    ``share`` (:class:`FitResult`), ``timing`` (:class:`TimingResult` or None),
    ``group_stats`` (:class:`._groups.GroupStats` or None: subject and group level),
    ``inputs`` (the input files), ``recordings`` (the recording table the timing was
    fitted to, else the share fit's), ``validation`` (the validation table, computed once:
    :func:`validate_against_paper` returns it; a record made with other timing or shares
    by ``dataclasses.replace`` takes ``validation=None`` with them). Every field of the share fit reads through
    (``calibration.theta`` is ``calibration.share.theta``); :meth:`params` and
    :meth:`uncertainty` add the timing to the share's.
    """

    share: object
    timing: object = None
    group_stats: object = None
    inputs: tuple = ()
    recordings: object = None
    validation: object = None  # pandas.DataFrame
    # the share model the data chose per unit (:mod:`._eye_range_fit`; None: not compared)
    selection: tuple | None = None  # per unit a Selection
    eye_range_goodness: tuple = ()  # per unit the verdict on its eye-range fit
    # (name, get_png) of the figures calibrate(render=...) handed over after the share fit
    started_figures: tuple = ()

    def __getattr__(self, name):
        if name.startswith("__") or name == "share":  # (copy, pickle: not the share's)
            raise AttributeError(name)
        return getattr(self.share, name)

    def __repr__(self) -> str:
        extra = [f"timing for {len(self.timing.ids)}" if self.timing is not None else "",
                 "group statistics" if self.group_stats is not None else ""]
        return f"<Calibration {self.share!r}{''.join(f', {e}' for e in extra if e)}>"

    def params(self, unit):
        """The unit's full :class:`gazeshare.model.Params`: the fitted share and, if fitted,
        timing; the paper's rest."""
        p = self.share.params(unit)
        if self.timing is not None and unit in self.timing.ids:
            p = p.replace(transition=self.timing.transition_params(unit))
        return p

    def uncertainty(self, unit) -> dict:
        """Uncertainty entries for the parameter file (dotted field paths), timing included."""
        out = self.share.uncertainty(unit)
        if self.timing is not None and unit in self.timing.ids:
            out.update(self.timing.uncertainty(unit))
        return out


DEFAULT_COHORT = dict(seed=2024, n_subjects=6, n_trials=60, rate_hz=60.0, duration_s=2.0,
                      yaw_range_deg=(-150.0, 150.0))
"""The embedded default cohort: generated deterministically by
:func:`gazeshare.data_synthetic.sample_cohort` with these arguments (3 age
groups, realistic noise, recordings at 60 Hz); small enough for a quick run."""


DEFAULT_TIMING_TRIALS = 12
"""Trials per subject in the default cohort's timing fit (a quick demonstration)."""


def enable_compile_cache(path=None):
    """Keep JAX's compiled solvers on disk so a second ``gazeshare calibrate`` skips the
    compilation (on the 2-core test machine the default job drops from ~45 s to ~10 s
    of fitting). ``path``: default ``$GAZESHARE_CACHE_DIR`` or
    ``$XDG_CACHE_HOME/gazeshare/jax`` (``~/.cache/gazeshare/jax``);
    ``GAZESHARE_CACHE_DIR=off`` disables it. Results are unchanged: the cache holds
    compiled code only. Returns the folder used, or None (disabled or not writable)."""
    import os

    env = os.environ.get("GAZESHARE_CACHE_DIR", "")
    if path is None:
        if env.lower() in ("off", "0", "none", "no"):
            return None
        base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"),
                                                                  ".cache")
        path = env or os.path.join(base, "gazeshare", "jax")
    path = Path(path)
    try:
        path.mkdir(parents=True, exist_ok=True)
        if not os.access(path, os.W_OK):
            return None
        import jax

        jax.config.update("jax_compilation_cache_dir", str(path))
        jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.3)
        from . import _compile

        # traced and lowered solvers beside the compiled ones (tracing is not in the
        # compilation cache): see gazeshare.fitting._compile
        _compile.set_export_dir(path / "exported")
    except Exception:  # noqa: BLE001 - a cache is an optimisation, never a failure
        return None
    return path


def default_cohort():
    """The embedded default cohort (a :class:`gazeshare.data_synthetic.Cohort`, with truth)."""
    from gazeshare.data_synthetic import LabFormats, sample_cohort

    kw = dict(DEFAULT_COHORT)
    return sample_cohort(kw.pop("seed"), kw.pop("n_subjects"), kw.pop("n_trials"),
                         lab=LabFormats(subjects=0), **kw)


def _table_in_folder(folder: Path, recordings: bool):
    """``endpoints``/``recordings`` ``.parquet``/``.csv`` inside a folder (as ``gazeshare synth``
    writes them), or None."""
    order = ("recordings", "endpoints") if recordings else ("endpoints", "recordings")
    for stem in order:
        for ext in (".parquet", ".csv"):
            if (folder / f"{stem}{ext}").is_file():
                return folder / f"{stem}{ext}"
    return None


def _detected_table(path: Path) -> bool:
    """True where the importers' detector calls ``path`` a measurement table that
    :func:`looks_like_table` did not (a padded header, a Parquet file named .csv): read
    as a table, its own checks name what is wrong (the importers would only say it is a
    table and send it back to calibrate)."""
    if not path.is_file():
        return False
    from gazeshare.importers import detect_format

    try:
        return detect_format(path)[0] == "table"
    except (InputError, OSError):
        return False


def load_measurements(paths, *, format: str = "auto", recordings: bool = False,
                      exclude_flags=EXCLUDE_FLAGS, all_starts: bool = True,
                      max_start_deg: float = MAX_START_DEG, timing_courses: bool = False,
                      **importer_options):
    """Read tables and/or raw lab recordings; return ``(table, info, inputs, timing_table)``.

    ``table`` (checked, see :func:`check_table`) feeds the share fit; ``timing_table``
    is a checked recording table for the timing fit, or None.

    A ``.csv``/``.parquet`` with the measurement-table columns (docs/conventions.md) is a table (a
    recording if it has ``time_s``); anything else goes to
    :func:`gazeshare.importers.read_recordings`, whose *endpoint* table
    (the importer's settled poses) is the share table and whose recording table,
    restricted to the same trials, is the timing table. Trials of an endpoint
    table with a ``quality`` column (the importer's flags) carrying any of
    ``exclude_flags`` (default :data:`EXCLUDE_FLAGS`: ``lost_samples``, ``blink``)
    are left out and counted in ``info.quality`` (see :func:`quality_filter`). Every
    trial is fitted whatever its start (the start is an input of the eye-range model);
    ``all_starts=False`` keeps only the trials that start near rest (see
    :mod:`gazeshare.fitting._starts`), counted in ``info.starts``.
    Several tables are concatenated (they must be of one kind and measure the same
    joints); a table without a ``block`` column is one block, named after its file, and
    trials are keyed by (subject, block, trial). A table or block left without trials by
    these rules is counted in ``info.empty`` and the others are fitted. A folder with ``endpoints``/``recordings`` tables (``gazeshare synth``
    output) stands for its endpoint table, or its recordings when ``recordings``
    is true; with ``timing_courses``, the recording table of a folder whose endpoint
    table is fitted becomes the timing table (the same trials).
    """
    if isinstance(paths, (str, Path)):
        paths = [paths]
    paths = [Path(p) for p in paths]
    # a folder fitted from its endpoint table keeps its recordings for the timing fit
    folder_recordings = [r for p in paths if p.is_dir()
                         for r in [_table_in_folder(p, True)]
                         if r is not None and r.stem == "recordings"
                         and _table_in_folder(p, recordings) != r]
    paths = [(_table_in_folder(p, recordings) or p) if p.is_dir() else p for p in paths]
    if not paths:
        raise InputError("no input files given")
    from gazeshare._io import distinct_inputs

    distinct_inputs(paths)
    exclude = parse_flags(exclude_flags)
    frames = []
    raw = []
    for p in paths:
        if not p.exists():
            why = "a loop of symbolic links" if p.is_symlink() and os.path.lexists(p) \
                else "no such file or folder"
            raise InputError(f"{p}: {why}")
        if format in ("auto", "table") and (looks_like_table(p) or _detected_table(p)):
            frames.append((p, read_table(p)))
        elif format == "table":
            raise InputError(f"{p}: not a measurement table (needs subject, trial, "
                             "target_yaw_deg ... columns)")
        else:
            raw.append(p)
    timing_rec = None
    raw_source = None
    if raw:
        from gazeshare.importers import read_recordings

        rec, ends, _ = read_recordings(raw, format=format if format != "table" else "auto",
                                       **importer_options)
        raw_source = ", ".join(str(p) for p in raw)
        if ends is None or not len(ends):
            raise InputError(f"{raw[0]}: no gaze-shift trial found in the recording"
                             + (f" (nor in the {len(raw) - 1} other files)" if len(raw) > 1
                                else "") + "; nothing to calibrate")
        frames.append((Path(raw_source), ends))
        timing_rec = rec
    kinds = {"time_s" in df.columns for _, df in frames}
    if len(kinds) > 1:
        raise InputError(f"{frames[0][0]}: cannot mix recording tables (with time_s) and "
                         "endpoint tables in one calibration")
    if len(frames) > 1:
        frames = _with_blocks(frames)
    checked = []
    info = None
    summaries = []
    start_summaries = []
    empty = []
    for p, df in frames:
        label = raw_source if raw_source is not None and str(p) == raw_source else str(p)
        before = df
        why = None
        if "time_s" not in df.columns:
            df, summary = quality_filter(df, exclude)
            if summary:
                summaries.append(summary)
                why = f"every trial carries an excluding quality flag ({', '.join(exclude)})"
        after_quality = df
        df, starts = _starts_or_fail(df, label, all_starts, max_start_deg, fail=False)
        start_summaries.append(starts)
        empty += _emptied(before, after_quality, label, why)
        empty += _emptied(after_quality, df, label, "no trial starts near rest "
                          f"(--rest-starts-only, {max_start_deg:g} deg)")
        if not len(df):
            continue  # counted in ``empty`` and reported; the other tables are fitted
        clean, inf = check_table(df, label, csv=p.suffix.lower() == ".csv")
        if info is not None and (inf.joints != info.joints or inf.has_root != info.has_root):
            raise InputError(f"{label}: measures {', '.join(inf.joints)} but {info.source} "
                             f"measures {', '.join(info.joints)}; calibrate them separately")
        checked.append((clean, inf))
        info = info or inf
    if not checked and not empty:  # the tables hold no trial at all (a header only)
        raise InputError(f"{frames[0][0]}: no trial rows in the table; nothing to calibrate")
    if not checked:
        reasons = "; ".join(f"{e['source']}" + (f" block {e['block']}" if e["block"] else "")
                            + f": {e['reason']}" for e in empty[:3])
        raise InputError(f"no trial left to calibrate in any input table ({reasons}"
                         + (f"; and {len(empty) - 3} more" if len(empty) > 3 else "") + ")")
    if len(checked) == 1:
        table, info = checked[0]
    else:
        table = pd.concat([c.drop(columns=["block_trial"], errors="ignore")
                           .assign(trial=c["block_trial"]) if "block_trial" in c.columns
                           else c for c, _ in checked], ignore_index=True)
        if info.kind == "endpoints":
            dup = table.duplicated(trial_key(table))
            if dup.any():
                row = table[dup].iloc[0]
                blk = f" of block {row['block']!r}" if "block" in table.columns else ""
                found = [i.source for c, i in checked if _has_trial(c, row)] or ["a table"]
                a, b = (found * 2)[:2]
                raise InputError(f"{b}: trial {row['trial']}{blk} of subject "
                                 f"{row['subject']!r} is already in {a}: a trial appears "
                                 "in one input table only")
        table = unique_trials(table)
        info = dataclasses.replace(
            info, source=", ".join(i.source for _, i in checked), n_rows=len(table),
            n_subjects=int(table["subject"].nunique()),
            n_trials=int(table.groupby(["subject", "trial"]).ngroups),
            dropped_rows=sum(i.dropped_rows for _, i in checked))
    quality = _merge_summaries(summaries)
    share_table = _share_source(info.kind, bool(raw), len(frames) > 1)
    timing_table = ""
    if timing_rec is not None and len(timing_rec):
        timing_rec, timing_table = _importer_timing_table(timing_rec, table, raw_source)
    elif info.kind == "recordings":
        timing_table = "the recording table"
    elif folder_recordings and timing_courses:
        timing_rec, timing_table = _folder_timing_table(folder_recordings, table)
    info = dataclasses.replace(info, share_table=share_table, timing_table=timing_table,
                               quality=quality, starts=merge_starts(start_summaries),
                               empty=tuple(empty))
    inputs = [str(p) for p in paths if p.is_file()]
    if raw:  # a folder export: record its files
        for p in raw:
            if p.is_dir():
                inputs.extend(str(c) for c in sorted(p.iterdir())
                              if c.is_file() and c.suffix.lower() == ".csv")
    return table, info, inputs, timing_rec


def _has_trial(df, row) -> bool:
    """Whether the checked table ``df`` holds the trial (subject, block, trial) of ``row``."""
    key = trial_key(df)
    trial = df["block_trial"] if "block_trial" in df.columns else df["trial"]
    hit = trial == row["trial"]
    for k in key:
        if k != "trial":
            hit &= df[k] == row[k]
    return bool(hit.any())


def _share_source(kind: str, raw: bool, several: bool) -> str:
    """What the report calls the share fit's table."""
    if kind == "recordings":
        return ("settled poses re-derived from the recording table (last 0.3 s of each "
                "trial, see docs/calibration.md)")
    if raw:
        return ("the importer's endpoint table (settled poses from the gaze-shift "
                "segmentation, docs/importers.md)"
                + (" and the given endpoint tables" if several else ""))
    return "the endpoint table"


def _importer_timing_table(rec, table, raw_source):
    """The importer's recording table restricted to the share ``table``'s trials, checked:
    ``(timing table or None, what the report calls it)``."""
    keep = table[["subject", "trial"]].drop_duplicates()
    keep = keep.assign(subject=keep["subject"].astype(str))
    r = rec.assign(subject=rec["subject"].astype(str))
    r = r.merge(keep, on=["subject", "trial"], how="inner")
    if not len(r):
        return None, ""
    rec, _ = check_table(r, f"{raw_source} (importer's recording table)", csv=False)
    return rec, (f"the importer's recording table, the same "
                 f"{rec.groupby(['subject', 'trial']).ngroups} trials as the "
                 "share fit (time_s from each detected shift onset)")


def _with_blocks(frames):
    """Several tables: each table without a ``block`` column is one block, named after
    its file (made unique), so one subject's blocks may number their trials alike."""
    names, out = set(), []
    for p, df in frames:
        if "block" not in df.columns:
            name, k = p.stem or "block", 2
            while name in names:
                name, k = f"{p.stem}-{k}", k + 1
            names.add(name)
            df = df.assign(block=name)
        out.append((p, df))
    return out


def _emptied(before, after, label, reason):
    """The blocks (or the whole table, when it has no ``block`` column) that had trials
    in ``before`` and have none in ``after``: ``[{source, block, trials, reason}]``."""
    if reason is None or len(after) == len(before) or "subject" not in before.columns \
            or "trial" not in before.columns:
        return []
    key = ["block"] if "block" in before.columns else []
    if not key:
        n = int(before[["subject", "trial"]].drop_duplicates().shape[0])
        return [] if len(after) else [{"source": label, "block": "", "trials": n,
                                       "reason": reason}]
    kept = set(after["block"].astype(str)) if len(after) else set()
    out = []
    for b, g in before.groupby(before["block"].astype(str), sort=False):
        if b not in kept:
            n = int(g[["subject", "trial"]].drop_duplicates().shape[0])
            out.append({"source": label, "block": b, "trials": n, "reason": reason})
    return out


def _folder_timing_table(paths, table):
    """The recording tables of ``gazeshare synth`` folders, restricted to the trials of the
    share ``table``, checked: ``(timing table or None, what the report calls it)``."""
    frames = [read_table(p) for p in paths]
    rec = frames[0] if len(frames) == 1 else pd.concat(frames, ignore_index=True)
    keep = table[["subject", "trial"]].drop_duplicates().astype({"subject": str})
    rec = rec.assign(subject=rec["subject"].astype(str)).merge(keep, on=["subject", "trial"],
                                                               how="inner")
    if not len(rec):
        return None, ""
    label = ", ".join(str(p) for p in paths)
    rec, _ = check_table(rec, label, csv=paths[0].suffix.lower() == ".csv")
    n = rec.groupby(["subject", "trial"]).ngroups
    return rec, f"{label} (the folder's recording table, {n} of the share fit's trials)"


def _starts_or_fail(df, label, all_starts, max_start_deg, fail=True):
    """The start rule (:mod:`._starts`) on one table; one line when no trial is left
    (unless not ``fail``: then the empty table is returned, and counted by the caller)."""
    if "subject" not in df.columns or "trial" not in df.columns:
        return df, {}  # check_table names the missing column
    csv = label.lower().endswith(".csv")
    for c in START_COLUMNS:
        if c in df.columns:
            vals = pd.to_numeric(df[c], errors="coerce")
            bad = vals.isna() & df[c].notna() & (df[c].astype(str).str.strip() != "")
            if bad.any():
                i = int(np.flatnonzero(bad.to_numpy())[0])
                where = f"line {i + 2}" if csv else f"row {i}"
                raise InputError(f"{label}: {where}: column {c}: {str(df[c].iloc[i])[:30]!r} "
                                 "is not a number")
    kept, summary = start_filter(df, max_start_deg=max_start_deg, all_starts=all_starts)
    if summary and not summary["used"] and fail:
        raise InputError(f"{label}: none of the {summary['trials']} trials starts near rest "
                         f"(eye within {max_start_deg:g} deg of centre, head within "
                         f"{max_start_deg:g} deg of the torso, not moving); nothing to "
                         "calibrate (without --rest-starts-only every trial is fitted, "
                         "--max-start-deg sets the threshold)")
    return kept, summary


def _merge_summaries(summaries):
    if not summaries:
        return {}
    if len(summaries) == 1:
        return summaries[0]
    out = {"trials": 0, "used": 0, "excluded": 0, "exclude_flags": summaries[0]["exclude_flags"],
           "excluded_by_flag": {}, "kept_flags": {}, "subjects_without_trials": [],
           "per_subject": {}}
    for s in summaries:
        for k in ("trials", "used", "excluded"):
            out[k] += s[k]
        for k in ("excluded_by_flag", "kept_flags"):
            for f, n in s[k].items():
                out[k][f] = out[k].get(f, 0) + n
        out["subjects_without_trials"] += s["subjects_without_trials"]
        out["per_subject"].update(s["per_subject"])
    return out


def calibrate(data=None, *, by: str = "subject", pooling: str | None = None,
              timing: bool | None = None, bootstrap: int = 0, seed: int = 0,
              format: str = "auto", options=None, timing_options=None, progress=None,
              exclude_flags=EXCLUDE_FLAGS, all_starts: bool = True,
              max_start_deg: float = MAX_START_DEG, render=None,
              share_model: str = "auto"):
    """The whole job: load ``data`` (paths, a DataFrame, or ``None`` for the default
    cohort), fit the shares at level ``by``, fit timing, return the :class:`Calibration`
    (the :class:`FitResult` and what the calibration adds: timing, group statistics,
    inputs).

    ``timing``: None (the default) fits it whenever the input has time courses (a
    recording table, raw lab files, a ``gazeshare synth`` folder with recordings, the
    default cohort); True requires them (an endpoint table is refused); False skips it.
    ``result.info.timing_note`` says why timing was not fitted ("" when it was). Where
    the input carries its truth (the default cohort, a ``gazeshare synth`` folder),
    :func:`gazeshare.fitting._truth.input_truth` finds it.

    Raw lab files: the shares are fitted to the importer's endpoint table and the
    timing to its recording table, both without the trials carrying any of
    ``exclude_flags`` (see :func:`load_measurements`). Every trial is fitted whatever its
    start; ``all_starts=False`` keeps the trials that start near rest (threshold
    ``max_start_deg``; :mod:`gazeshare.fitting._starts`).
    ``share_model``: ``"auto"`` (the default) fits each unit with the eye-range model too
    and writes the one the held-out trials choose (:mod:`._eye_range_fit`); ``"paper"``
    fits eq. 3-8 only; ``"eye_range"`` writes the eye-range model whatever they choose.
    ``progress``: optional callable ``progress(step_name)``. ``render``: optional callable
    ``render(name, kind, data) -> get_png`` that draws the report's figures (the contract:
    :func:`gazeshare.fitting._report.render_figures`): it gets the share fit's figures
    (``FIT_FIGURES``) once that fit is done, before the model selection, the group
    statistics and the timing, and the share-model figure once the selection is made, so
    that it can draw them meanwhile; the returned ``started_figures`` are written by
    :func:`write_calibration`, which hands it the others. None: nothing is drawn here (the
    figures are drawn when they are written).
    """
    from ._share_fit import check_bootstrap, fit_share

    check_bootstrap(bootstrap)  # before the data are read
    step = progress or (lambda name: None)
    inputs = []
    timing_rec = None
    if data is None:
        cohort = default_cohort()
        table, info = check_table(cohort.recordings, "default cohort (synthetic, seed "
                                  f"{DEFAULT_COHORT['seed']})", csv=False)
        info = dataclasses.replace(
            info, share_table="settled poses re-derived from the recording table",
            timing_table="the recording table")
        if timing is None:
            timing = True
        if timing_options is None:  # a quick demonstration: fewer trials per timing fit
            from ._timing import TimingOptions

            timing_options = TimingOptions(max_trials=DEFAULT_TIMING_TRIALS)
    elif isinstance(data, pd.DataFrame):
        df, summary = (quality_filter(data, parse_flags(exclude_flags))
                       if "time_s" not in data.columns else (data, {}))
        df, starts = _starts_or_fail(df, "table", all_starts, max_start_deg)
        table, info = check_table(df, "table", csv=False)
        info = dataclasses.replace(info, quality=summary, starts=starts)
    else:
        table, info, inputs, timing_rec = load_measurements(
            data, format=format, recordings=bool(timing), exclude_flags=exclude_flags,
            all_starts=all_starts, max_start_deg=max_start_deg,
            timing_courses=timing is not False)
    step("loaded")
    courses = info.kind == "recordings" or timing_rec is not None
    if timing and not courses:
        raise InputError(f"{info.source}: --timing needs recordings (a table with time_s, or "
                         "raw lab files); this is an endpoint table")
    skipped = timing is False
    if timing is None:
        timing = courses
    info = dataclasses.replace(info, timing_note=(
        "" if timing else "skipped (--no-timing)" if skipped
        else "the input has no time courses (an endpoint table)"))
    from ._eye_range_fit import select_units
    from ._report import FIT_FIGURES, MODEL_FIGURE
    from ._share_fit import share_input

    inp = share_input(table, by=by, info=info)
    # The model selection needs nothing of the share fit: it runs beside it, so that one
    # fit's Python steps overlap the other's compiled solves (the same arithmetic either
    # way: each solve's results do not depend on what runs beside it).
    # (its own copy of the table: pandas does not promise that reads from two threads are safe)
    mine = dataclasses.replace(inp, table=inp.table.copy())
    with _beside(select_units, mine, share_model=share_model) as selecting:
        result, unpooled = fit_share(inp, pooling=pooling, options=options,
                                     bootstrap=bootstrap, seed=seed, also_unpooled=True)
        started = _start_figures(render, result, FIT_FIGURES)
    selection, eye_gof = selecting.result()
    stats = _group_stats(result, unpooled, table, info, options, bootstrap, seed)
    calib = Calibration(share=result, group_stats=stats, inputs=tuple(inputs),
                        recordings=timing_rec if timing_rec is not None else result.recordings,
                        selection=selection, eye_range_goodness=eye_gof)
    calib = dataclasses.replace(calib, started_figures=started + _start_figures(
        render, calib, (MODEL_FIGURE,)))
    step("shares")
    if timing:
        from ._timing import fit_timing

        calib = dataclasses.replace(calib, timing=fit_timing(
            result, calib.recordings, options=timing_options, selection=calib.selection))
        step("timing")
    from ._validate import validate_against_paper

    return dataclasses.replace(calib, validation=validate_against_paper(calib))


@contextlib.contextmanager
def _beside(fn, *args, **kwargs):
    """``fn(*args, **kwargs)`` on a thread of its own while the ``with`` body runs; yields
    its future (``future.result()`` waits, and raises ``fn``'s exception). The thread is a
    daemon: an error or Ctrl-C in the body is raised at once, not after ``fn`` is done."""
    import threading
    from concurrent.futures import Future

    future = Future()

    def run():
        future.set_running_or_notify_cancel()
        try:
            future.set_result(fn(*args, **kwargs))
        except BaseException as exc:  # noqa: BLE001 - handed to whoever reads the result
            future.set_exception(exc)

    threading.Thread(target=run, name="gazeshare-select", daemon=True).start()
    yield future


def _start_figures(render, result, which) -> tuple:
    """``(name, get_png)`` of the figures ``which`` handed to ``render`` now (none without
    one), so that it draws them while the calibration goes on."""
    if render is None:
        return ()
    from ._report import render_figures

    return render_figures(result, render, which=set(which))


def _group_stats(result, unpooled, table, info, options, bootstrap, seed):
    """Population statistics per group (:mod:`._groups`) from unpooled subject fits: the
    subject fit itself when it is unpooled; ``unpooled``, the same fit's subjects without
    pooling, when it pools them (partial pooling shrinks subjects toward each other);
    else (a group fit has no subjects) a separate subject fit."""
    if result.level == "pooled":
        return None
    from ._groups import group_statistics
    from ._share_fit import fit_share

    if result.level == "subject" and result.pooling == "none":
        subjects = result
        how = "Subject estimates: the per-subject fits above (no pooling)."
    elif unpooled is not None:
        subjects = unpooled
        how = ("Subject estimates: the same per-subject fits without pooling (the solves "
               "before the pooling step, with Gauss-Newton intervals; the partially pooled "
               "estimates above borrow from their group, so they cannot estimate its "
               "spread).")
    else:
        # The group statistics read the estimates, standard errors and identification
        # only, none of which depends on the per-subject intervals: the profile-likelihood
        # refits (most of this fit's time) would be thrown away, so Wald intervals do;
        # nor its model check (goodness of fit: the verdicts are the fit's above).
        subjects = fit_share(table, by="subject", pooling="none", info=info, options=options,
                             bootstrap=bootstrap, seed=seed, intervals="wald",
                             goodness=False)
        how = ("Subject estimates: a separate per-subject fit without pooling (the "
               "parameter files above are fitted to each group's trials as one unit; their "
               "intervals in the validation table describe that fit, not the population: "
               "compare a group with the paper by the population-mean intervals below).")
    stats = group_statistics(subjects)
    return None if stats is None else dataclasses.replace(stats, subject_fit=how)

