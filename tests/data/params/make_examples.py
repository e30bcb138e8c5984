"""Regenerate the example parameter files in this folder (run after a field change).

    python tests/data/params/make_examples.py

- paper.json: the paper's values (gazeshare.model.paper_params()).
- fitted_subject.json: hand-made values shaped like a calibration output (uncertainty,
  a breakpoint the data cannot identify, provenance); illustrative, NOT a real fit.
- malformed/*.json: one defect each; malformed_expected.json says which field the loader must
  name ("prefix" of the message after "<file>: ") and whether JSON Schema can see
  the defect ("rejects"), cannot ("accepts": loader-only rules), or the file is not
  JSON at all ("unparseable").
"""

from __future__ import annotations

import copy
import json
from pathlib import Path

from gazeshare._io import atomic_write_text
from gazeshare.model import paper_params, save_params
from gazeshare.model._paramfile import dumps_params, make_provenance, params_to_dict
from gazeshare.model._schema import fields_markdown

HERE = Path(__file__).resolve().parent
DOCS = HERE.parents[2] / "docs" / "parameter-file.md"
CREATED = "2026-01-15T09:30:00Z"


def fitted():
    p = paper_params()
    share = p.share.__class__(yaw_breakpoints_deg=(16.8, 31.5, 47.2, 130.0),
                              pitch_breakpoints_deg=(9.1, 21.4), alpha=0.93, beta=0.97)
    transition = p.transition.__class__(**{**vars(p.transition), "head_latency_s": 0.052,
                                           "torso_latency_s": 0.12})
    params = p.replace(share=share, transition=transition)
    uncertainty = {
        "share.yaw_breakpoints_deg": {"std": [0.9, 1.4, 2.1, None],
                                      "ci95_low": [15.0, 28.8, 43.1, None],
                                      "ci95_high": [18.6, 34.2, 51.3, None],
                                      "identified": [True, True, True, False]},
        "share.pitch_breakpoints_deg": {"std": [0.7, 1.6], "ci95_low": [7.7, 18.3],
                                        "ci95_high": [10.5, 24.5]},
        "share.alpha": {"std": 0.02, "ci95_low": 0.89, "ci95_high": 0.97, "identified": True},
        "share.beta": {"std": 0.015, "ci95_low": 0.94, "ci95_high": 1.0},
        "transition.head_latency_s": {"std": 0.006, "ci95_low": 0.040, "ci95_high": 0.064},
        "transition.torso_latency_s": {"std": 0.05, "ci95_low": 0.02, "ci95_high": 0.22,
                                       "identified": True},
    }
    provenance = {
        "tool_version": "0.1.0", "created_utc": CREATED,
        "inputs": [{"path": "cohort/endpoints.csv",
                    "sha256": "3f0a6c2b9d1e4f5a7b8c9d0e1f2a3b4c5d6e7f8091a2b3c4d5e6f708192a3b4c",
                    "bytes": 48213}],
        "counts": {"subjects": 1, "trials": 64, "samples": 64},
        "residual_rms_deg": 1.83,
        "solver": {"name": "optimistix.LevenbergMarquardt",
                   "options": {"rtol": 1e-08, "atol": 1e-08, "max_steps": 256},
                   "iterations": 23, "converged": True},
        "notes": "illustrative example shaped like a calibration output; not a real fit. "
                 "b4 is not identified (no trial beyond 120 deg), so the prior 130 deg is kept.",
        "extra": {"subject": "s01", "by": "subject"},
    }
    return params, uncertainty, provenance


def _set(doc, path, value):
    *head, last = path
    obj = doc
    for part in head:
        obj = obj[part]
    obj[last] = value


def _delete(doc, path):
    *head, last = path
    obj = doc
    for part in head:
        obj = obj[part]
    del obj[last]


