"""Parameter files: ``gazeshare.params`` JSON, schema_version 2 (docs/parameter-file.md).

Numpy and the standard library only (the runtime reads these files and must
not import JAX). Loading never executes anything: plain ``json`` with hooks
that refuse NaN/Infinity and duplicate keys, then a walk over a field tree
built from the dataclasses of :mod:`gazeshare.model._params`, so a field added
to ``TransitionParams`` is written, read, validated and put in the JSON Schema
without touching this module. Every refusal is one :class:`InputError` line
``<file>: <dotted.field>: <what is wrong>``.

One function touches the filesystem for reading (:func:`load_params`) and one
for writing (:func:`save_params`); the rest work on plain objects.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
import datetime as _dt
import difflib
import functools
import json
import math
import numbers
import os
import re
import types
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from gazeshare._io import fsync_dir, atomic_write_bytes, new_temp_file, sha256_of
from gazeshare.errors import InputError
from gazeshare._io import (
    Checker,
    Range,
    describe,
    join,
    key_text,
    num_text,
    one_line,
    parse_json,
    read_input_text,
    short,
)
from ._params import SHARE_MODELS, Params, ShareParams, paper_params

FORMAT = "gazeshare.params"
SCHEMA_VERSION = 2
MAX_FILE_BYTES = 1 << 20
"""Files larger than this are refused before they are read (real files are a few KiB)."""

_MAX_DEPTH = 32  # nesting limit for the free-form parts (solver options, extra)

# Pure functions ``dict -> dict`` lifting a document from version v to v + 1.
# A change to the fields of Params is a schema_version bump plus an entry here
# (names must not drift silently).


def _v1_to_v2(doc: dict) -> dict:
    """Version 2 adds the share model's name and the eye-range model's parameters: a
    version-1 file is the paper's model (eq. 3-8), whose file has none of them."""
    share = doc.get("share")
    if not isinstance(share, dict) or getattr(share, "duplicates", None):
        return doc  # the field walk names what is wrong (a copy would drop the duplicates)
    base = ShareParams()
    added = {"model": "paper", **{k: float(getattr(base, k)) for k in EYE_RANGE_FIELDS}}
    clash = sorted(set(added) & set(share))
    if clash:
        return doc  # a version-1 file has none of these: the walk refuses the mix below
    return {**doc, "schema_version": 2, "share": {**share, **added}}


_MIGRATIONS: dict = {1: _v1_to_v2}
EYE_RANGE_FIELDS = ("eye_start_gain", "head_gain", "eye_range_deg", "head_start_gain")

TOP_LEVEL_KEYS = ("format", "schema_version", "share", "transition", "attention",
                  "uncertainty", "provenance")
OPTIONAL_TOP_LEVEL_KEYS = ("eyes",)
"""Sections a file may leave out: they load with their defaults (files written before the
section existed stay valid)."""
UNCERTAINTY_KEYS = ("std", "ci95_low", "ci95_high", "identified")
UTC_PATTERN = r"^[0-9]{4}-[0-9]{2}-[0-9]{2}T[0-9]{2}:[0-9]{2}:[0-9]{2}(\.[0-9]+)?(Z|\+00:00)$"
SHA256_PATTERN = r"^[0-9a-f]{64}$"
_UTC_RE = re.compile(UTC_PATTERN)
_SHA256_RE = re.compile(SHA256_PATTERN)


# ---------------------------------------------------------------------------
# The field tree, built from the dataclasses.


_UNIT = Range(0.0, 1.0, meaning="a weight or rate")
_POSITIVE = Range(0.0, low_open=True, meaning="a positive number")
_DURATION = Range(0.0, 3600.0, meaning="a duration or latency, seconds")
_PER_MIN = Range(0.0, 120.0, meaning="spontaneous blinks per minute in this state")

