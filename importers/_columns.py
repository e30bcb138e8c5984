"""Column maps: recordings in no known layout (``gazeshare import FILE --columns MAP.json``).

A map is a JSON object ``"format": "gazeshare.columns"`` whose keys are measurement-table
columns (plus ``time_s``) and whose values name the file's column or variable:

- a string: a CSV/TSV/Parquet column, or a dotted path into a MATLAB ``.mat`` (v5 or
  v7.3) or HDF5 file (``"trials.eye"``); a struct or cell array whose entries are
  per-trial vectors gives one trial per entry;
- ``{"column": NAME, "scale": k, "offset": c, "unit": "deg"|"rad"}``: value =
  ``raw * k + c`` in ``unit``, then degrees (``time_s``: seconds = ``raw * k + c``).

Optional keys: ``"delimiter"`` (CSV; default: the one of ``, ; tab |`` that splits the
header most), ``"eye_direction"`` (a gaze vector in the head, ``x``, ``y``, ``z`` and
``axes``: where the file's +x, +y, +z point, each ``left|right``, ``up|down`` or
``forward|back``), ``"head_euler_deg"`` / ``"torso_euler_deg"`` (``yaw``, ``pitch``,
``roll`` columns, ``order``: the intrinsic sequence as scipy's ``Rotation.from_euler``
writes it in upper case, over the axes ``Y`` = the yaw axis (up), ``X`` = the pitch axis
(lateral), ``Z`` = the roll axis (forward), or the letters named by ``"axes": {"yaw":
"Z", "pitch": "X", "roll": "Y"}``; ``yaw_positive`` ``left|right``, ``pitch_positive``
``up|down``, ``roll_positive`` ``right|left`` (which ear goes down)). Angles given in
0..360 are wrapped to +-180 (yaw then unwrapped over time). docs/importers.md has the
worked maps.
"""

from __future__ import annotations

import dataclasses
import re
from collections import Counter
from pathlib import Path

import numpy as np
import pandas as pd

from gazeshare.errors import InputError
from gazeshare.model import MAX_ANGLE_DEG
from gazeshare._io import Checker, check_declared, numeric_values, quote, read_json

from ._common import ANGLE_COLUMNS, RECORDING_MAX_BYTES, Recording, Stream, canon, \
    clean_subject, library_read
from ._rotation import unwrap_deg, wrap_deg

TABLE_KEYS = ("subject", "trial", "time_s", "target_yaw_deg", "target_pitch_deg",
              *ANGLE_COLUMNS, "age_years", "group", "importance")
_ANGLE_KEYS = {"target_yaw_deg", "target_pitch_deg", *ANGLE_COLUMNS}
_TEXT_KEYS = ("subject", "group", "importance")
_EULER_KEYS = ("head_euler_deg", "torso_euler_deg")
_OPTIONAL = ("format", "delimiter", "header_rows", "data_row", "eye_direction", *_EULER_KEYS)
_DIRS = {"left": ("left", 1.0), "right": ("left", -1.0), "up": ("up", 1.0),
         "down": ("up", -1.0), "forward": ("forward", 1.0), "back": ("forward", -1.0)}


@dataclasses.dataclass(frozen=True)
class Source:
    """One mapped value: the file's column (or dotted path) and its linear conversion."""

    key: str  # the map key, for messages ("head_euler_deg.yaw")
    column: str
    scale: float = 1.0
    offset: float = 0.0
    unit: str = "deg"


@dataclasses.dataclass(frozen=True)
class ColumnMap:
    path: str
    columns: dict  # table column -> Source
    delimiter: str | None = None
    header_rows: tuple = (1,)  # 1-based lines whose cells, joined by "/", name the columns
    data_row: int | None = None  # 1-based line of the first data row (default: after the header)
    eye_direction: dict | None = None  # x, y, z Sources + axes
    euler: dict = dataclasses.field(default_factory=dict)  # "head"/"torso" -> dict

    def sources(self):
        """Every Source the map reads (for reading only what is needed)."""
        out = list(self.columns.values())
        if self.eye_direction:
            out += [self.eye_direction[a] for a in "xyz"]
        for e in self.euler.values():
            out += [e[a] for a in ("yaw", "pitch", "roll") if e.get(a) is not None]
        return out


def load_column_map(path) -> ColumnMap:
    """Read and check a column map (the one place its JSON is read)."""
    doc = read_json(path, what="a column map")
    return parse_column_map(doc, str(path))


def _source(chk, value, key, *, angle):
    if isinstance(value, str):
        chk.string(value, key, nonempty=True)
        return Source(key, value)
    allowed = ("column", "scale", "offset", "unit") if angle else ("column", "scale", "offset")
    chk.obj(value, key, required=("column",), optional=allowed[1:])
    col = chk.string(value["column"], f"{key}.column", nonempty=True)
    scale = chk.number(value.get("scale", 1.0), f"{key}.scale")
    if scale == 0:  # every value would be the offset: a constant, not a measurement
        chk.fail(f"{key}.scale", f"must not be 0, got {value['scale']!r}")
    offset = chk.number(value.get("offset", 0.0), f"{key}.offset")
    unit = value.get("unit", "deg")
    if unit not in ("deg", "rad"):
        chk.fail(f"{key}.unit", f"must be \"deg\" or \"rad\", got {unit!r}")
    return Source(key, col, scale, offset, unit)


