"""The one reading discipline for the values inside an input file, whatever its format.

Every reader goes through these gates, so that a class of bad input is refused the same
way everywhere:

- :func:`parse_number` / :func:`parse_integer`: numbers written as text are ASCII
  decimal (no ``1_0``, no Arabic-Indic digits, no ``0x10``, no ``inf``/``nan`` words),
  finite, of bounded length and in the field's :class:`Range`.
- :func:`unique_names`: a header or a list of channel labels names each column once.
- :func:`numeric_values`: an array read by a library (pandas, scipy.io, h5py, pyxdf) is
  real numbers before use: no complex, boolean, text, object or sparse data where angles
  or times are expected; infinities refused, NaN only where the format means "lost".
- :func:`check_declared`: a size a file declares (samples, frames, bytes) fits the bytes
  really on disk, before anything is allocated for it.
- :func:`quote`: what a message shows of the input is at most :data:`QUOTE_CHARS`
  characters, on one line.
- :func:`folded_warnings`: what a third-party library warns or logs while it reads a file
  is held back; if the file is refused it is folded into the one error line, else it is
  passed on as the one-line warnings the command line prints.

Standard library only at import (numpy is imported where an array is checked).
"""

from __future__ import annotations

import contextlib
import logging
import re
import warnings

from gazeshare.errors import InputError

from ._strict import MAX_NUMBER_CHARS, ANY, Checker, Range, one_line

QUOTE_CHARS = 80
"""The most characters of the input any message quotes."""

_NUMBER = re.compile(r"[+-]?(?:[0-9]+(?:\.[0-9]*)?|\.[0-9]+)(?:[eE][+-]?[0-9]+)?")
_INTEGER = re.compile(r"[+-]?[0-9]+")


def clip(text, limit: int = QUOTE_CHARS) -> str:
    """``text`` for a message: one line, printable, at most ``limit`` characters of it."""
    text = str(text)
    shown = text if len(text) <= limit else text[: limit - 3] + "..."
    # a lone surrogate (a JSON "\\ud800") cannot be printed: escape it like a line break
    shown = shown.encode("utf-8", "backslashreplace").decode("utf-8")
    return one_line(shown)


def quote(text, limit: int = QUOTE_CHARS) -> str:
    """``text`` quoted for a message: one line, at most ``limit`` characters of it."""
    text = str(text)
    out = repr(clip(text, limit))
    return out + f" ({len(text)} characters)" if len(text) > limit else out


def parse_number(text, where: str, rule: Range = ANY, *, what: str = "a number") -> float:
    """A number written as text: ASCII decimal, finite, in ``rule``; else one line naming
    ``where`` (``file: line 3: column 'x'``)."""
    s = text.strip() if isinstance(text, str) else text
    if not isinstance(s, str) or len(s) > MAX_NUMBER_CHARS or not _NUMBER.fullmatch(s):
        raise InputError(f"{where}: {quote(text)} is not {what} (decimal digits 0-9, "
                         "optionally a sign, a point and an exponent)" if isinstance(text, str)
                         and len(text) <= MAX_NUMBER_CHARS else
                         f"{where}: {quote(text)} is not {what}" if isinstance(text, str) else
                         f"{where}: expected {what}, got {type(text).__name__}")
    return Checker(where).number(float(s), "", rule, shown=quote(s))  # finite, in rule


def parse_integer(text, where: str, minimum: int | None = None, maximum: int | None = None,
                  *, what: str = "an integer") -> int:
    """An integer written as text (ASCII digits, bounded length), in [minimum, maximum]."""
    s = text.strip() if isinstance(text, str) else text
    if not isinstance(s, str) or len(s) > 20 or not _INTEGER.fullmatch(s):
        raise InputError(f"{where}: {quote(text)} is not {what}")
    n = int(s)
    if (minimum is not None and n < minimum) or (maximum is not None and n > maximum):
        lo = "" if minimum is None else f">= {minimum}"
        hi = "" if maximum is None else f"<= {maximum}"
        raise InputError(f"{where}: must be {' and '.join(x for x in (lo, hi) if x)}, "
                         f"got {n}")
    return n


def unique_names(names, source: str, what: str = "column") -> None:
    """Refuse a header (or label list) that names one column twice, naming it."""
    seen = set()
    for i, name in enumerate(names):
        key = str(name).strip()
        if key in seen:
            raise InputError(f"{source}: {what} {quote(key)} appears more than once (the "
                             f"second time as {what} {i + 1}); each must be named once")
        seen.add(key)


def header_line(data: bytes) -> str:
    """The first line of a CSV's bytes as text (a byte-order mark and the line end dropped;
    at most its first MiB)."""
    if data.startswith(b"\xef\xbb\xbf"):
        data = data[3:]
    head = data[:data.find(b"\n")] if b"\n" in data[:1 << 20] else data[:1 << 20]
    return head.split(b"\r", 1)[0].decode("utf-8", errors="replace")