# By dotted path, then by field name, then by unit suffix; anything else must be finite.
_PATH_RULES = {
    "share.yaw_breakpoints_deg": Range(0.0, 180.0, low_open=True,
                                       meaning="yaw breakpoints b1..b4, degrees"),
    "share.pitch_breakpoints_deg": Range(0.0, 90.0, low_open=True,
                                         meaning="pitch breakpoints c1..c2, degrees"),
    "share.alpha": Range(0.0, 1.0, meaning="eye share weight (eq. 3, 6)"),
    "share.beta": Range(0.0, 1.0, meaning="head share weight (eq. 4, 7)"),
    "share.eye_start_gain": Range(-2.0, 2.0, meaning="degrees the eye-only range moves per "
                                  "degree of eye start toward the target"),
    "share.head_gain": Range(0.0, 1.0, meaning="head share of the shift beyond the eye-only "
                             "range (eye-range model)"),
    "share.eye_range_deg": Range(0.0, 180.0, low_open=True,
                                 meaning="eye motor range from centre, degrees"),
    "share.head_start_gain": Range(-2.0, 2.0, meaning="degrees the torso range moves per "
                                   "degree of head start toward the target"),
    "transition.eye_max_deg": Range(0.0, 90.0, low_open=True, meaning="oculomotor range, degrees"),
    "transition.eye_max_pitch_deg": Range(0.0, 90.0, low_open=True,
                                          meaning="vertical oculomotor range, degrees"),
    "eyes.interpupillary_distance_m": Range(0.0, 0.2, low_open=True,
                                            meaning="distance between the eyes' centres, metres"),
    "eyes.blink_interval_cv": Range(0.0, 5.0, low_open=True,
                                    meaning="coefficient of variation of the blink intervals"),
    "eyes.blink_close_s": Range(0.0, 1.0, low_open=True, meaning="lid closing time, seconds"),
    "eyes.blink_closed_s": Range(0.0, 1.0, meaning="time the lids stay shut, seconds"),
    "eyes.blink_open_s": Range(0.0, 2.0, low_open=True, meaning="lid opening time, seconds"),
    "eyes.gaze_blink_max": Range(0.0, 1.0,
                                 meaning="gaze-evoked blink probability of the largest shifts"),
    "eyes.gaze_blink_half_deg": Range(0.0, 180.0,
                                      meaning="shift amplitude at half that probability, degrees"),
    "eyes.gaze_blink_width_deg": Range(0.0, 90.0, low_open=True,
                                       meaning="width of the gaze-evoked blink curve, degrees"),
    "eyes.lid_per_deg_down": Range(0.0, 1.0,
                                   meaning="lid closure per degree of downward eye pitch"),
    "eyes.face_interval_cv": Range(0.0, 5.0, low_open=True,
                                   meaning="coefficient of variation of the face-saccade intervals"),
    "eyes.mouth_below_eyes_m": Range(0.0, 0.2, meaning="the user's mouth below their eyes, metres"),
    "eyes.saccade_base_s": Range(0.0, 0.2, meaning="saccade duration at 0 deg, seconds"),
    "eyes.saccade_per_deg_s": Range(0.0, 0.05, meaning="saccade duration per degree, seconds"),
    "eyes.microsaccade_rate_hz": Range(0.0, 10.0, meaning="microsaccades per second (0: none)"),
    "eyes.microsaccade_interval_cv": Range(0.0, 5.0, low_open=True,
                                           meaning="coefficient of variation of their intervals"),
    "eyes.microsaccade_mean_deg": Range(0.0, 2.0, low_open=True,
                                        meaning="mean microsaccade amplitude, degrees"),
    "eyes.microsaccade_cv": Range(0.0, 5.0, low_open=True,
                                  meaning="coefficient of variation of their amplitudes"),
    "eyes.microsaccade_max_deg": Range(0.0, 2.0, low_open=True,
                                       meaning="largest microsaccade, degrees"),
}
_NAME_RULES = {
    "R": Range(0.0, 1.0, meaning="attention rate: share of time on the user"),
    "L_s": Range(0.0, 3600.0, low_open=True, meaning="mean attention duration, seconds"),
    "t0_motion_scale": Range(0.0, 1.0, low_open=True, meaning="factor on T_0 after sudden motion"),
    "t0_speech_db_per_halving": Range(0.01, 200.0,
                                      meaning="dB of speech level that halve T_0"),
    "eye_velocity_scale_deg": Range(0.01, 360.0,
                                    meaning="main-sequence amplitude scale, degrees"),
    "interval_mean_s": Range(0.05, 60.0, meaning="mean interval between face saccades, seconds"),
    "mouth_probability": Range(0.0, 1.0, meaning="share of face saccades to the user's mouth"),
}
_SUFFIX_RULES = (
    ("_per_deg_s", Range(0.0, 1.0, meaning="seconds per degree")),
    ("_per_min", _PER_MIN),
    ("_deg_s", Range(0.0, 5000.0, low_open=True, meaning="a velocity, degrees per second")),
    ("_s", _DURATION),
    ("_dbfs", Range(-200.0, 0.0, meaning="a level, dB full scale")),
    ("_scale", _POSITIVE),
    ("_scale_deg", Range(0.01, 360.0, meaning="an angle scale, degrees")),
    ("_deg", Range(meaning="an angle, degrees")),
)


def _rule_for(path: str) -> Range:
    if path in _PATH_RULES:
        return _PATH_RULES[path]
    parts = path.rsplit(".", 2)
    name = parts[-1]
    if name in _NAME_RULES:
        return _NAME_RULES[name]
    if len(parts) == 3 and parts[1].endswith("_per_min"):  # a rate per conversation state
        return _PER_MIN
    for suffix, rule in _SUFFIX_RULES:
        if name.endswith(suffix):
            return rule
    return Range()


