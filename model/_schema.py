"""The JSON Schema of ``gazeshare.params`` files, generated from the same field tree as the loader.

Regenerate the shipped copy after changing a parameter dataclass::

    python -m gazeshare.model._schema          # rewrites model/params.schema.json
    python -m gazeshare.model._schema --check  # exit 1 if the shipped copy is stale

The schema checks structure, types and per-value ranges. A few rules JSON
Schema cannot say are checked by the loader only: breakpoints strictly
increasing, NaN/Infinity and duplicate keys (the JSON parser decides those),
``ci95_low <= ci95_high``, ``null`` only where ``identified`` is false, real
calendar dates, UTF-8 and the size limit. So every file the loader accepts the
schema accepts, not the reverse.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from ._paramfile import (
    COUNT_KEYS,
    FORMAT,
    PROVENANCE_OPTIONAL,
    PROVENANCE_REQUIRED,
    SCHEMA_VERSION,
    SHA256_PATTERN,
    OPTIONAL_TOP_LEVEL_KEYS,
    TOP_LEVEL_KEYS,
    UTC_PATTERN,
    Leaf,
    Range,
    Struct,
    field_tree,
    leaves,
    numeric_fields,
)

SCHEMA_PATH = Path(__file__).with_name("params.schema.json")
SCHEMA_ID = "urn:gazeshare:params:schema_version:2"


def _number(rule: Range) -> dict:
    out = {"type": "number"}
    if rule.low is not None:
        out["exclusiveMinimum" if rule.low_open else "minimum"] = rule.low
    if rule.high is not None:
        out["exclusiveMaximum" if rule.high_open else "maximum"] = rule.high
    return out


def _leaf(leaf: Leaf) -> dict:
    if leaf.kind == "boolean":
        return {"type": "boolean", "default": leaf.default}
    if leaf.kind == "string":
        if leaf.path == "share.model":
            from ._params import SHARE_MODELS

            return {"enum": list(SHARE_MODELS), "default": leaf.default}
        return {"type": "string", "default": leaf.default}
    description = f"{leaf.rule.meaning}; {leaf.rule.describe()}"
    if not leaf.shape:
        return {**_number(leaf.rule), "description": description, "default": leaf.default}
    n = leaf.shape[0]
    if leaf.increasing:
        description += "; strictly increasing (checked by the loader)"
    return {"type": "array", "items": _number(leaf.rule), "minItems": n, "maxItems": n,
            "description": description, "default": list(leaf.default)}


def _node(node) -> dict:
    if isinstance(node, Leaf):
        return _leaf(node)
    return {"type": "object", "required": list(node.children),
            "properties": {k: _node(c) for k, c in node.children.items()},
            "additionalProperties": False}


def _shaped(item: dict, shape: tuple) -> dict:
    if not shape:
        return item
    return {"type": "array", "items": item, "minItems": shape[0], "maxItems": shape[0]}


def _uncertainty_entry(leaf: Leaf) -> dict:
    identified = {"type": "boolean"}
    if leaf.shape:
        identified = {"anyOf": [identified, _shaped(identified, leaf.shape)]}
    return {
        "type": "object",
        "required": ["std", "ci95_low", "ci95_high"],
        "properties": {
            "std": _shaped({"type": ["number", "null"], "minimum": 0}, leaf.shape),
            "ci95_low": _shaped({"type": ["number", "null"]}, leaf.shape),
            "ci95_high": _shaped({"type": ["number", "null"]}, leaf.shape),
            "identified": identified,
        },
        "additionalProperties": False,
    }


def _provenance() -> dict:
    count = {"type": "integer", "minimum": 0}
    props = {
        "tool_version": {"type": "string", "description": "gazeshare version that wrote the file"},
        "created_utc": {"type": "string", "pattern": UTC_PATTERN,
                        "description": "when the file was written, ISO 8601 UTC"},
        "inputs": {"type": "array", "description": "the input data files, with their sha256",
                   "items": {"type": "object", "required": ["path", "sha256"],
                             "properties": {"path": {"type": "string"},
                                            "sha256": {"type": "string",
                                                       "pattern": SHA256_PATTERN},
                                            "bytes": count},
                             "additionalProperties": False}},
        "counts": {"type": "object", "properties": {k: count for k in COUNT_KEYS},
                   "additionalProperties": False},
        "residual_rms_deg": {"type": ["number", "null"], "minimum": 0,
                             "description": "RMS of the fit residuals, degrees"},
        "solver": {"type": "object", "required": ["name"],
                   "properties": {"name": {"type": "string"},
                                  "options": {"type": "object"},
                                  "iterations": {"type": ["integer", "null"], "minimum": 0},
                                  "converged": {"type": ["boolean", "null"]}},
                   "additionalProperties": False},
        "goodness_of_fit": {
            "type": "object", "required": ["verdict", "residual_scale_deg", "noise_deg"],
            "description": "whether the paper's model describes this unit's data "
                           "(docs/calibration.md)",
            "properties": {"verdict": {"enum": ["adequate", "inadequate"]},
                           "residual_scale_deg": {"type": ["number", "null"], "minimum": 0},
                           "noise_deg": {"type": ["number", "null"], "minimum": 0}}},
        "model_selection": {
            "type": "object", "required": ["selected", "rule", "candidates"],
            "description": "which share model the data chose, and each candidate's "
                           "held-out residual scale (docs/calibration.md)",
            "properties": {"selected": {"enum": ["paper", "eye_range"]},
                           "rule": {"type": "string"},
                           "candidates": {"type": "object"}}},
        "notes": {"type": "string"},
        "extra": {"type": "object", "description": "free-form, for tools"},
    }
    assert set(props) == set(PROVENANCE_REQUIRED + PROVENANCE_OPTIONAL)
    return {"type": "object", "required": list(PROVENANCE_REQUIRED), "properties": props,
            "additionalProperties": False}


def params_json_schema() -> dict:
    """The JSON Schema (draft 2020-12) of ``gazeshare.params`` files of this schema_version."""
    tree: Struct = field_tree()
    props = {
        "format": {"const": FORMAT},
        "schema_version": {"type": "integer", "const": SCHEMA_VERSION},
        **{name: _node(child) for name, child in tree.children.items()},
        "uncertainty": {
            "type": "object",
            "description": "per fitted field (dotted path): std and 95% interval, same shape "
                           "as the field; identified=false marks a value kept at its prior",
            "properties": {path: _uncertainty_entry(leaf)
                           for path, leaf in numeric_fields().items()},
            "additionalProperties": False,
        },
        "provenance": _provenance(),
    }
    assert set(props) == set(TOP_LEVEL_KEYS + OPTIONAL_TOP_LEVEL_KEYS)
    return {
        "$schema": "https://json-schema.org/draft/2020-12/schema",
        "$id": SCHEMA_ID,
        "title": "gazeshare parameter file",
        "description": "Share, transition and attention parameters of a CG character "
                       "(Hoshino & Mori), with uncertainty and provenance. See "
                       "docs/parameter-file.md.",
        "type": "object",
        "required": list(TOP_LEVEL_KEYS),
        "properties": props,
        "additionalProperties": False,
    }


def fields_markdown() -> str:
    """A Markdown table of every parameter field: shape, allowed values, paper default, meaning."""
    rows = ["| field | value | allowed | paper default | meaning |", "|---|---|---|---|---|"]
    for leaf in leaves():
        if leaf.kind != "number":
            allowed, meaning = "", ""
            if leaf.path == "share.model":
                from ._params import SHARE_MODELS

                allowed = " or ".join(f"`{json.dumps(m)}`" for m in SHARE_MODELS)
                meaning = ("the share model: eq. 3-8 as printed, or the eye-range model "
                           "(docs/share-model.md)")
            rows.append(f"| `{leaf.path}` | {leaf.kind} | {allowed} | "
                        f"`{json.dumps(leaf.default)}` | {meaning} |")
            continue
        shape = f"{leaf.shape[0]} numbers" if leaf.shape else "number"
        allowed = leaf.rule.describe()
        if leaf.increasing:
            allowed += ", strictly increasing"
        default = (json.dumps(list(leaf.default)) if leaf.shape else f"{leaf.default:g}")
        rows.append(f"| `{leaf.path}` | {shape} | {allowed} | `{default}` | {leaf.rule.meaning} |")
    return "\n".join(rows) + "\n"


def schema_text() -> str:
    return json.dumps(params_json_schema(), indent=2) + "\n"


def shipped_params_json_schema() -> dict:
    """The schema file shipped in the package (``gazeshare/model/params.schema.json``)."""
    from importlib import resources

    return json.loads(resources.files("gazeshare.model").joinpath("params.schema.json")
                      .read_text(encoding="utf-8"))


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog="python -m gazeshare.model._schema",
                                     description="Regenerate the shipped params JSON Schema.")
    parser.add_argument("-o", "--output", type=Path, default=SCHEMA_PATH)
    parser.add_argument("--check", action="store_true",
                        help="exit 1 if the file differs from the generated schema")
    parser.add_argument("--markdown", action="store_true",
                        help="print the field table of docs/parameter-file.md instead")
    args = parser.parse_args(argv)
    if args.markdown:
        print(fields_markdown(), end="")
        return 0
    text = schema_text()
    if args.check:
        current = args.output.read_text(encoding="utf-8") if args.output.exists() else None
        if current != text:
            print(f"{args.output}: stale; run python -m gazeshare.model._schema", file=sys.stderr)
            return 1
        return 0
    from gazeshare._io import atomic_write_text

    atomic_write_text(args.output, text)
    print(args.output)
    return 0


if __name__ == "__main__":
    sys.exit(main())
