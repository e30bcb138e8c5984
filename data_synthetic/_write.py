"""Writing a cohort: measurement tables (CSV, Parquet), truth files, lab formats.

Byte-reproducible: the same cohort gives the same bytes. CSV is written by
pyarrow (UTF-8, comma, one header line, no quoting, numbers in their shortest
round-trip form, missing values empty); Parquet carries no timestamps; JSON keys
keep a fixed order; the truth files' ``created_utc`` is the synthetic session
epoch, not the wall clock.

The folder is assembled in a fresh temporary sibling (each file created there as a
new name, ``O_EXCL``: the folder as a whole is what is atomic), synced once and
renamed into place; with ``overwrite`` each file is moved in atomically instead.
An interrupted run leaves no half-written file. The tables are written by pyarrow in
two background threads (CSV, Parquet; pyarrow releases the GIL) while the main thread
writes the truth parameter files; the manifest's sha256 are of the bytes as written.
"""

from __future__ import annotations

import contextlib
import hashlib
import io
import json
import os
import queue
import shutil
import threading
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np
import pandas as pd
import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.csv as pacsv
import pyarrow.parquet as pq

from gazeshare.errors import InputError
from gazeshare._io import new_temp_dir
from gazeshare.model import bvh_text
from gazeshare.model import file_record

FORMATS = ("csv", "parquet")
TRUTH_CREATED_UTC = "2026-01-01T00:00:00Z"
"""``created_utc`` of synthetic truth files: the synthetic session epoch (reproducible bytes)."""


def _arrow(df: pd.DataFrame) -> pa.Table:
    table = pa.Table.from_pandas(df, preserve_index=False)
    # NaN -> null, so CSV cells of lost samples are empty (docs/conventions.md)
    cols = []
    for col in table.columns:
        if pa.types.is_floating(col.type):
            arr = col.combine_chunks() if col.num_chunks != 1 else col.chunk(0)
            np_arr = arr.to_numpy(zero_copy_only=False)
            col = pa.array(np_arr, type=col.type, mask=np.isnan(np_arr))
        cols.append(col)
    return pa.table(cols, names=table.column_names).replace_schema_metadata(None)


_CSV_ROWS_PER_PART = 262_144


def _csv_table(df: pd.DataFrame, table: pa.Table | None = None):
    """The header line and the Arrow table of ``df`` (``table``: already converted)."""
    for name in df.columns:
        if any(c in str(name) for c in ',"\n'):
            raise ValueError(f"column name {name!r} cannot be written without quoting")
    table = _arrow(df) if table is None else table
    for name, col in zip(table.column_names, table.columns):
        if _has_unquotable(col):
            raise ValueError(f"column {name!r} holds a value with a comma, quote or "
                             "newline; it cannot be written without quoting")
    return (",".join(map(str, df.columns)) + "\n").encode("utf-8"), table


def _has_unquotable(col) -> bool:
    def bad(values) -> bool:
        return bool(pa.compute.any(pa.compute.match_substring_regex(values, r'[,"\n\r]'))
                    .as_py())

    if pa.types.is_dictionary(col.type):
        # a clean dictionary means clean values (a dictionary is small; the column is not)
        if not any(bad(chunk.dictionary.cast(pa.string())) for chunk in col.chunks):
            return False
        return bad(col.cast(pa.string()))
    return pa.types.is_string(col.type) and bad(col)


def _repetitive_columns(table: pa.Table) -> tuple:
    """Numeric columns whose values repeat (judged on the first 65,536 rows): targets,
    ages, trial numbers, onsets. They are formatted once per distinct value."""
    out = []
    for i, col in enumerate(table.columns):
        if pa.types.is_floating(col.type) or pa.types.is_integer(col.type):
            head = col.slice(0, 65_536).drop_null().to_numpy()
            if head.size and np.unique(head).size <= 0.5 * head.size:
                out.append(i)
    return tuple(out)