def parse_column_map(doc, source: str) -> ColumnMap:
    chk = Checker(source)
    chk.obj(doc, "", optional=(*TABLE_KEYS, *_OPTIONAL),
            hint="table columns, delimiter, eye_direction, head_euler_deg, torso_euler_deg")
    if doc.get("format") != "gazeshare.columns":
        chk.fail("format", f"must be \"gazeshare.columns\", got {doc.get('format')!r}")
    columns = {}
    for key in TABLE_KEYS:
        if key in doc:
            columns[key] = _source(chk, doc[key], key, angle=key in _ANGLE_KEYS)
    delim = None
    if "delimiter" in doc:
        delim = chk.string(doc["delimiter"], "delimiter", nonempty=True)
        delim = {"\\t": "\t", "tab": "\t"}.get(delim, delim)
        if len(delim) != 1:
            chk.fail("delimiter", f"must be one character (or \"tab\"), got {delim!r}")
    header_rows = (1,)
    if "header_rows" in doc:
        rows = chk.array(doc["header_rows"], "header_rows")
        header_rows = tuple(chk.integer(r, f"header_rows[{i}]", minimum=1, maximum=1000)
                            for i, r in enumerate(rows))
        if not header_rows or list(header_rows) != sorted(set(header_rows)):
            chk.fail("header_rows", f"must be increasing line numbers, got {list(rows)}")
    data_row = None
    if "data_row" in doc:
        data_row = chk.integer(doc["data_row"], "data_row", minimum=header_rows[-1] + 1,
                               maximum=10000)
    eye_dir = None
    if "eye_direction" in doc:
        d = chk.obj(doc["eye_direction"], "eye_direction", required=("x", "y", "z", "axes"))
        axes = chk.array(d["axes"], "eye_direction.axes", n=3)
        roles = []
        for i, a in enumerate(axes):
            if not isinstance(a, str) or a not in _DIRS:
                chk.fail(f"eye_direction.axes[{i}]",
                         f"must be one of {', '.join(_DIRS)}, got {a!r}")
            roles.append(_DIRS[a])
        if len({r for r, _ in roles}) != 3:
            chk.fail("eye_direction.axes", f"must name three different directions "
                     f"(left/right, up/down, forward/back), got {axes}")
        eye_dir = {a: _source(chk, d[a], f"eye_direction.{a}", angle=False) for a in "xyz"}
        eye_dir["axes"] = roles
        for c in ("eye_yaw_deg", "eye_pitch_deg"):
            if c in columns:
                chk.fail("eye_direction", f"given together with {c}: map one or the other")
    euler = {}
    for key in _EULER_KEYS:
        if key not in doc:
            continue
        d = chk.obj(doc[key], key, required=("yaw", "pitch", "order"),
                    optional=("roll", "yaw_positive", "pitch_positive", "roll_positive", "axes"))
        letters = {"yaw": "Y", "pitch": "X", "roll": "Z"}
        if "axes" in d:
            ax = chk.obj(d["axes"], f"{key}.axes", required=("yaw", "pitch", "roll"))
            letters = {r: chk.string(ax[r], f"{key}.axes.{r}") for r in ("yaw", "pitch", "roll")}
            if sorted(letters.values()) != ["X", "Y", "Z"]:
                chk.fail(f"{key}.axes", f"must give X, Y and Z once each, got {letters}")
        order = chk.string(d["order"], f"{key}.order")
        if not re.fullmatch(r"[XYZ]{3}", order) or len(set(order)) != 3:
            chk.fail(f"{key}.order", "must be an intrinsic sequence of X, Y, Z in upper case "
                     f"(e.g. \"YXZ\"; a sequence like \"ZXZ\" does not name yaw, pitch and "
                     f"roll), got {order!r}")
        signs = {}
        for name, opts in (("yaw_positive", ("left", "right")), ("pitch_positive", ("up", "down")),
                           ("roll_positive", ("right", "left"))):
            v = d.get(name, opts[0])
            if v not in opts:
                chk.fail(f"{key}.{name}", f"must be {opts[0]!r} or {opts[1]!r}, got {v!r}")
            signs[name] = v
        joint = key.split("_")[0]
        for c in (f"{joint}_yaw_deg", f"{joint}_pitch_deg"):
            if c in columns:
                chk.fail(key, f"given together with {c}: map one or the other")
        euler[joint] = {
            "yaw": _source(chk, d["yaw"], f"{key}.yaw", angle=False),
            "pitch": _source(chk, d["pitch"], f"{key}.pitch", angle=False),
            "roll": _source(chk, d["roll"], f"{key}.roll", angle=False) if "roll" in d else None,
            "order": order, "letters": letters, **signs,
        }
    if "time_s" in columns:
        for k in ("subject", "age_years", "group", "importance"):
            if k in columns:
                chk.fail(k, "is read only from a map without time_s (one row per trial); for "
                         "a recording give --subject (one file per subject) and add the "
                         "others to the tables it writes")
    _one_channel_per_column(chk, columns, eye_dir, euler)
    has_angle = any(k in columns for k in _ANGLE_KEYS) or eye_dir or euler
    if not has_angle:
        chk.fail("", "maps no angle (eye_*, head_*, torso_*, eye_direction, head_euler_deg ...)")
    return ColumnMap(source, columns, delim, header_rows, data_row, eye_dir, euler)


