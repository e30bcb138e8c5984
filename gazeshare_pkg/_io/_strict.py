"""Strict, bounded reading of every input file: one opener, one JSON reader, typed field checks.

Standard library only (every layer imports it: the runtime without JAX, the model without
anything of ours). Every refusal is one :class:`InputError` line naming the file:

- :func:`open_input` opens an input file. It refuses what is not a regular file (a FIFO, a
  device, a socket, a folder) at once, without blocking; a symlink loop, a missing file or a
  permission problem is one line; the size is capped per format before anything is read.
- :func:`read_input_bytes` / :func:`read_input_text` read a whole file through it, at most
  ``max_bytes``. Text is UTF-8; a UTF-8 byte-order mark is accepted (and dropped) by every
  reader alike; anything else that is not UTF-8 is refused with its line and byte offset.
- :func:`parse_json` / :func:`read_json` read JSON: nesting, number length and size capped,
  duplicate keys refused, ``NaN``/``Infinity`` kept as :class:`NonFinite` markers so that the
  typed checks of :class:`Checker` refuse them by field name (a reader that accepts
  ``-Infinity``, like a speech level of digital silence, says so explicitly).
- :class:`Checker` holds the typed field checks of the parameter-file loader (objects with
  closed key sets, numbers in a :class:`Range`, integers, strings, booleans); the scene,
  skeleton-map, clocks and column-map readers use the same ones.

Temporary outputs carry :data:`TEMP_MARK` in their name (see :mod:`gazeshare._io`);
:func:`open_input` refuses such a file as input.
"""

from __future__ import annotations

import difflib
import errno
import hashlib
import json
import math
import os
import re
import stat
from dataclasses import dataclass

from gazeshare.errors import InputError

MAX_DEPTH = 64
"""Deepest nesting accepted in any JSON input (real files nest 4 or 5 levels)."""
MAX_NUMBER_CHARS = 100
"""Longest number literal accepted in JSON (a float has 17 significant digits)."""
MAX_JSON_BYTES = 1 << 20
"""Default size cap of a JSON input file (scene, skeleton map, clocks, column map)."""

from ._names import JOURNAL, TEMP_MARK, one_line, os_error_line  # noqa: F401  (re-exported)


# ---------------------------------------------------------------------------
# Messages (everything one line).


def join(path: str, name: str) -> str:
    return f"{path}.{name}" if path else name


def key_text(key) -> str:
    return key if re.fullmatch(r"[A-Za-z_][A-Za-z0-9_]*", key) else json.dumps(key)


def short(text: str, limit: int = 40) -> str:
    return text if len(text) <= limit else text[: limit - 3] + "..."


def num_text(value) -> str:
    return repr(float(value)) if isinstance(value, float) else str(value)


def describe(value) -> str:
    """A short, one-line description of a JSON value for an error message."""
    if value is None:
        return "null"
    if isinstance(value, bool):
        return f"{'true' if value else 'false'} (a boolean)"
    if isinstance(value, NonFinite):
        return value.text
    if isinstance(value, str):
        return f"a string ({short(json.dumps(value))})"
    if isinstance(value, int) and value.bit_length() > 64:
        return f"an integer of {len(str(abs(value)))} digits"
    if isinstance(value, (int, float)):
        return short(num_text(value))
    if isinstance(value, list):
        return f"a list of {len(value)}"
    if isinstance(value, dict):
        return "an object"
    return type(value).__name__


# ---------------------------------------------------------------------------
# Opening input files.

_KIND = ((stat.S_ISDIR, "a folder"), (stat.S_ISFIFO, "a FIFO (named pipe)"),
         (stat.S_ISCHR, "a character device"), (stat.S_ISBLK, "a block device"),
         (stat.S_ISSOCK, "a socket"))


def _what_kind(mode: int) -> str:
    for test, name in _KIND:
        if test(mode):
            return name
    return "not a regular file"


def _too_large(source, what, size, max_bytes):
    return InputError(f"{source}: file is too large for {what} ({size} bytes; the limit is "
                      f"{max_bytes})")