def _as_text(col) -> pa.ChunkedArray:
    """A numeric column as the very strings the CSV writer would print (it formats with the
    same cast), formatting each distinct value once: hash (bit-exact, so -0 stays -0), cast
    the distinct values, take."""
    enc = pc.dictionary_encode(col.combine_chunks())
    return pa.chunked_array([pc.take(pc.cast(enc.dictionary, pa.string()), enc.indices)])


def _csv_part(table, repetitive=()) -> pa.Buffer:
    if repetitive:
        cols = list(table.columns)
        for i in repetitive:
            cols[i] = _as_text(cols[i])
        table = pa.table(cols, names=table.column_names)
    # an Arrow output stream, so the formatting threads never take the GIL
    sink = pa.BufferOutputStream()
    pacsv.write_csv(table, sink, pacsv.WriteOptions(include_header=False, quoting_style="none",
                                                   batch_size=65536))
    return sink.getvalue()


def _write_csv_to(df: pd.DataFrame, fh, table: pa.Table | None = None) -> None:
    """Header line, then the rows formatted by pyarrow in parallel parts, written in order."""
    header, table = _csv_table(df, table)
    fh.write(header)
    n = table.num_rows
    repetitive = _repetitive_columns(table)
    parts = [table.slice(i, _CSV_ROWS_PER_PART) for i in range(0, n, _CSV_ROWS_PER_PART)]
    if len(parts) <= 1:
        for part in parts:
            fh.write(_csv_part(part, repetitive))
        return
    workers = max(1, min(4, os.cpu_count() or 1))
    with ThreadPoolExecutor(max_workers=workers) as pool:
        for i in range(0, len(parts), 2 * workers):  # bounded: a few parts in memory at once
            for data in pool.map(_csv_part, parts[i:i + 2 * workers],
                                 [repetitive] * len(parts[i:i + 2 * workers])):
                fh.write(data)


def csv_bytes(df: pd.DataFrame) -> bytes:
    """A table as CSV bytes: header line, no quotes, empty cells for missing values."""
    buf = io.BytesIO()
    _write_csv_to(df, buf)
    return buf.getvalue()


class _HashingWriter:
    """A binary file that also hashes what goes through it (sha256, size)."""

    def __init__(self, fh):
        self._fh = fh
        self._hash = hashlib.sha256()
        self.size = 0

    def write(self, data) -> int:
        self._hash.update(data)  # releases the GIL for large blocks
        self.size += len(data)
        return self._fh.write(data)

    def record(self) -> dict:
        return {"bytes": self.size, "sha256": self._hash.hexdigest()}


def _bytes_record(data: bytes) -> dict:
    return {"bytes": len(data), "sha256": hashlib.sha256(data).hexdigest()}


def _new_csv(df: pd.DataFrame, path: Path, table: pa.Table | None = None) -> dict:
    """Write a CSV into the fresh temporary folder; its manifest record."""
    with open(path, "xb") as fh:
        out = _HashingWriter(fh)
        _write_csv_to(df, out, table)
    return out.record()


def _new_parquet(path: Path, table: pa.Table) -> dict:
    """Write an Arrow table as Parquet into the fresh temporary folder; its manifest record."""
    if path.exists():
        raise FileExistsError(str(path))
    # by name, so pyarrow writes without the GIL; hashed from the page cache afterwards
    pq.write_table(table, str(path), compression="zstd", use_dictionary=_dictionary_columns(table),
                   write_statistics=True, store_schema=False)
    rec = file_record(path)
    return {"bytes": rec["bytes"], "sha256": rec["sha256"]}


_NEW_FILE = os.O_WRONLY | os.O_CREAT | os.O_EXCL | getattr(os, "O_CLOEXEC", 0)


def _new_bytes(path: Path, data: bytes) -> dict:
    """Create ``path`` (it must not exist) holding ``data``; its manifest record."""
    fd = os.open(path, _NEW_FILE, 0o666)
    try:
        view = memoryview(data)
        while view:
            view = view[os.write(fd, view):]
    finally:
        os.close(fd)
    return _bytes_record(data)