def check_row_lengths(data: bytes, n_columns: int, source: str, *, comment=None) -> None:
    """Every row of the comma-separated ``data`` (a header and its rows) has the header's
    ``n_columns`` fields: pandas fills a short row with NaN, which reads as lost samples
    (a last row without a line end was cut while the file was written or copied). Blank
    lines are skipped (pandas skips them), and lines starting with ``comment``."""
    if data.startswith(b"\xef\xbb\xbf"):
        data = data[3:]
    last = data[data.rfind(b"\n") + 1:]
    if last.strip() and last.count(b",") + 1 < n_columns:  # no line end: cut while written
        line = data.count(b"\n") + 1
        raise InputError(f"{source}: line {line}: row has "
                         f"{last.count(b',') + 1} of {n_columns} fields and no line end: the "
                         "file looks truncated")
    mark = comment.encode() if comment else None
    if b'"' not in data:  # no quoting: a row's fields are its commas plus one
        for k, line in enumerate(data.split(b"\n")):
            if line.strip() and not (mark and line.lstrip().startswith(mark)) and \
                    line.count(b",") + 1 != n_columns:
                _bad_row(source, k + 1, line.count(b",") + 1, n_columns)
        return
    import csv
    import io

    rows = csv.reader(io.StringIO(data.decode("utf-8", errors="replace"), newline=""))
    for row in rows:
        if row and any(f.strip() for f in row) and not (
                comment and row[0].lstrip().startswith(comment)) and len(row) != n_columns:
            _bad_row(source, rows.line_num, len(row), n_columns)


def _bad_row(source, line, n, n_columns):
    raise InputError(f"{source}: line {line}: the row has {n} of the header's {n_columns} "
                     "fields (a lost sample is an empty field between commas)")


def numeric_values(values, where: str, *, lost_ok: bool = True, what: str = "numbers"):
    """``values`` as a float64 array after the dtype gate; one line naming ``where`` if it
    holds complex, boolean, text or sparse data, or (``lost_ok=False``: NaN too) infinities."""
    import numpy as np

    if hasattr(values, "tocoo") or type(values).__module__.startswith("scipy.sparse"):
        raise InputError(f"{where}: is a sparse matrix, expected dense {what}")
    a = np.asarray(values)
    kind = a.dtype.kind
    if kind == "c":
        raise InputError(f"{where}: holds complex values, expected real {what}")
    if kind == "b":
        raise InputError(f"{where}: holds booleans (true/false), expected {what}")
    if kind not in "iuf":
        raise InputError(f"{where}: holds {_dtype_text(a.dtype)}, expected {what}")
    a = a.astype(np.float64, copy=False)
    if a.size:
        bad = np.isinf(a) if lost_ok else ~np.isfinite(a)
        if bad.any():
            i = int(np.argmax(bad.ravel()))
            raise InputError(f"{where}: value {i + 1} is {float(a.ravel()[i])!r}, expected finite "
                             f"{what}")
    return a


def _dtype_text(dtype) -> str:
    return {"O": "objects (text or mixed values)", "U": "text", "S": "bytes",
            "V": "records (a compound type)", "M": "dates", "m": "time deltas"}.get(
        dtype.kind, f"{dtype} values")


def check_declared(count, unit_bytes, available, source: str, what: str) -> None:
    """Refuse a declared ``count`` of items of ``unit_bytes`` each (at least) that cannot fit
    in the ``available`` bytes of the file, before anything is allocated for them."""
    need = int(count) * max(1, int(unit_bytes))
    if count < 0 or need > available:
        raise InputError(f"{source}: declares {int(count)} {what} ({need} bytes at least) "
                         f"but holds {int(available)} bytes: the file is damaged or cut short")


def warning_text(record) -> tuple:
    """``(who, text)`` of a held warning record: the library's top-level name (``python``
    for a Python warning routed through logging) and the first line of what it said."""
    if record.name == "py.warnings":  # "file:line: Category: message\n  source"
        text = str(record.args[0]) if record.args else record.getMessage()
        return "python", text.strip().splitlines()[0].split(": ", 1)[-1]
    return record.name.split(".", 1)[0], record.getMessage().strip()


class HeldWarnings(logging.Handler):
    """What libraries warn or log (WARNING and above), held back: folded into the error line
    when the input is refused (:meth:`fold`), else passed on or printed afterwards."""

    def __init__(self, formatter=None):
        super().__init__(logging.WARNING)
        if formatter is not None:
            self.setFormatter(formatter)
        self.records = []

    def emit(self, record):
        self.records.append(record)

    def fold(self, message: str) -> str:
        """``message (<library> said: <first> and N more)``; the held records are dropped."""
        if not self.records:
            return message
        who, text = warning_text(self.records[0])
        more = f" and {len(self.records) - 1} more" if len(self.records) > 1 else ""
        self.records.clear()
        return f"{message} ({who} said: {clip(text, 120)}{more})"


@contextlib.contextmanager
def folded_warnings(loggers=("pyxdf", "h5py", "scipy", "pandas", "pyarrow")):
    """Hold back what libraries warn or log while a file is read.

    On :class:`InputError` the first held text joins the message (``... (pyxdf said:
    ...)``, :meth:`HeldWarnings.fold`); on success each is passed on (Python warnings re-issued, log records re-logged),
    so the command line prints them as its one-line warnings.
    """
    held = HeldWarnings()
    logs = [logging.getLogger(n) for n in loggers]
    saved = [(lg.handlers[:], lg.propagate) for lg in logs]
    for lg in logs:
        lg.handlers[:] = [held]
        lg.propagate = False
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        try:
            yield
        except InputError as exc:
            held.records += [logging.makeLogRecord({"name": "python", "levelno": logging.WARNING,
                                                    "msg": str(w.message)}) for w in caught]
            raise InputError(held.fold(str(exc))) from None
        finally:
            for lg, (handlers, propagate) in zip(logs, saved):
                lg.handlers[:] = handlers
                lg.propagate = propagate
    for w in caught:
        warnings.warn_explicit(w.message, w.category, w.filename, w.lineno)
    for r in held.records:
        logging.getLogger(r.name).handle(r)