def _one_channel_per_column(chk, columns, eye_dir, euler) -> None:
    """Refuses one column of the file mapped to two measured channels (eye and head, an
    angle and the time): one of the two keys names the wrong column."""
    measured = [s for k, s in columns.items() if k == "time_s" or (
        k in _ANGLE_KEYS and not k.startswith("target_"))]
    measured += [eye_dir[a] for a in "xyz"] if eye_dir else []
    for e in euler.values():
        measured += [e[a] for a in ("yaw", "pitch", "roll") if e.get(a) is not None]
    seen = {}
    for s in measured:
        if s.column in seen:
            chk.fail(s.key, f"reads the column {s.column!r} that {seen[s.column]} reads; "
                     "map each measured channel to its own column")
        seen[s.column] = s.key


# ---------------------------------------------------------------------------
# reading the file


_MAT5 = b"MATLAB 5.0 MAT-file"
_HDF5 = b"\x89HDF\r\n\x1a\n"


def file_kind(path) -> str:
    """``csv``, ``parquet``, ``mat5``, ``mat73`` or ``hdf5`` from the file's first bytes."""
    from gazeshare._io import open_input

    with open_input(path, what="a file a column map reads") as fh:
        head = fh.read(1024 + 8)
    if head.startswith(b"PAR1"):
        return "parquet"
    if head.startswith(b"MATLAB") and b"7.3" in head[:40]:
        return "mat73"
    if head.startswith(_MAT5) or (head.startswith(b"MATLAB") and head[:116].strip()):
        return "mat5" if head[512:520] != _HDF5 else "mat73"
    if any(head[k:k + 8] == _HDF5 for k in (0, 512, 1024)):
        return "hdf5"
    return "csv"


class _Table:
    """Column access with errors naming the file and the map key."""

    def __init__(self, path, kind):
        self.path = str(path)
        self.kind = kind
        self.first_line = 2

    def missing(self, src: Source, names):
        shown = ", ".join(map(str, list(names)[:12])) + (" ..." if len(names) > 12 else "")
        raise InputError(f"{self.path}: map key {src.key!r}: no column or variable "
                         f"{src.column!r} in the file (it has: {shown})")


class _Flat(_Table):
    """CSV/TSV/Parquet: columns read once, only those the map names."""

    def __init__(self, path, kind, cmap: ColumnMap):
        super().__init__(path, kind)
        wanted = list(dict.fromkeys(s.column for s in cmap.sources()))
        if kind == "parquet":
            import pyarrow.parquet as pq

            names = pq.ParquetFile(path).schema_arrow.names
            for s in cmap.sources():
                if s.column not in names:
                    self.missing(s, names)
            self.df = pd.read_parquet(path, columns=wanted)
            return
        lines = []
        with open(path, "rb") as fh:
            for _ in range(cmap.header_rows[-1]):
                lines.append(fh.readline().decode("utf-8-sig", errors="replace").rstrip("\r\n"))
        last = lines[-1]
        if not last.strip():
            raise InputError(f"{path}: line {cmap.header_rows[-1]}: empty where the map "
                             "expects the header (map key 'header_rows')")
        sep = cmap.delimiter or max((",", ";", "\t", "|"), key=last.count)
        header = None
        for r in cmap.header_rows:
            cells = [h.strip().strip('"') for h in lines[r - 1].split(sep)]
            filled, prev = [], ""
            for c in cells:  # a merged cell (OptiTrack, Vicon) names the columns after it
                prev = c or prev
                filled.append(prev)
            if header is None:
                header = filled
            else:
                n = max(len(header), len(filled))
                header = [("/".join(x for x in (a, b) if x)) for a, b in zip(
                    header + [""] * (n - len(header)), filled + [""] * (n - len(filled)))]
        self.header = header
        counts = Counter(header)  # one pass: a header line may hold millions of cells
        for s in cmap.sources():
            if s.column not in counts:
                self.missing(s, header)
            if counts[s.column] > 1:
                raise InputError(f"{path}: map key {s.key!r}: column {s.column!r} appears "
                                 f"{counts[s.column]} times in the header (give more "
                                 "'header_rows' to tell them apart)")
        use = [i for i, h in enumerate(header) if h in wanted]
        skip = (cmap.data_row or cmap.header_rows[-1] + 1) - 1
        self.first_line = skip + 1
        try:
            self.df = pd.read_csv(path, sep=sep, header=None, skiprows=skip, usecols=use,
                                  engine="c", low_memory=False, encoding="utf-8-sig",
                                  skipinitialspace=True)
        except pd.errors.EmptyDataError:
            raise InputError(f"{path}: no data rows after the header (empty stream)") from None
        except (pd.errors.ParserError, ValueError, UnicodeDecodeError) as exc:
            m = re.search(r"line (\d+)", str(exc))
            where = f"line {int(m.group(1)) + skip}: " if m else ""
            raise InputError(f"{path}: {where}{str(exc).splitlines()[0]}") from None
        self.df.columns = [header[i] for i in self.df.columns]
        if not len(self.df):
            raise InputError(f"{path}: no data rows after the header (empty stream)")

    def get(self, src: Source):
        return [self.df[src.column].to_numpy()]