def _dictionary_columns(table: pa.Table) -> list:
    """Columns worth dictionary encoding: not floats, or floats with few distinct values
    (judged on the first 100,000; noisy angles are not, and trying costs seconds)."""
    out = []
    for name, col in zip(table.column_names, table.columns):
        if not pa.types.is_floating(col.type):
            out.append(name)
            continue
        head = col.slice(0, 100_000).to_numpy()
        if head.size and np.unique(head).size < 0.05 * head.size:
            out.append(name)
    return out


def _json_text(obj) -> str:
    return json.dumps(obj, indent=2, ensure_ascii=False, allow_nan=False) + "\n"


def _truth_doc_provenance(cohort, sid, row):
    return {
        "created_utc": TRUTH_CREATED_UTC,
        "counts": {"subjects": 1, "trials": int(cohort.config["n_trials"])},
        "notes": "synthetic truth drawn by gazeshare.data_synthetic; created_utc is the "
                 "synthetic session epoch, so the same seed gives the same bytes",
        "extra": {"generator": cohort.config["generator"], "seed": cohort.config["seed"],
                  "subject": sid, "group": str(row["group"]),
                  "age_years": float(row["age_years"]),
                  "head_mover": bool(row["head_mover"]),
                  "head_propensity": float(row["head_propensity"])},
    }


def check_out_dir(out_dir, *, overwrite: bool = False) -> Path:
    """``out_dir`` as a Path if a cohort may be written there (new, empty, or ``overwrite``);
    otherwise an InputError. The CLI calls it before sampling, so it fails at once."""
    out = Path(out_dir)
    if out.exists() and not out.is_dir():
        raise InputError(f"{out}: exists and is not a folder")
    if out.is_dir() and any(out.iterdir()) and not overwrite:
        raise InputError(f"{out}: folder is not empty; choose another or pass overwrite "
                         "(--overwrite)")
    return out


def write_cohort(cohort, out_dir, *, formats=FORMATS, lab_formats: bool = True,
                 overwrite: bool = False, progress=None) -> list:
    """Write ``cohort`` under ``out_dir``; return the written paths (relative, sorted).

    Files: ``recordings.{csv,parquet}`` (unless endpoints only),
    ``endpoints.{csv,parquet}``, ``truth/<subject>.json`` (parameter files),
    ``truth/cohort.csv``, ``truth/trials.csv``, ``truth/events.csv``,
    ``lab/<subject>/{mocap.bvh,gaze.csv,blinks.csv,trials.csv,clocks.json}``
    (``lab_formats``) and ``manifest.json`` (config and sha256 of every file).
    An existing non-empty ``out_dir`` is refused unless ``overwrite``.
    """
    formats = tuple(formats)
    bad = [f for f in formats if f not in FORMATS]
    if bad or not formats:
        raise ValueError(f"formats must be a non-empty subset of {FORMATS}, got {formats!r}")
    out = check_out_dir(out_dir, overwrite=overwrite)
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = new_temp_dir(out)  # .NAME.XXXXXXXX.gz-tmp; a killed run's leftovers swept first
    records = {}  # relative path -> {"bytes", "sha256"}
    try:
        (tmp / "truth").mkdir()
        jobs = []  # (relative stem, table, formats), written in this order
        for name, df in (("recordings", cohort.recordings), ("endpoints", cohort.endpoints)):
            if df is not None:
                jobs.append((name, df, [f for f in FORMATS if f in formats]))
        jobs += [(f"truth/{name}", df, ["csv"]) for name, df in
                 (("cohort", cohort.summary), ("trials", cohort.trials), ("events", cohort.events))]
        stop = threading.Event()
        handoff = queue.Queue()  # (stem, Arrow table) for Parquet; None: no more

        def csv_chain():  # converts every table once; hands it on for Parquet
            done = {}
            try:
                for stem, df, fmts in jobs:
                    if stop.is_set():
                        break
                    table = _arrow(df)
                    if "parquet" in fmts:
                        handoff.put((stem, table))
                    if "csv" in fmts:
                        done[f"{stem}.csv"] = _new_csv(df, tmp / f"{stem}.csv", table)
                    del table
            except BaseException:
                stop.set()
                raise
            finally:
                handoff.put(None)
            return done

        def parquet_chain():
            done = {}
            try:
                while (item := handoff.get()) is not None:
                    stem, table = item
                    del item
                    if not stop.is_set():
                        done[f"{stem}.parquet"] = _new_parquet(tmp / f"{stem}.parquet", table)
                    del table
            except BaseException:
                stop.set()
                raise
            return done

        # pyarrow formats and compresses the tables without the GIL (CSV and Parquet side
        # by side) while this thread draws up the truth files (pure Python)
        with ThreadPoolExecutor(max_workers=2) as pool:
            chains = [pool.submit(csv_chain), pool.submit(parquet_chain)]
            try:
                records.update(_write_truth_files(cohort, tmp / "truth", stop))
                if lab_formats:
                    records.update(_write_lab_files(cohort, tmp / "lab"))
            except BaseException:
                stop.set()
                raise
            for chain in chains:
                records.update(chain.result())  # the first error, if any, is raised here
        if progress is not None:
            progress(1)
        written = sorted(records)
        manifest = {"format": "gazeshare.synthetic_cohort", "schema_version": 1,
                    "config": cohort.config,
                    "files": {rel: records[rel] for rel in written}}
        _new_bytes(tmp / "manifest.json", _json_text(manifest).encode("utf-8"))
        written.append("manifest.json")
        os.sync()  # once for the whole folder, instead of one fsync per file
        _move_into(tmp, out, written)
    finally:
        with contextlib.suppress(FileNotFoundError):
            shutil.rmtree(tmp)
    return sorted(written)