def open_input(path, *, what: str = "an input file", max_bytes: int | None = None):
    """Open ``path`` for binary reading; refuse anything but a regular file, in one line.

    Never blocks (a FIFO is refused, not opened for reading), follows symlinks (a loop is
    one line), refuses gazeshare's own temporary files, and refuses files larger than
    ``max_bytes`` before reading. Returns an unbuffered-safe ``io.BufferedReader``.
    """
    source = one_line(os.fspath(path))
    if TEMP_MARK in os.path.basename(os.fspath(path)):
        raise InputError(f"{source}: is a temporary file left by gazeshare (its name holds "
                         f"{TEMP_MARK!r}), not {what}")
    _whole_set(path)
    flags = os.O_RDONLY | getattr(os, "O_NONBLOCK", 0) | getattr(os, "O_NOCTTY", 0) \
        | getattr(os, "O_CLOEXEC", 0)
    try:
        fd = os.open(path, flags)
    except OSError as exc:
        try:  # a socket cannot be opened at all: say what it is
            mode = os.stat(path).st_mode
        except (OSError, ValueError):
            mode = stat.S_IFREG
        if not stat.S_ISREG(mode):
            raise InputError(f"{source}: cannot read: is {_what_kind(mode)}, not {what}") \
                from None
        reason = "a loop of symbolic links" if exc.errno == errno.ELOOP else \
            one_line(exc.strerror or exc)
        raise InputError(f"{source}: cannot read: {reason}") from None
    except (ValueError, TypeError) as exc:  # an embedded NUL byte
        raise InputError(f"{source}: not a usable file name ({one_line(exc)})") from None
    try:
        st = os.fstat(fd)
        if not stat.S_ISREG(st.st_mode):
            raise InputError(f"{source}: cannot read: is {_what_kind(st.st_mode)}, not {what}")
        if max_bytes is not None and st.st_size > max_bytes:
            raise _too_large(source, what, st.st_size, max_bytes)
        os.set_blocking(fd, True)
        return os.fdopen(fd, "rb")
    except BaseException:
        os.close(fd)
        raise


def _whole_set(path) -> None:
    """Before a file is read: when it belongs to an output set a killed gazeshare left half
    swapped in (a journal beside it), the swap is completed first (or refused, one line), so
    that a reader of several files of the set never sees old and new ones mixed."""
    try:
        folder, name = os.path.split(os.path.realpath(os.fsdecode(os.fspath(path))))
        if not os.path.lexists(os.path.join(folder, JOURNAL)):
            return
    except (OSError, ValueError, TypeError):
        return  # a name the opener refuses, with its own line
    from ._atomic import finish_set

    finish_set(folder, reading=name)


def check_input(path, *, what: str = "an input file", max_bytes: int | None = None) -> None:
    """:func:`open_input` and close: for libraries that want a file name (pyarrow, soundfile)."""
    open_input(path, what=what, max_bytes=max_bytes).close()


def distinct_inputs(paths) -> None:
    """Refuses a file or folder given twice (also under another name, through a link, or
    as a copy with the same bytes): its trials would be read twice, as another block of
    the same subject."""
    seen, sizes = {}, {}
    for p in paths:
        try:
            st = os.stat(p)
        except OSError:
            continue  # the reader names a missing or unreadable input
        key = (st.st_dev, st.st_ino)
        if key in seen:
            same = "" if str(seen[key]) == str(p) else f" (the same file as {seen[key]})"
            raise InputError(f"{p}: given twice{same}; give each input once")
        seen[key] = p
        if stat.S_ISREG(st.st_mode) and st.st_size:
            sizes.setdefault(st.st_size, []).append(p)
    # two recordings of the same length are rare: only those are hashed
    for same_size in (ps for ps in sizes.values() if len(ps) > 1):
        digests = {}
        for p in same_size:
            d = _digest(p)
            if d is not None and d in digests:
                raise InputError(f"{one_line(os.fspath(p))}: the same bytes as "
                                 f"{one_line(os.fspath(digests[d]))} (a copy); give each "
                                 "recording once")
            digests.setdefault(d, p)


def _digest(path) -> str | None:
    """The SHA-256 of a file's bytes (None when it cannot be read: the reader says why)."""
    try:
        with open(path, "rb") as fh:
            return sha256_of(fh)[0]
    except OSError:
        return None


_HASH_CHUNK = 1 << 20


def sha256_of(fh) -> tuple[str, int]:
    """``(hex SHA-256, byte count)`` of what is left to read in the binary file ``fh``,
    read in chunks (a pipe too, whose size no stat knows)."""
    digest = hashlib.sha256()
    size = 0
    while chunk := fh.read(_HASH_CHUNK):
        digest.update(chunk)
        size += len(chunk)
    return digest.hexdigest(), size