@dataclass(frozen=True)
class Leaf:
    """A value field: ``kind`` is number, boolean or string; ``shape`` () or (n,)."""

    path: str
    kind: str
    shape: tuple
    rule: Range
    increasing: bool
    default: Any


@dataclass(frozen=True)
class Struct:
    """An object field: a dataclass (``cls``) or a dict with fixed keys (``cls is dict``)."""

    path: str
    cls: type
    children: dict


def _build(value, path: str):
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        children = {f.name: _build(getattr(value, f.name), _join(path, f.name))
                    for f in dataclasses.fields(value)}
        return Struct(path, type(value), children)
    if isinstance(value, dict):
        return Struct(path, dict, {k: _build(v, _join(path, k)) for k, v in value.items()})
    if isinstance(value, (bool, np.bool_)):
        return Leaf(path, "boolean", (), Range(), False, bool(value))
    if isinstance(value, str):
        return Leaf(path, "string", (), Range(), False, value)
    arr = np.asarray(value)
    if arr.dtype.kind in "iuf" and arr.ndim <= 1:
        name = path.rsplit(".", 1)[-1]
        default = float(arr) if arr.ndim == 0 else tuple(float(x) for x in arr)
        return Leaf(path, "number", arr.shape, _rule_for(path),
                    arr.ndim == 1 and "breakpoints" in name, default)
    raise TypeError(f"{path}: cannot describe a parameter field of type {type(value).__name__} "
                    "in a parameter file")


def _bound_pairs(node: Struct):
    """Scalar fields ``<x>_min<unit>`` / ``<x>_max<unit>`` of one struct: min <= max."""
    for name, child in node.children.items():
        if isinstance(child, Leaf) and child.kind == "number" and not child.shape \
                and "_min" in name:
            other = name.replace("_min", "_max", 1)
            partner = node.children.get(other)
            if isinstance(partner, Leaf) and partner.kind == "number" and not partner.shape:
                yield name, other


@functools.lru_cache(maxsize=1)
def field_tree() -> Struct:
    """The tree of fields of :class:`Params`, from its dataclasses and the paper's defaults."""
    return _build(paper_params(), "")


def leaves(node=None):
    """Every value field of the tree, in declaration order."""
    node = field_tree() if node is None else node
    if isinstance(node, Leaf):
        yield node
        return
    for child in node.children.values():
        yield from leaves(child)


@functools.lru_cache(maxsize=1)
def numeric_fields() -> types.MappingProxyType:
    """Dotted path -> :class:`Leaf` of every numeric field (the keys ``uncertainty`` may use).

    Built once (like :func:`field_tree`), read-only.
    """
    return types.MappingProxyType(
        {leaf.path: leaf for leaf in leaves() if leaf.kind == "number"})


# ---------------------------------------------------------------------------
# Reading JSON safely: the shared strict reader (:mod:`gazeshare._io`).


def _read_text(path: Path, source: str) -> str:
    return read_input_text(path, what="a parameter file", max_bytes=MAX_FILE_BYTES)


def _parse_json(text: str, source: str):
    # duplicate keys are refused by the field walk, which names the field
    return parse_json(text, source, duplicates=True)


# ---------------------------------------------------------------------------
# Validation: plain objects in, Params and clean dicts out.


@dataclass(frozen=True)
class ParamFile:
    """A loaded parameter file: the parameters, their uncertainty and provenance.

    ``uncertainty`` maps dotted field paths to ``{"std", "ci95_low", "ci95_high"[,
    "identified"]}`` as in the file; ``provenance`` is the file's provenance object;
    ``path`` is where it was read from (``None`` for :func:`params_from_dict`).
    """

    params: Params
    uncertainty: dict
    provenance: dict
    path: Path | None = None

    def identified(self, field: str):
        """Whether the calibration could identify ``field`` (bool, or a tuple per element)."""
        leaf = _numeric_leaf(field)
        entry = self.uncertainty.get(field, {})
        flag = entry.get("identified", True)
        if leaf.shape and isinstance(flag, bool):
            return (flag,) * leaf.shape[0]
        return tuple(flag) if isinstance(flag, list) else flag

    def ci95(self, field: str):
        """``(low, high)`` of the 95% interval of ``field``, or ``None`` when the file has none."""
        _numeric_leaf(field)
        entry = self.uncertainty.get(field)
        if entry is None:
            return None
        return entry["ci95_low"], entry["ci95_high"]


def _numeric_leaf(field: str) -> Leaf:
    leaf = numeric_fields().get(field)
    if leaf is None:
        raise KeyError(f"{field!r} is not a numeric parameter field")
    return leaf