def _write_truth_files(cohort, folder: Path, stop: threading.Event | None = None) -> dict:
    """``truth/<subject>.json`` for every subject: the bytes ``save_params`` writes.

    Each document is validated as the loader would (``params_to_dict``) before it is
    written; the files are new names in the fresh temporary folder.
    """
    from gazeshare.model import dumps_params, params_to_dict

    out = {}
    for row in cohort.summary.to_dict("records"):
        if stop is not None and stop.is_set():  # a table failed: the error comes from there
            break
        sid = row["subject"]
        path = folder / f"{sid}.json"
        doc = params_to_dict(cohort.truth[sid], provenance=_truth_doc_provenance(cohort, sid, row),
                             source=str(path))
        out[f"truth/{sid}.json"] = _new_bytes(path, dumps_params(doc).encode("utf-8"))
    return out


def _write_lab_files(cohort, folder: Path) -> dict:
    from ._lab import SKELETON

    out = {}
    for sid, rec in cohort.lab.items():
        sub = folder / sid
        sub.mkdir(parents=True)
        rel = f"lab/{sid}/"
        out[rel + "mocap.bvh"] = _new_bytes(
            sub / "mocap.bvh",
            bvh_text(SKELETON, rec.bvh_frames, rec.bvh_frame_time_s).encode("ascii"))
        for name, df in (("gaze.csv", rec.gaze), ("blinks.csv", rec.blinks),
                         ("trials.csv", rec.trials)):
            out[rel + name] = _new_csv(df, sub / name)
        out[rel + "clocks.json"] = _new_bytes(sub / "clocks.json",
                                              _json_text(rec.clocks).encode("utf-8"))
    return out


def _move_into(tmp: Path, out: Path, written: list) -> None:
    """Put the complete cohort folder ``tmp`` at ``out``: a new or empty ``out`` is renamed
    into place; an existing one (``overwrite``: the CLI's rule allowed it, or --force) is
    replaced as a whole in one atomic exchange, so nothing of what was there before stays
    (a file of an earlier cohort, or with --force one gazeshare did not write)."""
    from gazeshare._io import replace_into, swap_in_dir

    del written  # every file is in tmp
    if not out.exists() or (out.is_dir() and not any(out.iterdir())):
        replace_into(tmp, out)  # the whole folder appears at once (the record told first)
        return
    swap_in_dir(tmp, out, durable=False)  # the caller has synced the files
