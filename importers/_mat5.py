"""Which variables of a MATLAB v5 .mat file are logical (true/false) arrays.

``scipy.io.loadmat`` returns a MATLAB ``logical`` array as ``uint8`` zeros and ones, so the
dtype gate cannot tell it from numbers; the file's array flags can. This walks the file's
data elements (compressed ones inflated) far enough to read each array's flags and the
field names of structs, and returns the dotted paths (``trials.eye``, as a column map names
them: struct fields add a component, struct and cell array entries do not) that hold a
logical array anywhere. A damaged file ends the walk quietly: loadmat has read it already,
and what it could not read it reported.
"""

from __future__ import annotations

import math
import struct
import zlib

MI_INT32, MI_UINT32, MI_MATRIX, MI_COMPRESSED = 5, 6, 14, 15
CELL, STRUCT, OBJECT = 1, 2, 3
LOGICAL_FLAG = 0x0200
MAX_DEPTH = 64
MAX_INFLATED = 1 << 31  # the size cap of a recording (what loadmat inflated too)


class _Damaged(Exception):
    pass


def logical_paths(data: bytes) -> set:
    """The dotted paths of the logical arrays in the bytes of a v5 .mat file."""
    endian = {b"IM": "<", b"MI": ">"}.get(bytes(data[126:128]))
    found: set = set()
    if endian is None:
        return found
    pos = 128
    try:
        while pos + 8 <= len(data):
            kind, size, start, nxt = _tag(data, pos, len(data), endian)
            if kind == MI_COMPRESSED:
                nxt = start + size  # a compressed element is not padded
                inner = zlib.decompressobj().decompress(data[start:nxt], MAX_INFLATED)
                kind, size, at, _ = _tag(inner, 0, len(inner), endian)
                if kind == MI_MATRIX:
                    _matrix(inner, at, at + size, endian, None, found, 0)
            elif kind == MI_MATRIX:
                _matrix(data, start, start + size, endian, None, found, 0)
            pos = nxt
    except (_Damaged, struct.error, zlib.error, UnicodeDecodeError):
        pass
    return found


def _tag(buf, pos: int, end: int, endian: str) -> tuple:
    """``(type, size, data start, next element)`` of the data element at ``pos``."""
    if pos + 8 > end:
        raise _Damaged
    word, size = struct.unpack_from(endian + "II", buf, pos)
    if word >> 16:  # a small element: type and size in one word, its data in the next four
        if (word >> 16) > 4:
            raise _Damaged
        return word & 0xFFFF, word >> 16, pos + 4, pos + 8
    start = pos + 8
    if start + size > end:
        raise _Damaged
    return word, size, start, start + size + (-size % 8)


def _matrix(buf, start: int, end: int, endian: str, path, found: set, depth: int) -> None:
    """Read one miMATRIX element's contents (``start``..``end``); ``path``: None at the top
    (its own name is the path), else the path its entries belong to."""
    if start == end or depth > MAX_DEPTH:
        return  # an empty array (a field never set)
    kind, size, at, pos = _tag(buf, start, end, endian)
    if kind != MI_UINT32 or size < 8:
        raise _Damaged
    flags = struct.unpack_from(endian + "I", buf, at)[0]
    cls = flags & 0xFF
    kind, size, at, pos = _tag(buf, pos, end, endian)  # dimensions
    dims = struct.unpack_from(endian + f"{size // 4}i", buf, at)
    kind, size, at, pos = _tag(buf, pos, end, endian)  # the array's name (top level only)
    if path is None:
        path = bytes(buf[at:at + size]).decode("latin-1")
    if flags & LOGICAL_FLAG:
        found.add(path)
    count = math.prod(max(d, 0) for d in dims)
    if cls == CELL:
        for _ in range(count):
            kind, size, at, pos = _tag(buf, pos, end, endian)
            if kind != MI_MATRIX:
                raise _Damaged
            _matrix(buf, at, at + size, endian, path, found, depth + 1)
    elif cls in (STRUCT, OBJECT):
        if cls == OBJECT:
            kind, size, at, pos = _tag(buf, pos, end, endian)  # the class name
        kind, size, at, pos = _tag(buf, pos, end, endian)  # the longest field name's length
        width = struct.unpack_from(endian + "i", buf, at)[0]
        kind, size, at, pos = _tag(buf, pos, end, endian)  # the field names
        if width <= 0:
            return
        names = [bytes(buf[at + i * width:at + (i + 1) * width]).split(b"\0", 1)[0]
                 .decode("latin-1") for i in range(size // width)]
        for _ in range(count):
            for name in names:
                kind, size, at, pos = _tag(buf, pos, end, endian)
                if kind != MI_MATRIX:
                    raise _Damaged
                _matrix(buf, at, at + size, endian, f"{path}.{name}", found, depth + 1)