class _Checker(Checker):
    def obj(self, value, path: str, *, required=(), optional=(), closed=True, hint=None):
        return super().obj(value, path, required=required, optional=optional, closed=closed,
                           hint=hint or "the fields are listed in docs/parameter-file.md")

    def free_json(self, value, path: str, depth=0, max_depth=_MAX_DEPTH):
        return super().free_json(value, path, depth, max_depth)

    # -- the parameters ------------------------------------------------------

    def node(self, node, value):
        if isinstance(node, Leaf):
            return self.leaf(node, value)
        self.obj(value, node.path, required=tuple(node.children))
        built = {name: self.node(child, value[name]) for name, child in node.children.items()}
        for low, high in _bound_pairs(node):
            if built[low] > built[high]:
                self.fail(_join(node.path, low), f"must be <= {_join(node.path, high)} "
                          f"({built[high]!r}), got {built[low]!r}")
        return built if node.cls is dict else node.cls(**built)

    def leaf(self, leaf: Leaf, value):
        if leaf.kind == "boolean":
            return self.boolean(value, leaf.path)
        if leaf.kind == "string":
            text = self.string(value, leaf.path)
            return self.one_of(text, leaf.path, SHARE_MODELS) if leaf.path == "share.model" \
                else text
        if not leaf.shape:
            return self.number(value, leaf.path, leaf.rule)
        n = leaf.shape[0]
        if not isinstance(value, list):
            self.fail(leaf.path, f"must be a list of {n} numbers, got {_describe(value)}")
        if len(value) != n:
            self.fail(leaf.path, f"must have {n} elements, got {len(value)}")
        out = []
        for i, item in enumerate(value):
            x = self.number(item, f"{leaf.path}[{i}]", leaf.rule)
            if leaf.increasing and i and not x > out[-1]:
                self.fail(f"{leaf.path}[{i}]", f"must be greater than {leaf.path}[{i - 1}] "
                          f"({out[-1]!r}), got {_num(item)}")
            out.append(x)
        return tuple(out)

    # -- uncertainty -----------------------------------------------------------

    def uncertainty(self, value) -> dict:
        self.obj(value, "uncertainty", closed=False)
        fields = numeric_fields()
        out = {}
        for key, entry in value.items():
            path = ("uncertainty." + key if re.fullmatch(r"[A-Za-z_][A-Za-z0-9_.\[\]]*", key)
                    else f"uncertainty[{json.dumps(key)}]")
            leaf = fields.get(key)
            if leaf is None:
                hint = difflib.get_close_matches(key, list(fields), n=1)
                self.fail(path, "not a numeric parameter field"
                          + (f" (did you mean {hint[0]}?)" if hint else ""))
            out[key] = self.uncertainty_entry(leaf, entry, path)
        return out

    def uncertainty_entry(self, leaf: Leaf, entry, path: str) -> dict:
        self.obj(entry, path, required=UNCERTAINTY_KEYS[:3], optional=UNCERTAINTY_KEYS[3:])
        shape = leaf.shape
        n = shape[0] if shape else None
        ident = entry.get("identified", True)
        ipath = f"{path}.identified"
        if isinstance(ident, list) and n is not None:
            if len(ident) != n:
                self.fail(ipath, f"must have {n} elements like {leaf.path}, got {len(ident)}")
            flags = [self.boolean(v, f"{ipath}[{i}]") for i, v in enumerate(ident)]
        else:
            if not isinstance(ident, bool):
                want = "true/false or a list of them" if n is not None else "true or false"
                self.fail(ipath, f"must be {want}, got {_describe(ident)}")
            flags = [ident] * (n or 1)
        parts = {}
        for name in UNCERTAINTY_KEYS[:3]:
            raw = entry[name]
            p = f"{path}.{name}"
            if n is None:
                items, paths = [raw], [p]
            else:
                if not isinstance(raw, list):
                    self.fail(p, f"must be a list of {n} numbers like {leaf.path}, "
                              f"got {_describe(raw)}")
                if len(raw) != n:
                    self.fail(p, f"must have {n} elements like {leaf.path}, got {len(raw)}")
                items, paths = raw, [f"{p}[{i}]" for i in range(n)]
            vals = []
            for item, ip, flag in zip(items, paths, flags):
                if item is None:
                    if flag:
                        self.fail(ip, "null is only allowed where identified is false")
                    vals.append(None)
                else:
                    rule = Range(0.0) if name == "std" else Range()
                    vals.append(self.number(item, ip, rule))
            parts[name] = vals
        for i, (lo, hi) in enumerate(zip(parts["ci95_low"], parts["ci95_high"])):
            if lo is not None and hi is not None and lo > hi:
                where = f"{path}.ci95_low" + (f"[{i}]" if n is not None else "")
                self.fail(where, f"must be <= ci95_high ({hi!r}), got {lo!r}")
        out = {name: (vals if n is not None else vals[0]) for name, vals in parts.items()}
        if "identified" in entry:
            out["identified"] = flags if isinstance(ident, list) else ident
        return out

    # -- provenance ------------------------------------------------------------

    def provenance(self, value) -> dict:
        p = "provenance"
        self.obj(value, p, required=PROVENANCE_REQUIRED, optional=PROVENANCE_OPTIONAL)
        out = {"tool_version": self.string(value["tool_version"], f"{p}.tool_version"),
               "created_utc": self.utc(value["created_utc"], f"{p}.created_utc")}
        if "inputs" in value:
            inputs = value["inputs"]
            if not isinstance(inputs, list):
                self.fail(f"{p}.inputs", f"must be a list of objects, got {_describe(inputs)}")
            out["inputs"] = []
            for i, item in enumerate(inputs):
                ip = f"{p}.inputs[{i}]"
                self.obj(item, ip, required=("path", "sha256"), optional=("bytes",))
                rec = {"path": self.string(item["path"], f"{ip}.path"),
                       "sha256": self.string(item["sha256"], f"{ip}.sha256", _SHA256_RE,
                                             "64 lowercase hex digits")}
                if "bytes" in item:
                    rec["bytes"] = self.integer(item["bytes"], f"{ip}.bytes")
                out["inputs"].append(rec)
        if "counts" in value:
            counts = self.obj(value["counts"], f"{p}.counts", optional=COUNT_KEYS)
            out["counts"] = {k: self.integer(v, f"{p}.counts.{k}") for k, v in counts.items()}
        if "residual_rms_deg" in value:
            v = value["residual_rms_deg"]
            out["residual_rms_deg"] = (None if v is None else
                                       self.number(v, f"{p}.residual_rms_deg", Range(0.0)))
        if "solver" in value:
            sp = f"{p}.solver"
            solver = self.obj(value["solver"], sp, required=("name",),
                              optional=("options", "iterations", "converged"))
            rec = {"name": self.string(solver["name"], f"{sp}.name")}
            if "options" in solver:
                self.obj(solver["options"], f"{sp}.options", closed=False)
                rec["options"] = self.free_json(solver["options"], f"{sp}.options")
            for key, check in (("iterations", self.integer), ("converged", self.boolean)):
                if key in solver:
                    v = solver[key]
                    rec[key] = None if v is None else check(v, f"{sp}.{key}")
            out["solver"] = rec
        if "goodness_of_fit" in value:
            gp = f"{p}.goodness_of_fit"
            gof = self.obj(value["goodness_of_fit"], gp,
                           required=("verdict", "residual_scale_deg", "noise_deg"), closed=False)
            rec = self.free_json(gof, gp)
            self.one_of(gof["verdict"], f"{gp}.verdict", GOODNESS_VERDICTS)
            for key in ("residual_scale_deg", "noise_deg"):
                v = gof[key]
                rec[key] = None if v is None else self.number(v, f"{gp}.{key}", Range(0.0))
            out["goodness_of_fit"] = rec
        if "model_selection" in value:
            mp = f"{p}.model_selection"
            sel = self.obj(value["model_selection"], mp,
                           required=("selected", "rule", "candidates"), closed=False)
            rec = self.free_json(sel, mp)
            self.one_of(sel["selected"], f"{mp}.selected", SHARE_MODELS)
            self.obj(sel["candidates"], f"{mp}.candidates", closed=False)
            out["model_selection"] = rec
        if "notes" in value:
            out["notes"] = self.string(value["notes"], f"{p}.notes")
        if "extra" in value:
            self.obj(value["extra"], f"{p}.extra", closed=False)
            out["extra"] = self.free_json(value["extra"], f"{p}.extra")
        return out

    def utc(self, value, path: str) -> str:
        self.string(value, path, _UTC_RE, "an ISO 8601 UTC time such as 2026-01-31T12:00:00Z")
        try:
            _dt.datetime.fromisoformat(value.replace("Z", "+00:00"))
        except ValueError:
            self.fail(path, f"not a valid date and time, got {_short(json.dumps(value))}")
        return value

    # -- the document ----------------------------------------------------------

    def document(self, doc) -> ParamFile:
        if not isinstance(doc, dict):
            self.fail("", "must be a JSON object (a gazeshare parameter file), "
                      f"got {_describe(doc)}")
        if getattr(doc, "duplicates", None):
            self.fail(_key(doc.duplicates[0]), "duplicate key")
        if "format" not in doc:
            self.fail("format", f"missing; not a gazeshare parameter file "
                      f"(expected \"format\": \"{FORMAT}\")")
        if doc["format"] != FORMAT:
            self.fail("format", f"must be \"{FORMAT}\", got {_describe(doc['format'])}")
        if "schema_version" not in doc:
            self.fail("schema_version", "missing (required)")
        version = doc["schema_version"]
        if isinstance(version, bool) or not isinstance(version, int):
            self.fail("schema_version", f"must be an integer, got {_describe(version)}")
        if version > SCHEMA_VERSION:
            self.fail("schema_version", f"{version} was written by a newer gazeshare (this "
                      f"one reads up to {SCHEMA_VERSION}); upgrade gazeshare to read it")
        if version < 1:
            self.fail("schema_version", f"must be >= 1, got {version}")
        while version < SCHEMA_VERSION:
            doc = _MIGRATIONS[version](doc)
            version += 1
        self.obj(doc, "", required=TOP_LEVEL_KEYS, optional=OPTIONAL_TOP_LEVEL_KEYS)
        tree = field_tree()
        params = Params(**{name: self.node(child, doc[name])
                           for name, child in tree.children.items() if name in doc})
        uncertainty = self.uncertainty(doc["uncertainty"])
        provenance = self.provenance(doc["provenance"])
        return ParamFile(params, uncertainty, provenance)


