"""Format detection from file names, magic bytes and CSV headers."""

from __future__ import annotations

from pathlib import Path

from gazeshare.errors import InputError
from gazeshare._io import one_line, open_input

from ._common import canon

FORMATS = ("bvh", "neon", "pupil-core", "salient360", "xdf")


def detect_format(path) -> tuple[str, str]:
    """``(format, role)`` of one path.

    Formats: ``bvh``, ``neon`` (roles ``gaze``/``imu``/``folder``), ``pupil-core``
    (``gaze``/``head``/``folder``), ``salient360``, ``xdf``, or ``table`` (already a
    measurement table: ``subject``, ``trial`` and ``target_yaw_deg`` columns).
    """
    p = Path(path)
    if p.is_dir():
        names = {c.name.lower() for c in p.iterdir()}
        if "gaze.csv" in names:
            return "neon", "folder"
        if "gaze_positions.csv" in names:
            return "pupil-core", "folder"
        raise InputError(
            f"{p}: folder has neither gaze.csv (Neon/Invisible) nor gaze_positions.csv (Pupil Core)"
        )
    if not p.exists():
        raise FileNotFoundError(2, "No such file or directory", str(p))
    with open_input(p, what="a recording or table") as fh:
        head = fh.read(65536)  # the magic bytes and, for a CSV, its header line
    magic = head[:16]
    if head.startswith(b"MATLAB"):
        kind = "MATLAB .mat (v7.3)" if b"7.3" in head[:40] else "MATLAB .mat (v5)"
        _unknown(p, f"a {kind} file")
    if any(head[k:k + 8] == b"\x89HDF\r\n\x1a\n" for k in (0, 512)):
        _unknown(p, "an HDF5 file")
    if magic.startswith(b"XDF:"):
        return "xdf", "file"
    if magic.lstrip().upper().startswith(b"HIERARCHY") or p.suffix.lower() == ".bvh":
        return "bvh", "file"
    if p.suffix.lower() == ".xdf":
        return "xdf", "file"
    if magic.startswith(b"PAR1") or p.suffix.lower() == ".parquet":
        try:
            import pyarrow.parquet as pq

            names = pq.ParquetFile(p).schema_arrow.names
        except Exception:  # noqa: BLE001 - any unreadable Parquet is told as such
            _unknown(p, "a file named .parquet that Parquet cannot read")
        if {"subject", "trial", "target_yaw_deg"} <= set(names):
            if pq.ParquetFile(p).metadata.num_rows == 0:
                raise InputError(f"{one_line(p)}: a Parquet table with no rows")
            return "table", "file"
        _unknown(p, f"a Parquet file with columns {_shown(names)}")
    if not magic.strip():
        raise InputError(f"{p}: file is empty")
    if head[:2] in (b"\xff\xfe", b"\xfe\xff"):
        raise InputError(f"{one_line(p)}: looks like UTF-16 text; gazeshare reads UTF-8 "
                         "(save it as UTF-8)")
    line1 = head.split(b"\n", 1)[0]
    try:
        first = line1.decode("utf-8-sig")
    except UnicodeDecodeError as exc:
        if b"\x00" in head[:1024]:
            _unknown(p, "a binary file of no known kind")
        raise InputError(f"{one_line(p)}: line 1: not UTF-8 text (byte "
                         f"0x{line1[exc.start]:02x} at offset {exc.start})") from None
    if first.lstrip().startswith(("{", "[")):
        _json_file(p, head)
    for sep, name in ((";", "semicolons"), ("\t", "tabs")):
        if first.count(sep) >= 2 and first.count(sep) > first.count(","):
            _unknown(p, f"a text file whose fields are separated by {name} (header "
                     f"{_shown(first.strip().split(sep))})")
    header = [h.strip() for h in first.strip().split(",")]
    cols = {canon(h) for h in header}
    if {"subject", "trial", "targetyawdeg"} <= cols:
        return "table", "file"
    if "camyaw" in cols or "camerarotationw" in cols:
        return "salient360", "file"
    if "azimuth" in cols and "timestamp" in cols:
        return "neon", "gaze"
    if "timestamp" in cols and ("gyrox" in cols or "pitch" in cols):
        return "neon", "imu"
    if "gazetimestamp" in cols or "gazenormal0x" in cols:
        return "pupil-core", "gaze"
    if "rotationx" in cols and "timestamp" in cols:
        return "pupil-core", "head"
    if b"\x00" in head[:1024]:
        _unknown(p, "a binary file of no known kind")
    _unknown(p, f"a CSV with header {_shown(header)}")


SUPPORTED = ("BVH (.bvh), Pupil Neon/Invisible (gaze.csv + imu.csv), Pupil Core "
             "(gaze_positions.csv), Salient360 raw CSV, XDF (.xdf), gazeshare tables")


def _shown(names, n=8) -> str:
    from gazeshare._io import clip

    names = [clip(x, 24) for x in names]
    more = f" ... ({len(names)} columns)" if len(names) > n else ""
    return clip(", ".join(names[:n]), 80) + more


def _json_file(p, head):
    """A JSON file where a recording or table is expected: named for what it is (a
    parameter file, a scene, a column map, a clocks.json), never read as a CSV."""
    import re

    m = re.search(rb'"format"\s*:\s*"([^"]{1,60})"', head)
    kind = m.group(1).decode("utf-8", "replace") if m else ""
    what = {"gazeshare.params": "a gazeshare parameter file (gazeshare.params), an output of "
                                "'gazeshare calibrate', not a measurement; it goes to "
                                "'gazeshare run --params' or 'gazeshare validate'",
            "gazeshare.calibration": "a calibration manifest (calibration.json), not a "
                                     "measurement"}.get(kind)
    if what is None:
        what = (f"a JSON file ({kind})" if kind else "a JSON file") + (
            ", not a recording or measurement table (a column map goes to 'gazeshare import "
            "FILE --columns MAP.json')")
    raise InputError(f"{one_line(p)}: {what}")


def _unknown(p, what):
    """The one message for a file in no known layout: what it looked like, what is
    supported, and the column map for anything else (always the same words)."""
    raise InputError(
        f"{p}: {what}, in none of the layouts gazeshare reads by itself ({SUPPORTED}); "
        "describe its columns in a column map and run 'gazeshare import FILE --columns "
        "MAP.json' (CSV/TSV, Parquet, MATLAB .mat v5/v7.3, HDF5; see docs/importers.md)"
    )
