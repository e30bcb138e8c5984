"""Malformed inputs for every format gazeshare reads, made from real files (shared by
``tests/test_fuzz.py`` and ``benchmarks/bench_fuzz.py``).

A *format* knows its seed files (real files from ``../shared/data`` and ``tests/data``, cut
to a small size where they are large), the command line that reads them, and whether a bad
file is refused (exit 1, one line naming the file) or skipped and counted (cue logs).
A *variant* is a seed with one mutation: byte level (cut, flip, insert, delete, duplicate,
a non-UTF-8 byte), text level (a number replaced by NaN/inf/1e300/a 5000-digit integer/a
word, a row cut in the middle, a BOM, UTF-16, an empty or header-only file), JSON level
(deep nesting, a duplicate key, a value of the wrong type) or a special file (FIFO,
``/dev/zero`` behind a symlink, a symlink loop, a folder, a missing file, a newline in the
name). ``must_refuse`` marks variants that no reader may accept (a clean exit 0 on one of
them is "garbage accepted").
"""

from __future__ import annotations

import json
import os
import random
import re
import shutil
import struct
from dataclasses import dataclass
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
SHARED = ROOT.parent / "shared" / "data"
if not SHARED.is_dir():  # a worktree beside the others: the shared folder of the workplace
    SHARED = Path("/work/shared/data")
TESTS_DATA = ROOT / "tests" / "data"


def _head_lines(path: Path, n: int) -> bytes:
    with open(path, "rb") as fh:
        return b"".join(fh.readline() for _ in range(n))


def _bvh_frames(path: Path, frames: int) -> bytes:
    """A real BVH cut to its first ``frames`` frames (the header's count fixed)."""
    text = path.read_bytes().decode("ascii")
    head, motion = text.split("MOTION", 1)
    lines = motion.strip("\r\n").splitlines()
    rows = [ln for ln in lines[2:] if ln.strip()][:frames]
    return (head + "MOTION\n" + f"Frames: {len(rows)}\n" + lines[1] + "\n"
            + "\n".join(rows) + "\n").encode("ascii")


def _xdf_chunk(tag, content):
    body = struct.pack("<H", tag) + content
    return struct.pack("<BI", 4, len(body)) + body


def _xdf_bytes(seconds=4.0, *, extra_labels=0, equal_times=False, count_offset=0,
               rate_scale=1.0) -> bytes:
    """A small eye + head XDF recording (the format's chunks, byte by byte); the keywords
    make it wrong in one structural way (more channel labels than channels, every timestamp
    equal, a samples chunk declaring more or fewer samples than it holds, a nominal rate
    off by a factor)."""
    out = [b"XDF:", _xdf_chunk(1, b'<?xml version="1.0"?><info><version>1.0</version></info>')]
    streams = []
    for sid, (name, typ, labels, rate) in enumerate(
            (("eye", "Gaze", ("yaw", "pitch"), 100), ("head", "HeadPose", ("yaw", "pitch"), 60)),
            1):
        chans = "".join(f"<channel><label>{lb}</label><unit>degrees</unit></channel>"
                        for lb in labels + tuple(f"x{k}" for k in range(extra_labels)))
        xml = (f'<?xml version="1.0"?><info><name>{name}</name><type>{typ}</type>'
               f"<channel_count>{len(labels)}</channel_count><nominal_srate>{rate * rate_scale:g}"
               "</nominal_srate><channel_format>double64</channel_format>"
               f"<source_id>{name}-1</source_id><desc><channels>{chans}</channels></desc></info>")
        out.append(_xdf_chunk(2, struct.pack("<I", sid) + xml.encode()))
        t = np.arange(0, seconds, 1 / rate)
        if equal_times:
            t = np.full_like(t, 1.0)
        x = np.stack([20 * np.sin(t * (1 + sid)), 5 * np.cos(t)], axis=1)
        streams.append((sid, t, x))
    for sid, t, x in streams:
        for lo in range(0, len(t), 100):
            hi = min(lo + 100, len(t))
            rows = b"".join(b"\x08" + struct.pack("<d", t[i]) + x[i].astype("<f8").tobytes()
                            for i in range(lo, hi))
            out.append(_xdf_chunk(3, struct.pack("<I", sid) + struct.pack(
                "<BI", 4, max(0, hi - lo + count_offset)) + rows))
        out.append(_xdf_chunk(4, struct.pack("<Idd", sid, t[0], 0.0)))
    return b"".join(out)