PROVENANCE_REQUIRED = ("tool_version", "created_utc")
PROVENANCE_OPTIONAL = ("inputs", "counts", "residual_rms_deg", "solver", "goodness_of_fit",
                       "model_selection", "notes", "extra")
GOODNESS_VERDICTS = ("adequate", "inadequate")
COUNT_KEYS = ("subjects", "trials", "samples")


def params_from_dict(obj, *, source: str = "params") -> ParamFile:
    """Validate a parsed ``gazeshare.params`` document and build a :class:`ParamFile`.

    ``source`` names the document in error messages (normally the file name).
    Raises :class:`InputError` with one line ``<source>: <field>: <what is wrong>``.
    """
    return _Checker(_one_line(str(source))).document(obj)


def load_params(path) -> ParamFile:
    """Read and validate a parameter file; raise :class:`InputError` naming the field if bad."""
    source = _one_line(str(path))
    doc = _parse_json(_read_text(Path(path), source), source)
    return dataclasses.replace(params_from_dict(doc, source=source), path=Path(path))


# ---------------------------------------------------------------------------
# Writing.


def params_to_dict(params: Params, *, uncertainty=None, provenance=None,
                   source: str = "params") -> dict:
    """The ``gazeshare.params`` document for ``params`` (validated as the loader would).

    ``uncertainty`` maps dotted field paths to ``{"std", "ci95_low", "ci95_high"[,
    "identified"]}`` (numpy arrays are fine); ``provenance`` defaults to
    :func:`make_provenance` with no inputs, and missing ``tool_version`` /
    ``created_utc`` are filled in. One person's parameters per file: a batched
    field (an array where the paper has a scalar) is a ``ValueError``.
    """
    if not isinstance(params, Params):
        raise TypeError(f"params must be a gazeshare.model.Params, got {type(params).__name__}")
    tree = field_tree()
    doc = {"format": FORMAT, "schema_version": SCHEMA_VERSION}
    for name, child in tree.children.items():
        doc[name] = _dump_node(child, getattr(params, name))
    doc["uncertainty"] = {str(k): _nan_to_null(_plain(v)) for k, v in (uncertainty or {}).items()}
    if provenance is None:
        prov = make_provenance()
    else:
        prov = dict(_plain(provenance))
        # tool_version and created_utc first; the defaults only where they are missing
        base = (prov if "tool_version" in prov and "created_utc" in prov
                else make_provenance())
        prov = {"tool_version": base["tool_version"], "created_utc": base["created_utc"], **prov}
    doc["provenance"] = prov
    # The checker sees what the loader would: plain JSON types (``_plain``), and it refuses
    # non-finite numbers itself, so no text round trip is needed.
    params_from_dict(doc, source=source)
    return doc