def _mat_walk(obj, parts, src, table):
    """Follow a dotted path through loadmat(simplify_cells=True) output."""
    for i, p in enumerate(parts):
        if isinstance(obj, dict):
            if p not in obj:
                names = [k for k in obj if not k.startswith("__")]
                table.missing(dataclasses.replace(src, column=".".join(parts[: i + 1])), names)
            obj = obj[p]
        elif isinstance(obj, (list, np.ndarray)) and len(obj) and all(
                isinstance(o, dict) for o in obj):
            # a struct array: the field of every entry, one trial each
            miss = [k for k, o in enumerate(obj) if p not in o]
            if miss:
                table.missing(dataclasses.replace(src, column=".".join(parts[: i + 1])),
                              list(obj[miss[0]]))
            obj = [o[p] for o in obj]
        else:
            raise InputError(f"{table.path}: map key {src.key!r}: {'.'.join(parts[:i])!r} is "
                             f"not a struct (cannot take field {p!r} of it)")
    return obj


def _trials(obj, src, table):
    """A variable as a list of 1-D float arrays: one (a plain vector) or one per trial
    (a struct or cell array of vectors)."""
    if hasattr(obj, "tocoo"):  # scipy.sparse: not a recording's vector
        raise InputError(f"{table.path}: map key {src.key!r}: {src.column!r} is a sparse "
                         "matrix, expected a dense vector")
    if isinstance(obj, (list, tuple)) or (isinstance(obj, np.ndarray) and obj.dtype == object):
        out = []
        for k, o in enumerate(obj):
            if hasattr(o, "tocoo"):
                raise InputError(f"{table.path}: map key {src.key!r}: entry {k + 1} of "
                                 f"{src.column!r} is a sparse matrix, expected a vector")
            a = np.asarray(o)
            if a.dtype == object or a.ndim > 1 and min(a.shape) > 1:
                raise InputError(f"{table.path}: map key {src.key!r}: entry {k + 1} of "
                                 f"{src.column!r} is not a vector (shape {a.shape})")
            out.append(np.ravel(a))
        return out
    a = np.asarray(obj)
    if a.ndim > 1 and min(a.shape) > 1:
        raise InputError(f"{table.path}: map key {src.key!r}: {src.column!r} is a "
                         f"{'x'.join(map(str, a.shape))} matrix, expected a vector (or a "
                         "struct/cell array of per-trial vectors)")
    return [np.ravel(a)]


class _Mat5(_Table):
    def __init__(self, path, kind, cmap):
        super().__init__(path, kind)
        import io

        import scipy.io

        from gazeshare._io import read_input_bytes

        from ._mat5 import UnsafeMatFile, survey

        data = read_input_bytes(path, what="a MATLAB .mat file", max_bytes=RECORDING_MAX_BYTES)
        try:
            self.survey = survey(data)
        except UnsafeMatFile as exc:
            raise InputError(f"{path}: cannot read as a MATLAB v5 .mat file: {exc}") from None
        with library_read(path, "a MATLAB v5 .mat file"):
            self.doc = scipy.io.loadmat(io.BytesIO(data), simplify_cells=True)

    def get(self, src: Source):
        obj = _mat_walk(self.doc, src.column.split("."), src, self)
        out = _trials(obj, src, self)
        if src.key in _TEXT_KEYS:
            return out
        if any(a.dtype.kind in "US" for a in out):  # a MATLAB char array: not numbers
            raise InputError(f"{self.path}: map key {src.key!r}: {src.column!r} holds text "
                             "(a MATLAB char array), expected numbers")
        if any(a.dtype == np.uint8 for a in out) and src.column in self.survey.logical:
            raise InputError(f"{self.path}: map key {src.key!r}: {src.column!r} holds "
                             "booleans (a MATLAB logical array), expected numbers")
        return out


