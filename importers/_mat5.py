"""A dry run of ``scipy.io.loadmat`` over a MATLAB v5 .mat file, before loadmat reads it.

Two things need it:

- scipy's v5 reader looks a data element's type code up in a table without checking it.
  A damaged file whose number array claims a type that is not a number type (an
  ``miMATRIX``, an unused code) crashes the process (a segmentation fault) instead of
  raising. The dry run reads the file's elements in the order and with the rules that
  loadmat reads them, and refuses such a file first, naming the variable and the byte.
- loadmat returns a MATLAB ``logical`` array as ``uint8`` zeros and ones, so the dtype gate
  cannot tell it from numbers; the array flags can. The dry run collects the dotted paths
  (``trials.eye``, as a column map names them: struct fields add a component, struct and
  cell array entries do not) that hold a logical array anywhere.

Where loadmat would stop with an error of its own (a short file, a bad tag, a zlib error),
the dry run stops reading that variable and goes on with the next one, so every element
loadmat could reach is checked. Compressed elements are inflated as they are read, never
more than an element's declared data at a time, as loadmat does.
"""

from __future__ import annotations

import dataclasses
import struct
import zlib

MI_INT8, MI_INT32, MI_UINT32, MI_MATRIX, MI_COMPRESSED, MI_UTF8 = 1, 5, 6, 14, 15, 16
# The type codes scipy's reader has a dtype for: any other code in a number array's data
# is looked up in an unset slot of its table.
NUMBER_TYPES = frozenset({1, 2, 3, 4, 5, 6, 7, 9, 12, 13, 16, 17, 18})
N_TYPE_SLOTS = 20  # the size of that table: a char array's type code indexes it too
CELL, STRUCT, OBJECT, CHAR, SPARSE, FUNCTION, OPAQUE = 1, 2, 3, 4, 5, 16, 17
NUMERIC = range(6, 16)  # double .. uint64
LOGICAL_FLAG, COMPLEX_FLAG = 0x0200, 0x0800
MAX_DEPTH = 64
CHUNK = 1 << 20


class UnsafeMatFile(ValueError):
    """The file would crash scipy's reader; the message says where."""


class _Stop(Exception):
    """loadmat would raise here (and so stop reading this variable)."""


@dataclasses.dataclass(frozen=True)
class Survey:
    logical: frozenset  # dotted paths that hold a logical array


def survey(data: bytes) -> Survey:
    """Check the bytes of a v5 .mat file as loadmat will read them; raise UnsafeMatFile
    where loadmat would crash, else return what the dry run found."""
    endian = "<" if bytes(data[126:128]) == b"IM" else ">"
    found: set = set()
    names: dict = {}  # top-level variable name -> its byte
    pos = 128
    while pos < len(data):
        top = _Plain(data, pos, endian)
        try:
            kind, size = top.full_tag()
        except _Stop:
            break
        if size <= 0:
            break
        nxt = top.pos + size
        where = f"the variable at byte {pos}"
        if nxt > len(data):
            # loadmat reads what is there: a cut copy would lose its last variable unseen
            raise UnsafeMatFile(f"{where} declares {size} bytes but {len(data) - top.pos} "
                                "follow: the file is cut short or damaged")
        try:
            body = _Inflated(data, top.pos, nxt, endian) if kind == MI_COMPRESSED else top
            if kind == MI_COMPRESSED:
                kind, _ = body.full_tag()
            if kind == MI_MATRIX:
                header = _header(body)
                name = header.name.decode("latin-1")
                if name in names:
                    # loadmat keeps the last of two: the file says two things
                    raise UnsafeMatFile(f"the variable {name!r} appears twice (at bytes "
                                        f"{names[name]} and {pos}): give each once")
                names[name] = pos
                _array(body, header, None, found, 0, where)
        except _Stop:
            pass
        pos = nxt
    return Survey(frozenset(found))


class _Plain:
    """The file's bytes from ``pos`` on, read as loadmat's stream reads them."""

    def __init__(self, data, pos: int, endian: str):
        self.data, self.pos, self.endian = data, pos, endian

    def read(self, n: int) -> bytes:
        if n < 0 or self.pos + n > len(self.data):
            raise _Stop
        out = bytes(self.data[self.pos:self.pos + n])
        self.pos += n
        return out

    def skip(self, n: int) -> None:
        if self.pos + n > len(self.data):
            raise _Stop
        self.pos += n

    def pad(self, n: int) -> None:
        self.pos += n  # a seek past the end is allowed; the next read fails

    def where(self) -> str:
        return f"byte {self.pos}"

    def u4(self, raw: bytes, k: int = 0) -> int:
        return struct.unpack_from(self.endian + "I", raw, 4 * k)[0]

    def full_tag(self) -> tuple:
        raw = self.read(8)
        return self.u4(raw), self.u4(raw, 1)

    def tag(self) -> tuple:
        """``(type, byte count, the 4 bytes of a small element or None)``."""
        raw = self.read(8)
        word = self.u4(raw)
        if word >> 16:
            if word >> 16 > 4:
                raise _Stop
            return word & 0xFFFF, word >> 16, raw[4:4 + (word >> 16)]
        return word, self.u4(raw, 1), None

    def element(self, keep: bool = True, most: int | None = None) -> tuple:
        """``(type, byte count, bytes or None, where it began)`` of the next data element;
        ``most``: the byte count beyond which scipy refuses it before reading."""
        at = self.where()
        kind, size, small = self.tag()
        if small is not None:
            return kind, size, small, at
        if most is not None and size > most:
            raise _Stop
        if keep:
            body = self.read(size)
        else:
            self.skip(size)
            body = None
        if size % 8:
            self.pad(8 - size % 8)
        return kind, size, body, at