def _dump_node(node, value):
    if isinstance(node, Struct):
        if node.cls is dict:
            if not isinstance(value, dict) or set(value) != set(node.children):
                raise ValueError(f"{node.path}: expected keys {_list(tuple(node.children))}, "
                                 f"got {value!r}")
            return {k: _dump_node(c, value[k]) for k, c in node.children.items()}
        return {k: _dump_node(c, getattr(value, k)) for k, c in node.children.items()}
    if node.kind != "number":
        return value
    kind = type(value)
    if not node.shape:
        if kind is float or kind is np.float64:  # the common case, without an array
            return float(value)
    elif kind is tuple and len(value) == node.shape[0]:
        items = [float(x) for x in value if type(x) is float or type(x) is np.float64]
        if len(items) == len(value):
            return items
    arr = np.asarray(value, dtype=float)
    if arr.shape != node.shape:
        raise ValueError(f"{node.path}: expected shape {node.shape}, got {arr.shape}; a parameter "
                         "file holds one person's parameters (save a batch as one file each)")
    return float(arr) if arr.ndim == 0 else [float(x) for x in arr]


def _plain(value):
    """Numpy/JAX values and tuples to JSON-ready Python values."""
    if isinstance(value, dict):
        return {str(k): _plain(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_plain(v) for v in value]
    if value is None or isinstance(value, (bool, str)):
        return value
    if isinstance(value, np.bool_):
        return bool(value)
    if isinstance(value, numbers.Integral):
        return int(value)
    if isinstance(value, numbers.Real):
        return float(value)
    if hasattr(value, "__array__"):
        arr = np.asarray(value)
        return _plain(arr.tolist())
    raise TypeError(f"cannot write a {type(value).__name__} to a parameter file")


def _nan_to_null(value):
    # Fits mark what they could not estimate with NaN; the file says null (allowed
    # only where identified is false).
    if isinstance(value, dict):
        return {k: _nan_to_null(v) for k, v in value.items()}
    if isinstance(value, list):
        return [_nan_to_null(v) for v in value]
    return None if isinstance(value, float) and math.isnan(value) else value


def dumps_params(doc: dict) -> str:
    """The file text: 2-space indent, short lists of numbers on one line, UTF-8, final newline."""
    return _dumps(doc, 0) + "\n"


# ``json.dumps(s, ensure_ascii=False)`` of a str is exactly this C function (no encoder
# object is built per call); json writes floats with ``float.__repr__`` and ints with
# ``int.__repr__`` (also for subclasses). Anything else goes through ``json.dumps``.
_encode_str = json.encoder.encode_basestring
_float_repr = float.__repr__
_int_repr = int.__repr__
_isfinite = math.isfinite
_NESTED = (dict, list)


def _scalar(value) -> str:
    """``json.dumps(value, ensure_ascii=False)`` of a non-container; non-finite floats refused."""
    kind = type(value)
    if kind is float:
        if _isfinite(value):
            return _float_repr(value)
    elif kind is str:
        return _encode_str(value)
    elif kind is bool:
        return "true" if value else "false"
    elif kind is int:
        return _int_repr(value)
    elif value is None:
        return "null"
    if isinstance(value, float) and not _isfinite(value):
        raise ValueError(f"cannot write {value!r}: parameter files hold finite numbers only")
    return json.dumps(value, ensure_ascii=False)


def _key_text(key) -> str:
    return _encode_str(key) if type(key) is str else json.dumps(key, ensure_ascii=False)


def _dumps(value, level):
    # Layout: an object whose values hold no object or list goes on one line when that line
    # is at most 72 characters; a list of scalars always goes on one line; everything else
    # one item per line, indented 2 spaces per level.
    if isinstance(value, dict):
        if not value:
            return "{}"
        nested = False
        for v in value.values():
            if isinstance(v, _NESTED):
                nested = True
                break
        if not nested:
            # (the common key and value types inline: this runs for every truth file)
            parts = [(_encode_str(k) if type(k) is str else _key_text(k)) + ": "
                     + (_float_repr(v) if type(v) is float and _isfinite(v) else _scalar(v))
                     for k, v in value.items()]
            inline = "{" + ", ".join(parts) + "}"
            if len(inline) <= 72:
                return inline
            pad = "  " * (level + 1)
            return ("{\n" + pad + (",\n" + pad).join(parts) + "\n" + "  " * level + "}")
        pad = "  " * (level + 1)
        items = [(_encode_str(k) if type(k) is str else _key_text(k)) + ": "
                 + (_dumps(v, level + 1) if isinstance(v, _NESTED) else _scalar(v))
                 for k, v in value.items()]
        return "{\n" + pad + (",\n" + pad).join(items) + "\n" + "  " * level + "}"
    if isinstance(value, list):
        for v in value:
            if isinstance(v, _NESTED):
                break
        else:
            return "[" + ", ".join([_float_repr(v) if type(v) is float and _isfinite(v)
                                    else _scalar(v) for v in value]) + "]"
        pad = "  " * (level + 1)
        return ("[\n" + pad + (",\n" + pad).join([_dumps(v, level + 1) for v in value])
                + "\n" + "  " * level + "]")
    return _scalar(value)


def save_params(path, params: Params, *, uncertainty=None, provenance=None,
                overwrite: bool = False, durable: bool = True) -> Path:
    """Write ``params`` as a ``gazeshare.params`` file, atomically; return the path.

    The document is validated first (nothing is written for invalid values). An
    existing file with different content is an :class:`InputError` unless
    ``overwrite=True``; an identical one is left as it is. ``durable=False`` skips
    the file's and its folder's fsync (still atomic); for bulk writers that fill a
    temporary folder, sync once and rename the folder into place.
    """
    path = Path(path)
    source = _one_line(str(path))
    doc = params_to_dict(params, uncertainty=uncertainty, provenance=provenance, source=source)
    data = dumps_params(doc).encode("utf-8")
    if path.is_dir():
        raise InputError(f"{source}: is a directory, not a parameter file name")
    if overwrite:
        atomic_write_bytes(path, data, durable=durable)
        return path
    if _same_content(path, data):
        return path
    try:
        _write_new(path, data, durable=durable)
    except FileExistsError:
        if _same_content(path, data):
            return path
        raise InputError(f"{source}: exists and differs from the parameters being saved; "
                         "refusing to overwrite it (pass overwrite=True to replace it)") from None
    return path


def _same_content(path: Path, data: bytes) -> bool:
    try:
        with open(path, "rb") as fh:
            return fh.read(len(data) + 1) == data
    except FileNotFoundError:
        return False


def _write_new(path: Path, data: bytes, *, durable: bool = True) -> None:
    """Create ``path`` atomically with ``data``; FileExistsError if it exists (no race).

    Temp file + fsync, then a hard link (which never replaces); where the
    filesystem has no hard links, an exists-check and rename.
    """
    fd, tmp = new_temp_file(path)
    try:
        with os.fdopen(fd, "wb") as fh:
            fh.write(data)
            fh.flush()
            if durable:
                os.fsync(fh.fileno())
        try:
            os.link(tmp, path)
        except FileExistsError:
            raise
        except OSError:
            if path.exists():
                raise FileExistsError(str(path)) from None
            os.replace(tmp, path)
        if durable:
            fsync_dir(path.parent)
    finally:
        try:
            os.unlink(tmp)
        except FileNotFoundError:
            pass


def make_provenance(inputs=(), *, counts=None, residual_rms_deg=None, solver=None,
                    notes=None, extra=None, created_utc=None, goodness_of_fit=None) -> dict:
    """A provenance object: tool version, UTC time, sha256 of each input file, fit summary.

    ``inputs`` are file paths (hashed in 1 MiB chunks) or their :func:`file_record`
    mappings (a caller writing many files from the same inputs hashes them once);
    ``counts`` a mapping with
    ``subjects``/``trials``/``samples``; ``solver`` a mapping with ``name`` and
    optionally ``options``, ``iterations``, ``converged``; ``created_utc`` a
    ``datetime`` (default: now) or an ISO 8601 UTC string; ``goodness_of_fit`` a
    mapping with ``verdict`` (``"adequate"``/``"inadequate"``), ``residual_scale_deg``,
    ``noise_deg`` and more (whether the paper's model describes the unit's data).
    """
    from gazeshare import __version__

    if created_utc is None:
        created_utc = _dt.datetime.now(_dt.timezone.utc)
    if isinstance(created_utc, _dt.datetime):
        if created_utc.tzinfo is None:
            raise ValueError("created_utc must be timezone-aware (UTC)")
        created_utc = (created_utc.astimezone(_dt.timezone.utc)
                       .isoformat(timespec="seconds").replace("+00:00", "Z"))
    prov = {"tool_version": __version__, "created_utc": created_utc}
    if isinstance(inputs, (str, os.PathLike)):
        inputs = [inputs]
    if inputs:
        prov["inputs"] = [dict(p) if isinstance(p, Mapping) else file_record(p)
                          for p in inputs]
    if counts is not None:
        prov["counts"] = {k: int(v) for k, v in dict(counts).items()}
    if residual_rms_deg is not None:
        prov["residual_rms_deg"] = float(residual_rms_deg)
    if solver is not None:
        prov["solver"] = _plain(dict(solver))
    if goodness_of_fit is not None:
        prov["goodness_of_fit"] = _plain(dict(goodness_of_fit))
    if notes is not None:
        prov["notes"] = str(notes)
    if extra is not None:
        prov["extra"] = _plain(dict(extra))
    return prov


def file_record(path) -> dict:
    """``{"path", "sha256", "bytes"}`` of a file, hashing it in chunks."""
    try:
        with open(path, "rb") as fh:
            digest, size = sha256_of(fh)
    except OSError as exc:
        raise InputError(f"{_one_line(str(path))}: cannot read input file: "
                         f"{exc.strerror or exc}") from None
    return {"path": str(path), "sha256": digest, "bytes": size}


# ---------------------------------------------------------------------------
# Message helpers (everything one line), shared with the other readers.

_one_line = one_line
_key = key_text
_short = short
_num = num_text
_describe = describe
_join = join


def _list(names) -> str:
    return ", ".join(names)
