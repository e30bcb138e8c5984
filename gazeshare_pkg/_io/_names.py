"""The names every part of ``gazeshare._io`` shares: the temporary mark, the output-set
journal, and one-line messages (imported by the reader and the writer alike, so neither
imports the other at module level)."""

from __future__ import annotations

import errno
import os

TEMP_MARK = ".gz-tmp"
"""In the name of every temporary file or folder gazeshare writes; never read as input."""
JOURNAL = ".gazeshare-commit" + TEMP_MARK
"""A folder's list of the renames of an output set being swapped in (``gazeshare._io``'s
``output_set``): a reader finishes the swap before it reads a file of the set."""

_LINE_BREAKS = "\n\r\x00\x0b\x0c\x1c\x1d\x1e\x85\u2028\u2029"


def one_line(text) -> str:
    """``text`` with line breaks escaped, so that a file name never splits an error line."""
    text = str(text)
    return text.encode("unicode_escape").decode("ascii") if any(
        c in text for c in _LINE_BREAKS) else text


def os_error_line(exc: OSError, source=None) -> str:
    """One line for an :class:`OSError`: ``<file>: <reason>`` (the file from ``exc`` if any)."""
    name = source if source is not None else exc.filename
    reason = exc.strerror or str(exc) or type(exc).__name__
    if exc.errno == errno.ELOOP:
        reason = "a loop of symbolic links (or too many levels of them)"
    elif exc.errno == errno.EEXIST and name is not None and os.path.isfile(name):
        # mkdir of an output's folder where a file of that name stands
        reason = "a file, where a folder of the output's path should be"
    reason = one_line(reason)
    if exc.filename2 is not None:
        return f"{one_line(name)} -> {one_line(exc.filename2)}: {reason}"
    return f"{one_line(name)}: {reason}" if name is not None else reason