@dataclass(frozen=True)
class Format:
    """One input format: how to lay out a seed and which command reads it."""

    name: str
    policy: str  # "refuse" (exit 1) or "skip" (bad parts skipped and counted, exit 0)
    text: bool  # a text format (non-UTF-8 must be refused)
    json: bool = False

    def seed(self, work: Path) -> dict:
        """``{relative path: bytes}`` of the files one variant needs (the first is mutated)."""
        return _SEEDS[self.name](work)

    def argv(self, target: Path, work: Path) -> list:
        return _ARGV[self.name](target, work)


def _scene_seed(work):
    return {"scene.json": (ROOT / "runtime" / "weapon_shop_scene.json").read_bytes()}


def _head_seed(work):
    rows = ["time_s,yaw_deg,pitch_deg"] + [
        f"{i / 60:.4f},{20 * np.sin(i / 30):.3f},{5 * np.cos(i / 40):.3f}" for i in range(60)]
    return {"head.csv": ("\n".join(rows) + "\n").encode()}


def _map_seed(work):
    return {"map.json": json.dumps({"pelvis": "Hips", "chest": "Chest", "head": "Head",
                                    "axes": {"head": {"up": "+y"}}}).encode(),
            "walk.bvh": _bvh_frames(SHARED / "bvh" / "bandai2_walk-turn-left_exhausted_038.bvh",
                                    120)}


def _lab_seed(work):
    """A Neon + BVH lab folder with clocks.json (``gazeshare synth``'s lab files)."""
    cache = work.parent / "_lab_seed"
    if not cache.is_dir():
        from gazeshare.cli.main import main

        tmp = work.parent / "_lab_synth"
        assert main(["synth", "-o", str(tmp), "--subjects", "1", "--trials", "6",
                     "--lab-subjects", "1", "--quiet", "--format", "csv"]) == 0
        (sub,) = (tmp / "lab").iterdir()
        shutil.copytree(sub, cache)
        shutil.rmtree(tmp)
    files = {p.name: p.read_bytes() for p in cache.iterdir()}
    first = files.pop("clocks.json")
    return {"lab/clocks.json": first, **{f"lab/{k}": v for k, v in files.items()}}


def _neon_seed(work):
    src = SHARED / "pupil_invisible_trampoline_01"
    return {"neon/gaze.csv": _head_lines(src / "gaze.csv", 1500),
            "neon/imu.csv": _head_lines(src / "imu.csv", 1000)}


def _table_seed(work):
    from gazeshare.data_synthetic import sample_cohort

    c = sample_cohort(3, 2, 8, endpoints_only=True, yaw_range_deg=(-100.0, 100.0))
    return {"endpoints.csv": c.endpoints.to_csv(index=False).encode()}


MAT_MAP = {"format": "gazeshare.columns", "time_s": "trials.time",
           "eye_yaw_deg": "trials.eye", "head_yaw_deg": "trials.head"}


def _mat_bytes(field_of=None) -> bytes:
    """A MATLAB v5 .mat: a struct array of 4 trials (time, eye-in-head, head; a gaze shift
    each); ``field_of(name, vector)`` may give a field of another type."""
    import io

    import scipy.io

    t = np.arange(-0.2, 1.0, 1 / 120)
    ramp = lambda t0, d: np.clip((t - t0) / d, 0, 1) ** 2  # noqa: E731
    rec = np.zeros((1, 4), dtype=[(f, object) for f in ("time", "eye", "head")])
    for k in range(4):
        amp = (-1) ** k * (20 + 10 * k)
        head = 0.6 * amp * ramp(0.25, 0.4)
        fields = {"time": t, "eye": amp * ramp(0.2, 0.1) - head, "head": head}
        for name, v in fields.items():
            rec[0, k][name] = field_of(name, v) if field_of else v
    buf = io.BytesIO()
    scipy.io.savemat(buf, {"trials": rec})
    return buf.getvalue()