class _H5(_Table):
    """MATLAB v7.3 and HDF5 through h5py: a dotted path is a group path; a dataset of
    object references (a v7.3 struct array field or cell array) gives one trial per
    reference. Datasets are read one at a time, straight into float arrays."""

    def __init__(self, path, kind, cmap):
        super().__init__(path, kind)
        import h5py

        self.h5py = h5py
        try:
            self.f = h5py.File(path, "r")
        except OSError as exc:
            raise InputError(f"{path}: not a readable HDF5 file ({exc})") from None

    def _read(self, ds, src):
        h5py = self.h5py
        if h5py.check_string_dtype(ds.dtype) is not None or h5py.check_vlen_dtype(ds.dtype):
            raise InputError(f"{self.path}: map key {src.key!r}: {src.column!r} holds text or "
                             "variable-length data, expected numbers")
        if ds.dtype == h5py.ref_dtype:
            self._declared(ds, src, None)
            refs = np.ravel(ds[()])
            out = []
            for k, r in enumerate(refs):
                try:
                    node = self.f[r]
                except (ValueError, KeyError, TypeError, OSError):
                    raise InputError(f"{self.path}: map key {src.key!r}: entry {k + 1} of "
                                     f"{src.column!r} is a null or broken reference") from None
                out.append(self._vector(node, src, k))
            return out
        if ds.dtype.kind not in "iuf":
            numeric_values(np.zeros(0, ds.dtype), f"{self.path}: map key {src.key!r}: "
                           f"{src.column!r}")
        return [self._vector(ds, src, None)]

    def _declared(self, ds, src, k):
        """A dataset's declared size against what it stores (deflate packs at most ~1,000:1),
        before a buffer of that size is allocated."""
        where = (f"{self.path}: map key {src.key!r}: {src.column!r}"
                 f"{'' if k is None else f' entry {k + 1}'}")
        n = int(np.prod(ds.shape, dtype=np.float64)) if ds.shape else 1
        stored = ds.id.get_storage_size()
        if ds.dtype.itemsize * n > max(RECORDING_MAX_BYTES // 4, 1):
            check_declared(n, ds.dtype.itemsize, 0, where, "samples")
        if stored * 1100 + 65536 < ds.dtype.itemsize * n:
            check_declared(n, ds.dtype.itemsize / 1100, stored, where, "samples")

    def _vector(self, ds, src, k):
        if not isinstance(ds, self.h5py.Dataset):
            raise InputError(f"{self.path}: map key {src.key!r}: {src.column!r}"
                             f"{'' if k is None else f' entry {k + 1}'} is a group, not data")
        if len(ds.shape) > 1 and sorted(ds.shape)[-2] > 1:
            raise InputError(f"{self.path}: map key {src.key!r}: {src.column!r} is a "
                             f"{'x'.join(map(str, ds.shape))} array, expected a vector")
        if ds.dtype.kind not in "iuf":
            numeric_values(np.zeros(0, ds.dtype), f"{self.path}: map key {src.key!r}: "
                           f"{src.column!r}{'' if k is None else f' entry {k + 1}'}")
        if src.key not in _TEXT_KEYS and \
                ds.attrs.get("MATLAB_class") in (b"logical", "logical"):  # stored as uint8
            raise InputError(f"{self.path}: map key {src.key!r}: {src.column!r}"
                             f"{'' if k is None else f' entry {k + 1}'} holds booleans (a "
                             "MATLAB logical array), expected numbers")
        self._declared(ds, src, k)
        out = np.empty(int(np.prod(ds.shape)), dtype=np.float64)
        if out.size:
            ds.read_direct(out.reshape(ds.shape))
        return out

    def get(self, src: Source):
        node = self.f
        parts = src.column.split(".")
        for i, p in enumerate(parts):
            if isinstance(node, self.h5py.Dataset):
                if node.dtype == self.h5py.ref_dtype and i == len(parts) - 1:
                    break
                raise InputError(f"{self.path}: map key {src.key!r}: {'.'.join(parts[:i])!r} "
                                 f"is data, not a struct (cannot take field {p!r})")
            if p not in node:
                names = [k for k in node.keys() if not k.startswith("#")]
                self.missing(dataclasses.replace(src, column=".".join(parts[: i + 1])), names)
            node = node[p]
        if isinstance(node, self.h5py.Group):
            raise InputError(f"{self.path}: map key {src.key!r}: {src.column!r} is a struct; "
                             f"name one of its fields ({', '.join(list(node.keys())[:8])})")
        return self._read(node, src)


def _open(path, cmap):
    kind = file_kind(path)
    cls = {"csv": _Flat, "parquet": _Flat, "mat5": _Mat5, "mat73": _H5, "hdf5": _H5}[kind]
    return cls(path, kind, cmap), kind


def _numbers(values, src: Source, table) -> np.ndarray:
    raw = values
    where = f"{table.path}: map key {src.key!r}: column {src.column!r}"
    if raw.dtype.kind in "iufcb":  # the dtype gate: no complex, no booleans; no infinities
        return raw if raw.dtype.kind in "iu" else numeric_values(raw, where)
    num = pd.to_numeric(pd.Series(raw), errors="coerce").to_numpy(dtype=float)
    if np.isinf(num).any():
        numeric_values(num, where)
    text = pd.Series(raw).astype(str).str.strip()
    bad = np.isnan(num) & ~text.isin(["", "nan", "NaN", "None", "<NA>"]).to_numpy()
    if bad.any():
        i = int(np.argmax(bad))
        where = (f"line {i + table.first_line}: " if table.kind == "csv"
                 else f"sample {i + 1}: ")
        raise InputError(f"{table.path}: {where}map key {src.key!r}: column {src.column!r}: "
                         f"{quote(raw[i])} is not a number")
    return num


def _check_trial_ids(path, ids, k):
    """Trial ids are integers (no NaN, no 0.5, no 1e300)."""
    v = np.asarray(ids, dtype=float)
    bad = ~np.isfinite(v) | (np.abs(v) >= 2.0 ** 53) | (v != np.round(v))
    if bad.any():
        i = int(np.argmax(bad))
        raise InputError(f"{path}: map key 'trial': trial {k + 1}, sample {i + 1}: "
                         f"{float(v[i])!r} is not a trial number (an integer)")


MAX_RECORDING_S = 86400.0
"""The longest span a mapped time column may have (seconds): a longer one is a unit error."""


def _check_time_unit(path, t, src: Source, k):
    """The time column's span against the unit the map declares (seconds after scale)."""
    span = float(t[-1] - t[0])
    if span <= MAX_RECORDING_S:
        return
    hint = next((f": {name} without \"scale\": {scale:g}?" for name, scale, f in
                 (("nanoseconds", 1e-9, 1e9), ("microseconds", 1e-6, 1e6),
                  ("milliseconds", 1e-3, 1e3)) if span / f <= MAX_RECORDING_S), "")
    raise InputError(f"{path}: map key 'time_s': trial {k + 1}: time spans {span:.3g} s "
                     f"(more than {MAX_RECORDING_S:g} s, a day){hint} (time_s must be seconds "
                     "after the map's scale and offset)")


def _degrees(x, src: Source):
    v = np.asarray(x, dtype=float)
    if src.scale == 1.0 and src.offset == 0.0 and src.unit == "deg":
        return v  # no copy: a long recording is held once
    v = v * src.scale + src.offset
    return np.degrees(v) if src.unit == "rad" else v


def _check_degrees(v, src: Source, table):
    """Refuses an angle beyond :data:`MAX_ANGLE_DEG` after the map's conversion."""
    out = (v > MAX_ANGLE_DEG) | (v < -MAX_ANGLE_DEG)  # no float copy of a long column
    if out.any():
        i = int(np.argmax(out))
        where = f"line {i + table.first_line}" if table.kind == "csv" else f"sample {i + 1}"
        raise InputError(f"{table.path}: {where}: map key {src.key!r}: column "
                         f"{src.column!r} gives {float(v[i]):.3g} deg, not an angle "
                         f"(|angle| <= {MAX_ANGLE_DEG:g}; check its scale and unit)")
    return v


def _wrap_360(v):
    """Angles given in 0..360 (some values above 180, none below 0) to +-180."""
    f = v[np.isfinite(v)]
    if f.size and f.min() >= 0 and f.max() > 180 and f.max() <= 360:
        return wrap_deg(v), True
    return v, False


def _euler_angles(e, get, wrapped):
    """Yaw/pitch (degrees, positive left/up) of the forward axis and the tilt of the up
    axis from intrinsic Euler angles (scipy Rotation, right-handed X lateral-left,
    Y up, Z forward after the signs)."""
    from scipy.spatial.transform import Rotation

    vals = {}
    for role in ("yaw", "pitch", "roll"):
        if e.get(role) is None:
            vals[role] = None
            continue
        v, w = _wrap_360(get(e[role]))
        if w:
            wrapped.append(e[role].key)
        vals[role] = wrap_deg(v)
    n = len(vals["yaw"])
    yaw = vals["yaw"] * (1.0 if e["yaw_positive"] == "left" else -1.0)
    pitch = vals["pitch"] * (-1.0 if e["pitch_positive"] == "up" else 1.0)  # +X: nose down
    roll = (np.zeros(n) if vals["roll"] is None
            else vals["roll"] * (1.0 if e["roll_positive"] == "right" else -1.0))
    by_letter = {e["letters"]["yaw"]: yaw, e["letters"]["pitch"]: pitch,
                 e["letters"]["roll"]: roll}
    # canonical axes: the yaw letter is up, the pitch letter lateral (left), roll forward
    perm = {e["letters"]["pitch"]: "X", e["letters"]["yaw"]: "Y", e["letters"]["roll"]: "Z"}
    order = "".join(perm[c] for c in e["order"])
    ang = np.stack([by_letter[c] for c in e["order"]], axis=1)
    ok = np.isfinite(ang).all(axis=1)
    mats = np.full((n, 3, 3), np.nan)
    if ok.any():
        mats[ok] = Rotation.from_euler(order, ang[ok], degrees=True).as_matrix()
    fwd = mats[:, :, 2]
    up = mats[:, :, 1]
    y = np.degrees(np.arctan2(fwd[:, 0], fwd[:, 2]))
    p = np.degrees(np.arctan2(fwd[:, 1], np.hypot(fwd[:, 0], fwd[:, 2])))
    tilt = np.degrees(np.arccos(np.clip(up[:, 1], -1, 1)))
    return y, p, tilt, mats


def _direction(d, get):
    comps = {}
    for a, (role, sign) in zip("xyz", d["axes"]):
        comps[role] = sign * get(d[a])
    f, l, u = comps["forward"], comps["left"], comps["up"]
    bad = ~(np.isfinite(f) & np.isfinite(l) & np.isfinite(u)) | (np.abs(f) + np.abs(l)
                                                                  + np.abs(u) < 1e-12)
    yaw = np.degrees(np.arctan2(l, f))
    pitch = np.degrees(np.arctan2(u, np.hypot(f, l)))
    yaw[bad] = np.nan
    pitch[bad] = np.nan
    return yaw, pitch


def read_mapped(path, cmap: ColumnMap | str | Path, *, subject=None):
    """Read a file through a column map.

    Returns ``(recordings, endpoints, notes)``: ``recordings`` is a list of
    ``(Recording, onset_s or None, per-trial dict)`` (one per trial for struct/cell
    arrays or a ``trial`` column, else one continuous recording, ``onset_s`` the target
    onset on the trial's clock: time 0 when the trial's time covers it, else its first
    sample); ``endpoints`` is a table when the map has no ``time_s`` (one row per trial).
    """
    if not isinstance(cmap, ColumnMap):
        cmap = load_column_map(cmap)
    path = Path(path)
    if path.is_dir():
        raise InputError(f"{path}: is a folder: a column map reads one file (give the file)")
    if not path.is_file():
        from gazeshare._io import check_input

        # a FIFO, a device or a dangling link: named for what it is, nothing read
        check_input(path, what="a recording (read through a column map)")
        raise InputError(f"{path}: no such file")
    table, kind = _open(path, cmap)
    cache = {}
    wrapped = []

    def get_trials(src: Source):
        if src.key not in cache:
            raw = table.get(src)
            cache[src.key] = (raw if src.key in _TEXT_KEYS
                              else [_numbers(v, src, table) for v in raw])
        return cache[src.key]

    n_trials = {}
    for s in cmap.sources():
        n_trials[s.key] = len(get_trials(s))
    counts = set(n_trials.values())
    if len(counts - {1}) > 1:
        shown = ", ".join(f"{k}: {n}" for k, n in n_trials.items())
        raise InputError(f"{path}: map keys give different numbers of trials ({shown})")
    n_tr = max(counts)
    subj = subject or clean_subject(path)
    notes = [f"{path.name}: {kind} read through the column map {Path(cmap.path).name}"]

    def series(src: Source, k: int, *, angle: bool):
        arrs = get_trials(src)
        a = arrs[k] if len(arrs) > 1 else arrs[0]
        if not angle:
            a = a.astype(float, copy=False)
            return a if (src.scale == 1.0 and src.offset == 0.0) else a * src.scale + src.offset
        return _check_degrees(_degrees(a, src), src, table)

    # without time_s: the map describes an endpoint table, one row per trial
    if "time_s" not in cmap.columns:
        rows = {}
        for col, src in cmap.columns.items():
            if col in ("subject", "group", "importance"):
                text = pd.Series(np.concatenate([np.asarray(v, dtype=object)
                                                 for v in table.get(src)]))
                empty = text.isna() | (text.astype(str).str.strip() == "")
                if col == "subject" and empty.any():
                    raise InputError(f"{path}: map key 'subject': row {int(np.argmax(empty)) + 1}"
                                     " is empty (every trial names its subject)")
                rows[col] = text.where(~empty, "").astype(str).str.strip().to_numpy()
            else:
                rows[col] = np.concatenate([series(src, k, angle=col in _ANGLE_KEYS)
                                            for k in range(len(get_trials(src)))])
        df = pd.DataFrame(rows)
        if "subject" not in df:
            df.insert(0, "subject", subj)
        if "trial" not in df:
            df.insert(1, "trial", np.arange(len(df)))
        for c in ("target_yaw_deg", "target_pitch_deg"):
            if c not in df:
                raise InputError(f"{path}: the map has no time_s, so each row is one trial: "
                                 f"it needs {c}")
        bad = ~((df["target_yaw_deg"].abs() <= 180) & (df["target_pitch_deg"].abs() <= 90))
        if bad.any():  # no attention direction lies beyond +-180 yaw or +-90 pitch
            notes.append(f"{int(bad.sum())} rows left out: target beyond +-180 deg yaw or "
                         "+-90 deg pitch")
            df = df.loc[~bad].reset_index(drop=True)
        notes.append("no time_s in the map: one row per trial (settled angles)")
        return [], df, notes

    recs = []
    trial_col = cmap.columns.get("trial")
    for k in range(n_tr):
        t_src = cmap.columns["time_s"]
        t_raw = (get_trials(t_src)[k] if len(get_trials(t_src)) > 1 else get_trials(t_src)[0])
        if len(t_raw) < 2:
            raise InputError(f"{path}: map key 'time_s': trial {k + 1}: fewer than 2 samples")
        if t_raw.dtype.kind in "iu":  # integer clocks (ns, .NET ticks): from the first
            t = (t_raw - t_raw[0]).astype(float) * t_src.scale + t_src.offset  # sample, exact
        else:
            t = t_raw.astype(float) * t_src.scale + t_src.offset
        angles = {}
        for col, src in cmap.columns.items():
            if col in _ANGLE_KEYS and col not in ("target_yaw_deg", "target_pitch_deg"):
                v = series(src, k, angle=True)
                v, w = _wrap_360(v)
                if w:
                    wrapped.append(src.key)
                angles[col] = unwrap_deg(v) if col.endswith("yaw_deg") else v
        get_k = lambda s, k=k: series(s, k, angle=False)  # noqa: E731
        if cmap.eye_direction:
            angles["eye_yaw_deg"], angles["eye_pitch_deg"] = _direction(cmap.eye_direction, get_k)
        mats = {}
        for joint, e in cmap.euler.items():
            y, p, tilt, mats[joint] = _euler_angles(e, get_k, wrapped)
            angles[f"{joint}_yaw_deg"], angles[f"{joint}_pitch_deg"] = unwrap_deg(y), p
            angles["tilt_deg"] = np.fmax(angles.get("tilt_deg", tilt), tilt)
        if "head" in mats and "torso" in mats:
            # both in the world: the head on the torso is the torso's inverse times the head
            rel = np.einsum("nji,njk->nik", mats["torso"], mats["head"])
            f = rel[:, :, 2]
            angles["head_yaw_deg"] = unwrap_deg(np.degrees(np.arctan2(f[:, 0], f[:, 2])))
            angles["head_pitch_deg"] = np.degrees(np.arctan2(f[:, 1], np.hypot(f[:, 0], f[:, 2])))
        lengths = {c: len(v) for c, v in angles.items()}
        if any(n != len(t) for n in lengths.values()):
            bad = next(c for c, n in lengths.items() if n != len(t))
            raise InputError(f"{path}: trial {k + 1}: {bad} has {lengths[bad]} samples but "
                             f"time_s has {len(t)}")
        if len(t) < 2 or not np.isfinite(t).all():
            raise InputError(f"{path}: map key 'time_s': trial {k + 1}: "
                             + ("fewer than 2 samples" if len(t) < 2 else "a time is missing"))
        _check_time_unit(path, t, t_src, k)
        head_ref = "torso" if any(c.startswith("torso") for c in angles) else "world"
        extra = {}
        for col in ("target_yaw_deg", "target_pitch_deg", "trial"):
            if col in cmap.columns:
                src = cmap.columns[col]
                v = series(src, k, angle=col != "trial")
                if n_tr > 1 and len(get_trials(src)) == 1 and len(v) == n_tr:
                    v = v[k : k + 1]  # one vector with a value per trial
                extra[col] = v
        _check_time_order(path, t, extra.get("trial") if n_tr == 1 else None, kind, table)
        recs.append((t, angles, head_ref, extra))
    notes_w = sorted(set(wrapped))
    if notes_w:
        notes.append(f"angles in 0..360 wrapped to +-180: {', '.join(notes_w)}")
    out = []
    for k, rec in enumerate(recs):
        if "trial" in rec[3]:
            _check_trial_ids(path, rec[3]["trial"], k)
    if n_tr == 1 and trial_col is not None:
        # a flat file with a trial column: one trial per run of equal ids
        t, angles, head_ref, extra = recs[0]
        ids = extra.pop("trial")
        starts = np.flatnonzero(np.r_[True, ids[1:] != ids[:-1]])
        ends = np.r_[starts[1:], len(ids)]
        _one_run_per_trial(path, ids, starts, table)
        for s, e in zip(starts, ends):
            ex = {c: v[s:e] for c, v in extra.items()}
            out.append(_one(path, subj, t[s:e], {c: v[s:e] for c, v in angles.items()},
                            head_ref, ex, int(ids[s]), per_sample=True))
        notes.append(f"{len(out)} trials from the map's trial column")
    elif n_tr > 1:
        for k, (t, angles, head_ref, extra) in enumerate(recs):
            trial = int(extra.pop("trial")[0]) if "trial" in extra else k
            out.append(_one(path, subj, t, angles, head_ref, extra, trial, per_sample=False))
        notes.append(f"{n_tr} trials from per-trial vectors (struct or cell array entries)")
    else:
        t, angles, head_ref, extra = recs[0]
        mapped = [c for c in ("target_yaw_deg", "target_pitch_deg") if c in extra]
        if mapped:
            raise InputError(f"{path}: map key '{mapped[0]}': a continuous recording (no trial "
                             "column, no per-trial vectors) has no targets of its own: they "
                             "come from the gaze shifts found in it; map 'trial' too, or leave "
                             "the targets out")
        rec = Recording(subject=subj, streams=(Stream("mapped", t, angles, str(path)),),
                        head_reference=head_ref, source=str(path), notes=tuple(notes),
                        format=f"columns:{kind}")
        return [(rec, None, {})], None, notes
    return out, None, notes


def _one_run_per_trial(path, ids, starts, table):
    """Refuses a trial id whose rows come in two runs (ids 0, 1, 0): each run is cut as a
    trial, so the id would name two trials."""
    _, first, counts = np.unique(ids[starts], return_index=True, return_counts=True)
    if (counts > 1).any():
        tid = ids[starts][first[counts > 1][0]]
        a, b = starts[np.flatnonzero(ids[starts] == tid)[:2]]
        where = (f"lines {a + table.first_line} and {b + table.first_line}"
                 if table.kind == "csv" else f"samples {a + 1} and {b + 1}")
        raise InputError(f"{path}: map key 'trial': {where}: trial {float(tid):g} starts "
                         "twice (its rows are not together); each trial's rows must be in "
                         "one run")


def _check_time_order(path, t, ids, kind, table):
    """Refuses a time that goes backwards; with a flat file's trial column (``ids``) only
    within a run of equal ids, since each trial may count its time from its own onset."""
    back = np.diff(t) < 0
    if ids is not None and len(ids) == len(t):
        back &= ids[1:] == ids[:-1]
    if back.any():
        i = int(np.argmax(back)) + 1
        where = f"line {i + table.first_line}" if kind == "csv" else f"sample {i + 1}"
        raise InputError(f"{path}: map key 'time_s': {where}: time goes backwards "
                         f"({float(t[i - 1])!r} then {float(t[i])!r})")


def _one(path, subj, t, angles, head_ref, extra, trial, *, per_sample):
    rec = Recording(subject=subj, streams=(Stream("mapped", t, angles, str(path)),),
                    head_reference=head_ref, source=str(path), format="columns")
    onset = 0.0 if t[0] <= 0.0 <= t[-1] else float(t[0])
    info = {"trial": trial}
    for c in ("target_yaw_deg", "target_pitch_deg"):
        if c in extra:
            v = np.asarray(extra[c], dtype=float)
            info[c] = float(v[0]) if v.size else float("nan")
    return rec, onset, info


def supported_hint() -> str:
    return "CSV/TSV (any delimiter), Parquet, MATLAB .mat (v5, v7.3) or HDF5"


__all__ = ["ColumnMap", "load_column_map", "parse_column_map", "read_mapped", "file_kind",
           "canon"]