def read_input_bytes(path, *, what: str = "an input file", max_bytes: int = MAX_JSON_BYTES) \
        -> bytes:
    """The whole file, at most ``max_bytes`` (a file that grows past it is refused)."""
    source = one_line(os.fspath(path))
    with open_input(path, what=what, max_bytes=max_bytes) as fh:
        try:
            # read what fstat says is there (a buffer of max_bytes would be allocated up
            # front), then whatever the file grew by, up to the cap
            size = os.fstat(fh.fileno()).st_size
            parts = [fh.read(size + 1)]
            total = len(parts[0])
            while total <= max_bytes and len(parts[-1]) and total > size:
                parts.append(fh.read(min(1 << 20, max_bytes + 1 - total)))
                total += len(parts[-1])
            data = b"".join(parts) if len(parts) > 1 else parts[0]
        except OSError as exc:
            raise InputError(f"{source}: cannot read: {one_line(exc.strerror or exc)}") from None
    if len(data) > max_bytes:
        raise _too_large(source, what, f"more than {max_bytes}", max_bytes)
    return data


def decode_utf8(data: bytes, source: str) -> str:
    """UTF-8 text of ``data``; a leading byte-order mark is dropped; anything else refused."""
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError as exc:
        line = data.count(b"\n", 0, exc.start) + 1
        hint = " (it looks like UTF-16; save it as UTF-8)" if data[:2] in (
            b"\xff\xfe", b"\xfe\xff") else ""
        raise InputError(f"{source}: not UTF-8 text (byte 0x{data[exc.start]:02x} "
                         f"at offset {exc.start}, line {line}){hint}") from None
    return text[1:] if text.startswith("\ufeff") else text


def read_input_text(path, *, what: str = "an input file", max_bytes: int = MAX_JSON_BYTES) -> str:
    """:func:`read_input_bytes` decoded by :func:`decode_utf8`."""
    return decode_utf8(read_input_bytes(path, what=what, max_bytes=max_bytes),
                       one_line(os.fspath(path)))


# ---------------------------------------------------------------------------
# JSON.


class NonFinite:
    """Stand-in for NaN/Infinity (Python's json accepts them; our formats do not)."""

    __slots__ = ("text",)

    def __init__(self, text):
        self.text = text

    def __repr__(self):
        return self.text

    @property
    def value(self) -> float:
        """The float it stands for (NaN for a number too long to read)."""
        t = self.text
        return -math.inf if t == "-Infinity" else math.inf if t == "Infinity" else math.nan


class JSONObject(dict):
    """A JSON object that remembers keys that appeared more than once."""

    __slots__ = ("duplicates",)


class _Refused(Exception):
    pass


def _object_pairs(pairs, found=None):
    obj = JSONObject(pairs)
    if len(obj) != len(pairs):
        seen, dups = set(), []
        for key, _ in pairs:
            if key in seen and key not in dups:
                dups.append(key)
            seen.add(key)
        obj.duplicates = dups
        # the last value wins, as for a plain dict; the walk in parse_json names the key
        if found is not None:
            found.append(True)
    return obj


def _parse_float(text):
    if len(text) > MAX_NUMBER_CHARS:
        return NonFinite(f"a number too long ({len(text)} characters; the limit is "
                         f"{MAX_NUMBER_CHARS})")
    value = float(text)
    return value if math.isfinite(value) else NonFinite(text)


def _parse_int(text):
    if len(text) > MAX_NUMBER_CHARS:
        return NonFinite(f"an integer too large ({len(text)} digits; the limit is "
                         f"{MAX_NUMBER_CHARS})")
    return int(text)


def _walk(doc, max_depth):
    """(path, problem) of the first duplicate key or too-deep nesting, else None (no recursion)."""
    stack = [(doc, "", 0)]
    while stack:
        value, path, depth = stack.pop()
        if isinstance(value, dict):
            if depth >= max_depth:
                return path, f"invalid JSON: nested too deeply (the limit is {max_depth} levels)"
            dups = getattr(value, "duplicates", None)
            if dups:
                return join(path, key_text(dups[0])), "duplicate key"
            stack.extend((v, join(path, key_text(k)), depth + 1)
                         for k, v in reversed(value.items()))
        elif isinstance(value, list):
            if depth >= max_depth:
                return path, f"invalid JSON: nested too deeply (the limit is {max_depth} levels)"
            stack.extend((v, f"{path}[{i}]", depth + 1)
                         for i, v in reversed(list(enumerate(value))))
    return None


# a high surrogate escape (and its low pair, if any), or a low one on its own; an even run
# of backslashes before it is escaped backslashes, not the escape's own
_SURROGATE = re.compile(r"(?<!\\)((?:\\\\)*)\\u([dD][89abAB][0-9a-fA-F]{2})"
                        r"(\\u[dD][c-fC-F][0-9a-fA-F]{2})?"
                        r"|(?<!\\)((?:\\\\)*)\\u([dD][c-fC-F][0-9a-fA-F]{2})")