def _mat_seed(work):
    return {"s.mat": _mat_bytes(), "map.json": json.dumps(MAT_MAP).encode()}


_SEEDS = {
    "params": lambda w: {"params.json": (TESTS_DATA / "params" / "fitted_subject.json")
                         .read_bytes()},
    "scene": _scene_seed,
    "cues": lambda w: {"cues.jsonl": _head_lines(TESTS_DATA / "runtime"
                                                 / "weapon_shop_cues.jsonl", 60)},
    "head-track": _head_seed,
    "wav": lambda w: {"mic.wav": (ROOT / "sensors" / "assets" / "excuse_me.wav").read_bytes()},
    "skeleton-map": _map_seed,
    "clocks": _lab_seed,
    "bvh": lambda w: {"walk.bvh": _bvh_frames(
        SHARED / "bvh" / "bandai2_walk-turn-right_exhausted_027.bvh", 150)},
    "neon-csv": _neon_seed,
    "salient360": lambda w: {"static.csv": _head_lines(SHARED / "salient360"
                                                       / "rawDataStatic1.csv", 1200)},
    "xdf": lambda w: {"rec.xdf": _xdf_bytes()},
    "table": _table_seed,
    "salient360-dyn": lambda w: {"dyn.csv": _head_lines(SHARED / "salient360"
                                                        / "rawDataDyn1.csv", 1200)},
    "mat": _mat_seed,
}

def _run(w, *rest):
    return ["run", *rest, "--trace", str(w / "trace.csv")]


_ARGV = {
    "params": lambda p, w: _run(w, "--params", str(p), "--seconds", "0.3"),
    "scene": lambda p, w: _run(w, "--scene", str(p), "--seconds", "0.3"),
    "cues": lambda p, w: _run(w, "--cues", str(p), "--seconds", "20"),
    "head-track": lambda p, w: _run(w, "--head-tracker", str(p), "--speed", "20",
                                    "--seconds", "1"),
    "wav": lambda p, w: _run(w, "--mic", str(p), "--speed", "20", "--seconds", "1"),
    "skeleton-map": lambda p, w: ["import", str(w / "walk.bvh"), "--skeleton", str(p),
                                  "-o", str(w / "out.csv"), "--quiet"],
    "clocks": lambda p, w: ["import", str(p.parent), "-o", str(w / "out.csv"), "--quiet"],
    "bvh": lambda p, w: ["import", str(p), "-o", str(w / "out.csv"), "--quiet"],
    "neon-csv": lambda p, w: ["import", str(p.parent), "-o", str(w / "out.csv"), "--quiet"],
    "salient360": lambda p, w: ["import", str(p), "-o", str(w / "out.csv"), "--quiet"],
    "xdf": lambda p, w: ["import", str(p), "-o", str(w / "out.csv"), "--quiet", "--no-segment"],
    "table": lambda p, w: ["calibrate", str(p), "-o", str(w / "calib"), "--no-figures",
                           "--quiet", "--by", "pooled"],
    "salient360-dyn": lambda p, w: ["import", str(p), "-o", str(w / "out.csv"), "--quiet"],
    "mat": lambda p, w: ["import", str(p), "--columns", str(w / "map.json"), "-o",
                         str(w / "out.csv"), "--quiet"],
}