class _Inflated(_Plain):
    """A compressed element's contents, inflated as they are read."""

    def __init__(self, data, start: int, end: int, endian: str):
        super().__init__(b"", 0, endian)
        self.raw, self.end, self.start = data, end, start
        self.feed = start
        self.z = zlib.decompressobj()
        self.buf = bytearray()
        self.done = 0  # bytes consumed before buf[0]

    def _fill(self, n: int) -> None:
        while len(self.buf) < n:
            if self.z.unconsumed_tail:
                src = self.z.unconsumed_tail
            elif self.feed < min(self.end, len(self.raw)):
                src = bytes(self.raw[self.feed:min(self.end, self.feed + CHUNK)])
                self.feed += len(src)
            else:
                raise _Stop
            try:
                self.buf += self.z.decompress(src, CHUNK)
            except zlib.error:
                raise _Stop from None
            if self.z.eof and len(self.buf) < n:
                raise _Stop

    def read(self, n: int) -> bytes:
        if n < 0:
            raise _Stop
        self._fill(n)
        out = bytes(self.buf[:n])
        del self.buf[:n]
        self.done += n
        return out

    def skip(self, n: int) -> None:
        while n > 0:
            step = min(n, CHUNK)
            self.read(step)
            n -= step

    pad = skip

    def where(self) -> str:
        return f"byte {self.done} of the element compressed at byte {self.start - 8}"


@dataclasses.dataclass(frozen=True)
class _Header:
    cls: int
    flags: int
    dims: tuple
    name: bytes


def _header(s: _Plain) -> _Header:
    """An miMATRIX element's header, read as scipy reads it: the flags element's tag is
    skipped unread, an opaque object has a name and no dimensions."""
    s.read(8)
    flags = s.u4(s.read(8))
    cls = flags & 0xFF
    if cls == OPAQUE:
        return _Header(cls, flags, (), _int8_string(s))
    kind, _, body, _ = s.element(most=128)
    if kind not in (MI_INT32, MI_UINT32):
        raise _Stop
    dims = struct.unpack_from(s.endian + f"{len(body) // 4}i", body)
    if kind == MI_UINT32 and min(dims, default=0) < 0:
        raise _Stop
    return _Header(cls, flags, dims, _int8_string(s))


def _int8_string(s: _Plain) -> bytes:
    kind, _, body, _ = s.element()
    if kind == MI_UTF8 and any(b > 127 for b in body):
        raise _Stop
    if kind not in (MI_INT8, MI_UTF8):
        raise _Stop
    return body


def _count(h: _Header) -> int:
    """The entries of a cell or struct array, multiplied as scipy multiplies them (the
    dimensions as unsigned 64-bit numbers, wrapping); a count it cannot allocate ends its
    read. A count beyond the bytes left ends at the end of the stream."""
    n = 1
    for d in h.dims:
        n = n * (d % (1 << 64)) % (1 << 64)
    if n >= 1 << 63:
        raise _Stop
    return n


def _array(s: _Plain, h: _Header, path, found: set, depth: int, where: str) -> None:
    if depth > MAX_DEPTH:
        raise _Stop
    if path is None:
        path = h.name.decode("latin-1")
        where = f"the variable {path!r}"
    if h.flags & LOGICAL_FLAG:
        found.add(path)
    if h.cls in NUMERIC:
        for _ in range(2 if h.flags & COMPLEX_FLAG else 1):
            _numbers(s, where)
    elif h.cls == SPARSE:
        _numbers(s, where)
        _numbers(s, where)
        if len(h.dims) < 2:
            raise _Stop
        for _ in range(2 if h.flags & COMPLEX_FLAG else 1):
            _numbers(s, where)
    elif h.cls == CHAR:
        kind, size, _, at = s.element(keep=False)
        if size and kind >= N_TYPE_SLOTS:
            raise UnsafeMatFile(f"{where}: its text at {at} has the data type code {kind}, "
                                "which no MATLAB text type has (a damaged file)")
    elif h.cls == CELL:
        for _ in range(_count(h)):
            _sub_matrix(s, path, found, depth, where)
    elif h.cls in (STRUCT, OBJECT):
        if h.cls == OBJECT:
            _int8_string(s)
        names = _field_names(s)
        for _ in range(_count(h) if names else 0):
            for name in names:
                _sub_matrix(s, f"{path}.{name}", found, depth, where)
    elif h.cls == FUNCTION:
        _sub_matrix(s, path, found, depth, where)
    elif h.cls == OPAQUE:
        for _ in range(3):
            _int8_string(s)
        _sub_matrix(s, path, found, depth, where)


def _numbers(s: _Plain, where: str) -> None:
    kind, _, _, at = s.element(keep=False)
    if kind not in NUMBER_TYPES:
        raise UnsafeMatFile(f"{where}: its numbers at {at} have the data type code {kind}, "
                            "which is not a number type (a damaged file)")


def _field_names(s: _Plain) -> list:
    kind, _, body, _ = s.element(most=4)
    if kind not in (MI_INT32, MI_UINT32) or len(body) < 4:
        raise _Stop
    width = struct.unpack_from(s.endian + "i", body)[0]
    names = _int8_string(s)
    if width == 0 or (kind == MI_UINT32 and width < 0):
        raise _Stop
    if width < 0:
        return []
    out = []
    for i in range(len(names) // width):
        try:
            out.append(names[i * width:].split(b"\0", 1)[0].decode("utf-8"))
        except UnicodeDecodeError:
            raise _Stop from None
    return out


def _sub_matrix(s: _Plain, path, found: set, depth: int, where: str) -> None:
    kind, size = s.full_tag()
    if kind != MI_MATRIX:
        raise _Stop
    if size == 0:
        return  # an empty array (a field never set)
    _array(s, _header(s), path, found, depth + 1, where)