# name -> (edit of the fitted document or raw text, message prefix, schema verdict)
MALFORMED = {
    "breakpoints_not_increasing": (
        lambda d: _set(d, ["share", "yaw_breakpoints_deg"], [15.0, 30.0, 25.0, 130.0]),
        "share.yaw_breakpoints_deg[2]: must be greater than share.yaw_breakpoints_deg[1] "
        "(30.0), got 25.0", "accepts"),
    "alpha_out_of_range": (lambda d: _set(d, ["share", "alpha"], 1.5),
                           "share.alpha: must be in [0, 1], got 1.5", "rejects"),
    "beta_boolean": (lambda d: _set(d, ["share", "beta"], True),
                     "share.beta: must be a number, got true", "rejects"),
    "rate_nan": ("NaN", "attention.states.idle.R: must be a finite number, got NaN", "accepts"),
    "unknown_key": (lambda d: _set(d, ["transition", "head_latency"], 0.04),
                    "transition.head_latency: unknown key (did you mean "
                    "transition.head_latency_s?)", "rejects"),
    "missing_section": (lambda d: _delete(d, ["attention", "motion"]),
                        "attention.motion: missing (required)", "rejects"),
    "newer_schema_version": (lambda d: _set(d, ["schema_version"], 3),
                             "schema_version: 3 was written by a newer gazeshare", "rejects"),
    "wrong_format": (lambda d: _set(d, ["format"], "gazeshare.trace"),
                     "format: must be \"gazeshare.params\"", "rejects"),
    "duplicate_key": ("DUP", "share.alpha: duplicate key", "accepts"),
    "uncertainty_shape": (
        lambda d: _set(d, ["uncertainty", "share.yaw_breakpoints_deg", "std"], [1.0, 1.0, 1.0]),
        "uncertainty.share.yaw_breakpoints_deg.std: must have 4 elements", "rejects"),
    "uncertainty_unknown_field": (
        lambda d: _set(d, ["uncertainty", "share.gamma"],
                       {"std": 0.1, "ci95_low": 0.0, "ci95_high": 0.4}),
        "uncertainty.share.gamma: not a numeric parameter field", "rejects"),
    "uncertainty_ci_reversed": (
        lambda d: _set(d, ["uncertainty", "share.alpha", "ci95_low"], 0.99),
        "uncertainty.share.alpha.ci95_low: must be <= ci95_high (0.97), got 0.99", "accepts"),
    "uncertainty_null_identified": (
        lambda d: _set(d, ["uncertainty", "share.beta", "std"], None),
        "uncertainty.share.beta.std: null is only allowed where identified is false", "accepts"),
    "negative_latency": (lambda d: _set(d, ["transition", "head_latency_s"], -0.01),
                         "transition.head_latency_s: must be in [0, 3600], got -0.01", "rejects"),
    "duration_zero": (lambda d: _set(d, ["attention", "states", "listening", "L_s"], 0),
                      "attention.states.listening.L_s: must be in (0, 3600], got 0", "rejects"),
    "created_not_utc": (lambda d: _set(d, ["provenance", "created_utc"], "2026-01-15T18:30:00+09:00"),
                        "provenance.created_utc: must look like an ISO 8601 UTC time", "rejects"),
    "top_level_array": ("ARRAY", "must be a JSON object", "rejects"),
    "syntax_error": ("COMMA", "invalid JSON at line", "unparseable"),
    "not_utf8": ("LATIN1", "not UTF-8 text", "unparseable"),
}


def main(out=HERE, docs=DOCS):
    """Write the examples under ``out`` and refresh the generated parts of ``docs``."""
    out = Path(out)
    (out / "malformed").mkdir(parents=True, exist_ok=True)
    params, uncertainty, provenance = fitted()
    save_params(out / "paper.json", paper_params(),
                provenance=make_provenance(created_utc=CREATED,
                                           notes="the paper's values (Hoshino & Mori)"),
                overwrite=True)
    save_params(out / "fitted_subject.json", params, uncertainty=uncertainty,
                provenance=provenance, overwrite=True)
    good = params_to_dict(params, uncertainty=uncertainty, provenance=provenance)
    manifest = {}
    for name, (edit, prefix, verdict) in MALFORMED.items():
        doc = copy.deepcopy(good)
        if callable(edit):
            edit(doc)
            data = dumps_params(doc).encode()
        elif edit == "NaN":
            data = dumps_params(doc).replace('"idle": {"R": 0.5', '"idle": {"R": NaN').encode()
        elif edit == "DUP":
            data = dumps_params(doc).replace('"alpha": 0.93,', '"alpha": 0.93,\n    "alpha": 0.93,').encode()
        elif edit == "ARRAY":
            data = (json.dumps([doc["share"]], indent=2) + "\n").encode()
        elif edit == "COMMA":
            data = dumps_params(doc).replace('"beta": 0.97', '"beta": 0.97,').encode()
        elif edit == "LATIN1":
            data = dumps_params(doc).replace("not a real fit", "pas un vrai ajustement, \u00e9t\u00e9").encode("latin-1")
        else:
            raise ValueError(edit)
        assert data != dumps_params(good).encode(), name
        (out / "malformed" / f"{name}.json").write_bytes(data)
        manifest[f"{name}.json"] = {"prefix": prefix, "schema": verdict}
    (out / "malformed_expected.json").write_text(json.dumps(manifest, indent=2) + "\n")
    if docs is not None:
        text = Path(docs).read_text(encoding="utf-8")
        atomic_write_text(docs, docs_text(text, (out / "paper.json").read_text(encoding="utf-8")))


def docs_text(text: str, example: str) -> str:
    """``text`` with the field table and the example file between their markers regenerated."""
    text = _between(text, "fields", fields_markdown())
    return _between(text, "example", "```json\n" + example + "```\n")


def _between(text, name, body):
    begin, end = f"<!-- {name}:begin (generated) -->\n", f"<!-- {name}:end -->"
    head, sep, rest = text.partition(begin)
    _, sep2, tail = rest.partition(end)
    if not (sep and sep2):
        raise ValueError(f"docs: markers for {name!r} not found")
    return head + begin + body + end + tail


if __name__ == "__main__":
    main()