FORMATS = {
    "params": Format("params", "refuse", True, json=True),
    "scene": Format("scene", "refuse", True, json=True),
    "cues": Format("cues", "skip", True),
    "head-track": Format("head-track", "refuse", True),
    "wav": Format("wav", "refuse", False),
    "skeleton-map": Format("skeleton-map", "refuse", True, json=True),
    "clocks": Format("clocks", "refuse", True, json=True),
    "bvh": Format("bvh", "refuse", True),
    "neon-csv": Format("neon-csv", "refuse", True),
    "salient360": Format("salient360", "refuse", True),
    "xdf": Format("xdf", "refuse", False),
    "table": Format("table", "refuse", True),
    "salient360-dyn": Format("salient360-dyn", "refuse", True),
    "mat": Format("mat", "refuse", False),
}


# ---------------------------------------------------------------------------------------
# Mutations: (rng, data, fmt) -> (data, must_refuse, label)

_NUMBER = re.compile(rb"-?\d+\.?\d*(?:[eE][-+]?\d+)?")
_ODD_NUMBERS = (b"nan", b"NaN", b"inf", b"-inf", b"Infinity", b"1e300", b"-1e300", b"1e-300",
                b"0", b"-0", b"9" * 5000, b"", b"x", b"true", b"null", b'"7"', b"1e999")
# boundary numbers and syntax only some parsers take (Python's float reads 1_0 and
# Arabic-Indic digits, strtod reads hex)
_BOUNDARY = (b"5e-324", b"-5e-324", b"2.2250738585072014e-308", b"1.7976931348623157e308",
             b"1.8e308", b"-0.0", b"1e-400", b"9007199254740993", b"1_0", b"0x10",
             "\u0661\u0662".encode(), "\uff11\uff12".encode(), b"+.5", b"1e", b".", b"--1",
             b"1e+", b"0e0", b"4294967296", b"-2147483649", b"1" * 401)
# text that breaks naive handling: a lone surrogate escape, bidi and zero-width marks, NUL,
# line and paragraph separators, combining marks, a long line
_UNICODE = ("\\ud800", "\u202e", "\u200b", "\x00", "\u2028", "\u2029", "e\u0301",
            "\U0001f600", "\ufeff", "\x85", "a" * 70000)


def _cut(rng, d, f):
    return d[:rng.randrange(0, max(1, len(d)))], False, "cut"


def _cut_mid_row(rng, d, f):
    nl = [m.start() for m in re.finditer(rb"\n", d)]
    if len(nl) < 3:
        return _cut(rng, d, f)
    i = rng.choice(nl[1:-1])
    return d[:i - rng.randrange(1, 4)], False, "cut mid-row"


def _flip(rng, d, f):
    b = bytearray(d)
    for _ in range(rng.randint(1, 8)):
        if b:
            b[rng.randrange(len(b))] ^= 1 << rng.randrange(8)
    return bytes(b), False, "bit flips"


def _insert(rng, d, f):
    i = rng.randrange(len(d) + 1)
    junk = bytes(rng.randrange(256) for _ in range(rng.randint(1, 32)))
    return d[:i] + junk + d[i:], False, "random bytes inserted"


def _delete(rng, d, f):
    i = rng.randrange(len(d) + 1)
    return d[:i] + d[i + rng.randint(1, 200):], False, "bytes deleted"


def _duplicate(rng, d, f):
    i = rng.randrange(len(d) + 1)
    j = min(len(d), i + rng.randint(1, 400))
    return d[:j] + d[i:j] + d[j:], False, "range duplicated"


def _non_utf8(rng, d, f):
    i = rng.randrange(len(d) + 1)
    return d[:i] + b"\xff\xfe\xc3" + d[i:], f.text and f.policy == "refuse", "non-UTF-8 bytes"


def _number(rng, d, f):
    spans = [m.span() for m in _NUMBER.finditer(d[:200_000])]
    if not spans:
        return _flip(rng, d, f)
    a, b = rng.choice(spans)
    new = rng.choice(_ODD_NUMBERS)
    return d[:a] + new + d[b:], False, f"number -> {new[:12].decode(errors='replace')}"


def _boundary(rng, d, f):
    spans = [m.span() for m in _NUMBER.finditer(d[:200_000])]
    if not spans:
        return _flip(rng, d, f)
    a, b = rng.choice(spans)
    new = rng.choice(_BOUNDARY)
    return d[:a] + new + d[b:], False, f"boundary number -> {new[:12].decode(errors='replace')}"