def _refuse_lone_surrogates(text: str, source: str) -> None:
    """A ``\\ud800`` escape without its pair is no character: refused, not decoded into a
    string nothing can print or write."""
    for m in _SURROGATE.finditer(text):
        lone = m.group(2) if m.group(2) and not m.group(3) else m.group(5)
        if lone:
            line = text.count("\n", 0, m.start()) + 1
            raise InputError(f"{source}: invalid JSON at line {line}: a lone surrogate escape "
                             f"\\u{lone} (half of a character pair, not a character)")


def parse_json(text: str, source: str, *, max_depth: int = MAX_DEPTH, duplicates: bool = False):
    """Decode JSON ``text``; one :class:`InputError` line for anything our formats refuse.

    Objects are :class:`JSONObject` (dicts); ``NaN``/``Infinity`` are :class:`NonFinite`;
    numbers longer than :data:`MAX_NUMBER_CHARS` and nesting deeper than ``max_depth`` are
    refused; so is a duplicate key, naming it, unless ``duplicates=True`` (the caller checks
    them per field, as the parameter-file loader does).
    """
    if "\\u" in text:
        _refuse_lone_surrogates(text, source)
    found = []  # per call (thread-safe): whether any object had a duplicate key
    try:
        doc = json.loads(text, object_pairs_hook=lambda pairs: _object_pairs(pairs, found),
                         parse_constant=NonFinite,
                         parse_float=_parse_float, parse_int=_parse_int)
    except json.JSONDecodeError as exc:
        raise InputError(f"{source}: invalid JSON at line {exc.lineno} column {exc.colno}: "
                         f"{exc.msg}") from None
    except RecursionError:
        raise InputError(f"{source}: invalid JSON: nested too deeply (the limit is {max_depth} "
                         "levels)") from None
    except _Refused as exc:
        raise InputError(f"{source}: invalid JSON: {exc}") from None
    except ValueError as exc:
        raise InputError(f"{source}: invalid JSON: {one_line(exc)}") from None
    # the walk (in Python) only when needed: a duplicate was seen, or enough brackets
    # for the nesting to pass the limit
    if not found and text.count("[") + text.count("{") < max_depth:
        return doc
    problem = _walk(doc, max_depth)
    if problem is not None and (not duplicates or problem[1] != "duplicate key"):
        path, what = problem
        raise InputError(f"{source}: {path}: {what}" if path else f"{source}: {what}")
    return doc


def read_json(path, *, what: str = "a JSON file", max_bytes: int = MAX_JSON_BYTES,
              max_depth: int = MAX_DEPTH, duplicates: bool = False):
    """:func:`read_input_text` then :func:`parse_json`: the one way to read a JSON input file."""
    source = one_line(os.fspath(path))
    return parse_json(read_input_text(path, what=what, max_bytes=max_bytes), source,
                      max_depth=max_depth, duplicates=duplicates)


# ---------------------------------------------------------------------------
# Typed field checks.


def _g(x: float) -> str:
    return f"{x:g}"


@dataclass(frozen=True)
class Range:
    """Allowed values of a number: bounds (``None``: unbounded) and whether they are open."""

    low: float | None = None
    high: float | None = None
    low_open: bool = False
    high_open: bool = False
    meaning: str = "a number"

    def contains(self, x: float) -> bool:
        if self.low is not None and (x <= self.low if self.low_open else x < self.low):
            return False
        if self.high is not None and (x >= self.high if self.high_open else x > self.high):
            return False
        return True

    def describe(self) -> str:
        lo, hi = self.low, self.high
        if lo is not None and hi is not None:
            return (f"in {'(' if self.low_open else '['}{_g(lo)}, {_g(hi)}"
                    f"{')' if self.high_open else ']'}")
        if lo is not None:
            return f"{'>' if self.low_open else '>='} {_g(lo)}"
        if hi is not None:
            return f"{'<' if self.high_open else '<='} {_g(hi)}"
        return "finite"


ANY = Range()
POSITIVE = Range(0.0, low_open=True, meaning="a positive number")
NON_NEGATIVE = Range(0.0, meaning="a number >= 0")