def _type_confusion(rng, d, f):
    """A number of a text format replaced by a value of another type, structure-aware:
    a CSV cell gets a bool, a JSON list, a quoted field with a comma, a date."""
    spans = [m.span() for m in _NUMBER.finditer(d[:200_000])]
    if not spans:
        return _flip(rng, d, f)
    a, b = rng.choice(spans)
    new = rng.choice((b"True", b"false", b"[1, 2]", b'"1,5"', b'"3"', b"2026-12-24",
                      b"1+2j", b"(1,2)", b"None", b"{}", b"0b101", b"1/2"))
    return d[:a] + new + d[b:], False, f"type confusion -> {new.decode()}"


def _unicode(rng, d, f):
    text = d.decode("utf-8", errors="surrogateescape")
    i = rng.randrange(len(text) + 1)
    piece = rng.choice(_UNICODE)
    out = (text[:i] + piece + text[i:]).encode("utf-8", errors="surrogateescape")
    return out, False, f"unicode {piece[:8]!r}"


def _duplicate_name(rng, d, f):
    """A header (CSV) names one column twice: refused by every CSV reader."""
    nl = d.find(b"\n")
    head = d[:nl if nl >= 0 else len(d)]
    cells = head.split(b",")
    if f.json or f.name == "bvh" or len(cells) < 2:
        return _flip(rng, d, f)
    i, j = rng.sample(range(len(cells)), 2)
    cells[j] = cells[i]
    return b",".join(cells) + d[len(head):], f.policy == "refuse" and f.name != "cues", \
        "duplicate column name"


def _declared_size(rng, d, f):
    """A declared size against the bytes there: BVH 'Frames', XDF chunk lengths and sample
    counts made larger (or smaller) than what follows."""
    if f.name == "bvh":
        m = re.search(rb"Frames:\s*(\d+)", d)
        if m:
            n = int(m.group(1))
            new = str(rng.choice((n + 1, n - 1, n * 1000, 4 * 10 ** 9, 10 ** 30, 0))).encode()
            return d[:m.start(1)] + new + d[m.end(1):], True, f"Frames {n} -> {new[:12].decode()}"
    if f.name == "xdf":
        chunks = list(_xdf_chunks(d))
        if chunks:
            start, size, lenbytes = rng.choice(chunks)
            new = rng.choice((size + 1, size * 7, 2 ** 31, max(0, size - 3)))
            packed = struct.pack("<I", new & 0xFFFFFFFF) if lenbytes == 4 else bytes([new & 255])
            return (d[:start + 1] + packed + d[start + 1 + lenbytes:], False,
                    f"XDF chunk length {size} -> {new}")
    return _number(rng, d, f)


def _xdf_structure(rng, d, f):
    """XDF made wrong in its structure (labels, timestamps, declared counts, rates)."""
    if f.name != "xdf":
        return _type_confusion(rng, d, f)
    kind = rng.choice(("labels", "equal", "count+", "count-", "rate"))
    kw = {"labels": {"extra_labels": rng.choice((1, 3, 50))}, "equal": {"equal_times": True},
          "count+": {"count_offset": rng.choice((1, 1000, 2 ** 31))},
          "count-": {"count_offset": -rng.choice((1, 50))},
          "rate": {"rate_scale": rng.choice((0.0, 1e-300, 1e300, -1.0))}}[kind]
    return _xdf_bytes(**kw), False, f"XDF {kind} {kw}"


def _xdf_chunks(d):
    """(offset, length, width of the length field) of each XDF chunk."""
    i = 4
    while i < len(d):
        nb = d[i]
        if nb == 1:
            size = d[i + 1] if i + 1 < len(d) else 0
        elif nb == 4 and i + 5 <= len(d):
            size = struct.unpack("<I", d[i + 1:i + 5])[0]
        else:
            return
        yield i, size, nb
        i += 1 + nb + size


# a field of the .mat of another type: (name, maker, must be refused)
_MAT_TYPES = (
    ("logical", lambda v: v > 0, True), ("complex", lambda v: v + 1j, True),
    ("text", lambda v: np.char.mod("%.3f", v), True), ("int8", lambda v: np.clip(v, -128, 127)
                                      .astype(np.int8), False),
    ("uint8", lambda v: np.clip(np.abs(v), 0, 255).astype(np.uint8), False),
    ("single", lambda v: v.astype(np.float32), False), ("empty", lambda v: v[:0], False),
    ("matrix", lambda v: np.stack([v, v]), True), ("nested struct", lambda v: {"x": v}, True),
    ("cell", lambda v: np.array([v, v[:3]], dtype=object), True),
    ("all NaN", lambda v: v * np.nan, False), ("one sample", lambda v: v[:1], False),
    ("sparse", lambda v: __import__("scipy.sparse").sparse.csr_matrix(v), True),
)


def _mat_structure(rng, d, f):
    """One field of one trial of the .mat of another type (structure-aware type confusion
    for a binary format); must be refused where numbers cannot be read from it."""
    if f.name != "mat":
        return _xdf_structure(rng, d, f)
    name, make, must = rng.choice(_MAT_TYPES)
    field = rng.choice(("time", "eye", "head"))
    state = {"left": rng.randrange(4)}

    def field_of(n, v):
        if n != field:
            return v
        state["left"] -= 1
        return make(v) if state["left"] == -1 else v
    return _mat_bytes(field_of), must, f".mat field {field} of one trial: {name}"


def _mat_type_code(rng, d, f):
    """A number array's data element in the .mat claiming a type code that is no number
    type (an array, compressed data, an unused code): scipy's reader looks the code up
    unchecked, so the file must be refused before scipy reads it."""
    if f.name != "mat":
        return _xdf_structure(rng, d, f)
    import struct

    vectors = []
    data = bytearray(_mat_bytes(lambda n, v: vectors.append(v) or v))
    tags = sorted({at - 8 for v in vectors for at in _occurrences(data, v.tobytes())})
    code = rng.choice((0, 8, 10, 11, 14, 15, 19, 20, 31, 0x7FFF))
    struct.pack_into("<I", data, rng.choice(tags), code)
    return bytes(data), True, f".mat number array's data type code {code}"


def _occurrences(data: bytes, part: bytes) -> list:
    out, at = [], data.find(part)
    while at >= 0:
        out.append(at)
        at = data.find(part, at + 1)
    return out


def _truncate_at_boundary(rng, d, f):
    """Cut exactly at a structural boundary: an XDF chunk's start or end, a line end."""
    if f.name == "xdf":
        ends = [a for a, _, _ in _xdf_chunks(d)]
        if ends:
            # inside a chunk: refused; exactly between two chunks the file is a shorter
            # recording (without stream footers nothing says more was to come)
            extra = rng.choice((0, 1, 3, 5))
            return (d[:rng.choice(ends) + extra], extra > 0,
                    f"XDF cut {'inside' if extra else 'between'} chunks")
    nl = [m.end() for m in re.finditer(rb"\n", d)]
    if len(nl) > 2:
        return d[:rng.choice(nl[:-1])], False, "cut at a line end"
    return _cut(rng, d, f)


def _bom(rng, d, f):
    return b"\xef\xbb\xbf" + d, False, "UTF-8 BOM"


def _utf16(rng, d, f):
    try:
        return d.decode("utf-8").encode("utf-16"), f.text, "UTF-16"
    except UnicodeDecodeError:
        return d[::-1], False, "reversed"


def _empty(rng, d, f):
    return b"", f.policy == "refuse", "empty"


def _header_only(rng, d, f):
    nl = d.find(b"\n")
    return (d[:nl + 1] if nl >= 0 else d), f.policy == "refuse" and not f.json, "header only"


def _json_value(rng):
    return rng.choice([True, False, None, [], {}, "s", 1e308, -1, 0, [1, 2, 3], {"a": 1}])