class Checker:
    """Typed field checks; every failure is ``<source>: <dotted.field>: <what is wrong>``.

    ``label`` formats the field in messages (the scene reader writes ``field 'a.b'``).
    """

    def __init__(self, source: str, label=None):
        self.source = one_line(source)
        self.label = label

    def fail(self, path: str, what: str):
        if path and self.label is not None:
            path = self.label(path)
        raise InputError(f"{self.source}: {path}: {what}" if path else f"{self.source}: {what}")

    def obj(self, value, path: str, *, required=(), optional=(), closed=True, hint=None) -> dict:
        if not isinstance(value, dict):
            self.fail(path, f"must be an object, got {describe(value)}")
        if getattr(value, "duplicates", None):
            self.fail(join(path, key_text(value.duplicates[0])), "duplicate key")
        if closed:
            allowed = tuple(required) + tuple(optional)
            for key in value:
                if key not in allowed:
                    close = difflib.get_close_matches(key, allowed, n=1)
                    tip = (f" (did you mean {join(path, close[0])}?)" if close
                           else f"; expected {', '.join(allowed)}" if len(allowed) <= 8
                           else f" ({hint})" if hint else "")
                    self.fail(join(path, key_text(key)), "unknown key" + tip)
        for key in required:
            if key not in value:
                self.fail(join(path, key), "missing (required)")
        return value

    def number(self, value, path: str, rule: Range = ANY, *, shown: str | None = None) -> float:
        """A number (JSON's, or one :func:`parse_number` read from text), finite and in
        ``rule``. ``shown``: how the input wrote it (default: the value itself)."""
        if isinstance(value, NonFinite):
            self.fail(path, f"must be a finite number, got {value.text}")
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            self.fail(path, f"must be a number, got {describe(value)}")
        try:
            x = float(value)
        except OverflowError:
            self.fail(path, "must be a finite number, got an integer too large for a float")
        shown = short(num_text(value)) if shown is None else shown
        if not math.isfinite(x):
            self.fail(path, f"must be a finite number, got {shown}")
        if not rule.contains(x):
            self.fail(path, f"must be {rule.describe()}, got {shown}")
        return x

    def integer(self, value, path: str, minimum=0, maximum=None) -> int:
        if isinstance(value, bool) or not isinstance(value, int):
            self.fail(path, f"must be an integer, got {describe(value)}")
        if value < minimum:
            self.fail(path, f"must be >= {minimum}, got {describe(value)}")
        if maximum is not None and value > maximum:
            self.fail(path, f"must be <= {maximum}, got {describe(value)}")
        return value

    def string(self, value, path: str, pattern=None, example=None, *, nonempty=False) -> str:
        if not isinstance(value, str):
            self.fail(path, f"must be a string, got {describe(value)}")
        if nonempty and not value:
            self.fail(path, "must be a non-empty string")
        if pattern is not None and not pattern.fullmatch(value):
            self.fail(path, f"must look like {example}, got {short(json.dumps(value))}")
        return value

    def one_of(self, value, path: str, choices):
        """``value`` if it is one of ``choices`` (strings), else a refusal naming them."""
        if value not in choices:
            self.fail(path, f"must be one of {', '.join(choices)}, got "
                            f"{short(json.dumps(value))}")
        return value

    def boolean(self, value, path: str) -> bool:
        if not isinstance(value, bool):
            self.fail(path, f"must be true or false, got {describe(value)}")
        return value

    def array(self, value, path: str, n=None) -> list:
        if not isinstance(value, list):
            self.fail(path, f"must be a list, got {describe(value)}")
        if n is not None and len(value) != n:
            self.fail(path, f"must have {n} elements, got {len(value)}")
        return value

    def numbers(self, value, path: str, n=None, rule: Range = ANY) -> tuple:
        if not isinstance(value, list):
            self.fail(path, f"must be a list of {n if n is not None else ''} numbers, "
                      f"got {describe(value)}".replace("of  ", "of "))
        if n is not None and len(value) != n:
            self.fail(path, f"must have {n} elements, got {len(value)}")
        return tuple(self.number(v, f"{path}[{i}]", rule) for i, v in enumerate(value))

    def free_json(self, value, path: str, depth=0, max_depth=32):
        """Any JSON value (solver options, extra), but finite and without duplicate keys."""
        if depth > max_depth:
            self.fail(path, f"nested more than {max_depth} levels deep")
        if isinstance(value, NonFinite):
            self.fail(path, f"must be finite, got {value.text}")
        if isinstance(value, dict):
            self.obj(value, path, closed=False)
            return {k: self.free_json(v, join(path, key_text(k)), depth + 1, max_depth)
                    for k, v in value.items()}
        if isinstance(value, list):
            return [self.free_json(v, f"{path}[{i}]", depth + 1, max_depth)
                    for i, v in enumerate(value)]
        if isinstance(value, int) and not isinstance(value, bool):
            try:
                float(value)
            except OverflowError:
                self.fail(path, "integer too large for a float")
        return value