def _json_mutate(rng, d, f):
    try:
        doc = json.loads(d)
    except ValueError:
        return _flip(rng, d, f)
    kind = rng.choice(("deep", "dup", "type", "type", "type", "huge"))
    if kind == "deep":
        n = rng.choice((100, 5000, 100_000))
        return b"[" * n + b"]" * n, True, f"nested {n} deep"
    if kind == "dup":
        text = d.decode("utf-8")
        m = re.search(r'"([A-Za-z_]+)"\s*:', text)
        if m:
            dup = f'"{m.group(1)}": 0, '
            return (text[:m.start()] + dup + text[m.start():]).encode(), True, "duplicate key"
    # a value somewhere replaced by one of another type
    paths = []

    def walk(v, path):
        if isinstance(v, dict):
            for k, x in v.items():
                paths.append(path + [k])
                walk(x, path + [k])
        elif isinstance(v, list):
            for i, x in enumerate(v[:5]):
                paths.append(path + [i])
                walk(x, path + [i])
    walk(doc, [])
    if not paths:
        return json.dumps(_json_value(rng)).encode(), True, "top-level value replaced"
    path = rng.choice(paths)
    holder = doc
    for k in path[:-1]:
        holder = holder[k]
    if kind == "huge":
        holder[path[-1]] = 10 ** 400
        label = "a 401-digit integer"
    else:
        holder[path[-1]] = _json_value(rng)
        label = f"{'.'.join(map(str, path))} replaced"
    return json.dumps(doc).encode(), False, label


_ROW_FORMATS = ("table", "neon-csv", "salient360", "salient360-dyn", "head-track", "bvh")


def _row_shape(rng, d, f):
    """Two data rows joined on one line, or one split over two: the value count of the whole
    file can stay right, the rows are not (a reader must refuse it)."""
    if f.name not in _ROW_FORMATS:
        return _number(rng, d, f)
    lines = d.split(b"\n")
    first = 1
    if f.name == "bvh":  # the frames: after the Frame Time line
        first = next((k + 1 for k, ln in enumerate(lines) if ln.lstrip().startswith(
            b"Frame Time")), len(lines))
    rows = [k for k in range(first, len(lines) - 2) if lines[k].strip() and lines[k + 1].strip()]
    if not rows:
        return _number(rng, d, f)
    k = rng.choice(rows)
    sep = b" " if f.name == "bvh" else b","
    if rng.random() < 0.5:
        lines[k:k + 2] = [lines[k].rstrip(b"\r") + sep + lines[k + 1]]
        label = "two rows on one line"
    else:
        cuts = [m.start() for m in re.finditer(re.escape(sep), lines[k].strip())]
        if not cuts:
            return _number(rng, d, f)
        at = rng.choice(cuts) + (len(lines[k]) - len(lines[k].lstrip()))
        lines[k:k + 1] = [lines[k][:at], lines[k][at + 1:]]
        label = "a row split over two lines"
    return b"\n".join(lines), True, label


BYTE_MUTATIONS = (_row_shape, _cut, _cut_mid_row, _flip, _insert, _delete, _duplicate, _non_utf8, _number,
                  _number, _number, _bom, _utf16, _empty, _header_only, _boundary, _boundary,
                  _type_confusion, _type_confusion, _unicode, _unicode, _duplicate_name,
                  _declared_size, _declared_size, _truncate_at_boundary, _xdf_structure,
                  _xdf_structure, _mat_structure, _mat_structure, _mat_type_code)
SPECIAL = ("fifo", "dev-zero", "symlink-loop", "folder", "missing", "newline-name",
           "output-is-input", "output-symlink")


@dataclass
class Variant:
    fmt: str
    label: str
    must_refuse: bool
    argv: list
    target: Path  # the file the message must name
    keep: Path | None = None  # an input that must be unchanged afterwards
    keep_bytes: bytes | None = None


def make_variant(fmt: Format, work: Path, rng: random.Random, *, special: str | None = None,
                 seeds: dict | None = None) -> Variant:
    """Lay out one variant of ``fmt`` in the empty folder ``work``."""
    files = dict(seeds if seeds is not None else fmt.seed(work))
    first = next(iter(files))
    for rel, data in files.items():
        p = work / rel
        p.parent.mkdir(parents=True, exist_ok=True)
        p.write_bytes(data)
    target = work / first
    if special in ("output-is-input", "output-symlink"):
        return _path_collision(fmt, work, target, special)
    if special is not None:
        target.unlink()
        if special == "fifo":
            os.mkfifo(target)
        elif special == "dev-zero":
            target.symlink_to("/dev/zero")
        elif special == "symlink-loop":
            target.symlink_to(target)
        elif special == "folder":
            target.mkdir()
        elif special == "newline-name":
            odd = target.with_name("bad\nname" + target.suffix)
            odd.write_bytes(b"\xff" + files[first])  # and not UTF-8 / not a valid header
            if fmt.name in ("neon-csv", "clocks"):  # found by name inside a folder
                target.write_bytes(b"\xff" + files[first])
                odd.unlink()
                target = work / (first.split("/")[0] + "\nx")
                os.rename(work / first.split("/")[0], target)
                target = target / Path(first).name
            else:
                target = odd
        # "missing": left deleted
        must = (special != "newline-name" or fmt.policy == "refuse") and not (
            special == "missing" and fmt.name == "clocks")  # clocks.json is optional
        return Variant(fmt.name, special, must, fmt.argv(target, work), target)
    data = files[first]
    mutations = BYTE_MUTATIONS + ((_json_mutate,) * 6 if fmt.json else ())
    data, must, label = rng.choice(mutations)(rng, data, fmt)
    target.write_bytes(data)
    return Variant(fmt.name, label, must, fmt.argv(target, work), target)


_OUTPUT_FLAGS = ("-o", "--trace")


def _path_collision(fmt, work, target, special):
    """A valid input, but the command's output is that input (or the folder holding it), or
    a symlink: refused before any work, the input unchanged."""
    argv = fmt.argv(target, work)
    i = next(k for k, a in enumerate(argv) if a in _OUTPUT_FLAGS) + 1
    if special == "output-is-input":
        argv[i] = str(target.parent) if argv[0] == "calibrate" else str(target)
        named = target
    else:
        link = Path(argv[i])
        link.parent.mkdir(parents=True, exist_ok=True)
        elsewhere = work / "elsewhere"
        elsewhere.mkdir(exist_ok=True)
        link.symlink_to(elsewhere / link.name)
        named = link
    return Variant(fmt.name, special, True, argv, named, keep=target,
                   keep_bytes=target.read_bytes() if target.is_file() else None)


def classify(variant: Variant, rc, err: str, out: str, timed_out: bool) -> str:
    """``clean`` / ``skipped`` (counted) / ``accepted`` / ``traceback`` / ``hang`` /
    ``garbage`` (a must-refuse variant accepted) / ``messy`` (exit 1 but not one line naming
    the file)."""
    if timed_out:
        return "hang"
    if rc is None or "Traceback (most recent call last)" in err or rc not in (0, 1, 2):
        return "traceback"
    if variant.keep is not None and variant.keep_bytes is not None and (
            not variant.keep.is_file() or variant.keep.read_bytes() != variant.keep_bytes):
        return "garbage"  # an input eaten by an output
    if rc == 0:
        if variant.must_refuse:
            return "garbage"
        return "skipped" if "bad cues skipped: 0;" not in out and variant.fmt == "cues" \
            else "accepted"
    lines = [ln for ln in err.splitlines() if ln.strip()]
    errors = [ln for ln in lines if ": error: " in ln]
    name = os.path.basename(str(variant.target)).replace("\n", "\\n")
    folder = os.path.basename(os.path.dirname(str(variant.target))).replace("\n", "\\n")
    if rc == 1 and len(errors) == 1 and errors[0] == lines[-1] and \
            (name in errors[0] or folder in errors[0]):
        return "clean"
    return "messy"
