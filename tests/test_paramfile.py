"""Parameter files: round trip, atomic writes, every refusal, fuzzing, JSON Schema, CLI."""

from __future__ import annotations

import copy
import dataclasses
import hashlib
import importlib.util
import json
import os
import subprocess
import sys
from pathlib import Path

import jsonschema
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from gazeshare.model import (
    InputError,
    ParamFile,
    load_params,
    make_provenance,
    paper_params,
    params_from_dict,
    params_json_schema,
    params_to_dict,
    save_params,
)
from gazeshare.model import _paramfile as pfm
from gazeshare.model._schema import SCHEMA_PATH, schema_text, shipped_params_json_schema

DATA = Path(__file__).parent / "data" / "params"
REPO = Path(__file__).resolve().parents[1]
DOCS = REPO / "docs" / "parameter-file.md"


def _load_generator():
    spec = importlib.util.spec_from_file_location("make_examples", DATA / "make_examples.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


GEN = _load_generator()
VALIDATOR = jsonschema.Draft202012Validator(params_json_schema())


@pytest.fixture(scope="module")
def fitted_doc():
    params, uncertainty, provenance = GEN.fitted()
    return params_to_dict(params, uncertainty=uncertainty, provenance=provenance)


def _write(path: Path, doc_or_text) -> Path:
    if isinstance(doc_or_text, bytes):
        path.write_bytes(doc_or_text)
    elif isinstance(doc_or_text, str):
        path.write_text(doc_or_text, encoding="utf-8")
    else:
        path.write_text(json.dumps(doc_or_text, indent=1), encoding="utf-8")
    return path


# ---------------------------------------------------------------------------
# Round trip and writing.


def test_round_trip_paper(tmp_path):
    path = save_params(tmp_path / "p.json", paper_params())
    pf = load_params(path)
    assert isinstance(pf, ParamFile)
    assert pf.params == paper_params()
    assert pf.uncertainty == {}
    assert pf.provenance["tool_version"]
    assert pf.path == path


def test_round_trip_fitted_with_uncertainty(tmp_path):
    params, uncertainty, provenance = GEN.fitted()
    path = save_params(tmp_path / "sub" / "fit.json", params, uncertainty=uncertainty,
                       provenance=provenance)
    pf = load_params(path)
    assert pf.params == params
    assert pf.uncertainty == json.loads(json.dumps(uncertainty))
    assert pf.provenance == provenance
    assert pf.identified("share.yaw_breakpoints_deg") == (True, True, True, False)
    assert pf.identified("share.beta") is True
    assert pf.ci95("share.alpha") == (0.89, 0.97)
    assert pf.ci95("transition.t0_s") is None
    # Writing what was read gives the same bytes.
    again = save_params(tmp_path / "again.json", pf.params, uncertainty=pf.uncertainty,
                        provenance=pf.provenance)
    assert again.read_bytes() == path.read_bytes()


def test_numpy_values_and_nan_uncertainty_are_written_plainly(tmp_path):
    p = paper_params()
    share = dataclasses.replace(p.share, yaw_breakpoints_deg=np.array([14.0, 29.0, 51.0, 130.0]),
                                alpha=np.float32(0.5))
    unc = {"share.yaw_breakpoints_deg": {"std": np.array([1.0, 1.0, 2.0, np.nan]),
                                         "ci95_low": np.array([12.0, 27.0, 47.0, np.nan]),
                                         "ci95_high": np.array([16.0, 31.0, 55.0, np.nan]),
                                         "identified": np.array([True, True, True, False])}}
    path = save_params(tmp_path / "np.json", p.replace(share=share), uncertainty=unc)
    pf = load_params(path)
    assert pf.params.share.yaw_breakpoints_deg == (14.0, 29.0, 51.0, 130.0)
    assert pf.params.share.alpha == 0.5
    assert pf.uncertainty["share.yaw_breakpoints_deg"]["std"] == [1.0, 1.0, 2.0, None]


def test_batched_params_are_refused():
    p = paper_params()
    batched = p.replace(share=dataclasses.replace(p.share, alpha=np.array([0.9, 0.8])))
    with pytest.raises(ValueError, match="share.alpha: expected shape"):
        params_to_dict(batched)


def test_invalid_params_are_not_written(tmp_path):
    p = paper_params()
    bad = p.replace(share=dataclasses.replace(p.share, alpha=1.5))
    with pytest.raises(InputError, match=r"bad\.json: share\.alpha: must be in \[0, 1\]"):
        save_params(tmp_path / "bad.json", bad)
    with pytest.raises(InputError, match=r"uncertainty\.share\.alpha\.std: must be >= 0"):
        save_params(tmp_path / "bad.json", p,
                    uncertainty={"share.alpha": {"std": -1, "ci95_low": 0, "ci95_high": 1}})
    assert list(tmp_path.iterdir()) == []


def test_refuses_to_overwrite_a_different_file(tmp_path):
    path = tmp_path / "p.json"
    prov = make_provenance(created_utc="2026-01-01T00:00:00Z")
    save_params(path, paper_params(), provenance=prov)
    before = path.read_bytes()
    save_params(path, paper_params(), provenance=prov)  # identical: fine
    other = paper_params().replace(share=dataclasses.replace(paper_params().share, beta=0.5))
    with pytest.raises(InputError) as info:
        save_params(path, other, provenance=prov)
    assert str(info.value).startswith(f"{path}: exists and differs")
    assert path.read_bytes() == before
    save_params(path, other, provenance=prov, overwrite=True)
    assert load_params(path).params.share.beta == 0.5
    assert sorted(p.name for p in tmp_path.iterdir()) == ["p.json"]


def test_refuses_a_directory_as_target(tmp_path):
    with pytest.raises(InputError, match="is a directory"):
        save_params(tmp_path, paper_params())


@pytest.mark.parametrize("overwrite", [False, True], ids=["new-file", "overwrite"])
def test_failed_write_leaves_nothing_behind(tmp_path, monkeypatch, overwrite):
    path = tmp_path / "p.json"
    old = b'{"old": true}\n'
    if overwrite:
        path.write_bytes(old)

    def broken_fsync(fd):
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(os, "fsync", broken_fsync)
    with pytest.raises(OSError, match="No space"):
        save_params(path, paper_params(), overwrite=overwrite)
    monkeypatch.undo()
    names = sorted(p.name for p in tmp_path.iterdir())
    assert names == (["p.json"] if overwrite else [])
    if overwrite:
        assert path.read_bytes() == old


def test_make_provenance_hashes_inputs(tmp_path):
    data = os.urandom(3 * (1 << 20) + 17)  # several chunks
    f = tmp_path / "cohort.csv"
    f.write_bytes(data)
    prov = make_provenance([f], counts={"subjects": 3, "trials": 12, "samples": 1200},
                           residual_rms_deg=np.float64(1.25),
                           solver={"name": "lm", "options": {"rtol": 1e-8}, "iterations": 7,
                                   "converged": True}, notes="n")
    assert prov["inputs"] == [{"path": str(f), "sha256": hashlib.sha256(data).hexdigest(),
                               "bytes": len(data)}]
    assert prov["created_utc"].endswith("Z") and pfm._UTC_RE.fullmatch(prov["created_utc"])
    assert prov["residual_rms_deg"] == 1.25
    path = save_params(tmp_path / "p.json", paper_params(), provenance=prov)
    assert load_params(path).provenance == prov
    with pytest.raises(InputError, match="missing.csv: cannot read input file"):
        make_provenance([tmp_path / "missing.csv"])
    # a record hashed once stands for its file: the same provenance, no second read
    rec = pfm.file_record(f)
    f.write_bytes(b"changed after hashing")
    assert make_provenance([rec])["inputs"] == prov["inputs"]


def test_missing_provenance_basics_are_filled_in(tmp_path):
    path = save_params(tmp_path / "p.json", paper_params(), provenance={"notes": "hand-made"})
    prov = load_params(path).provenance
    assert prov["notes"] == "hand-made" and prov["tool_version"] and prov["created_utc"]


def test_load_never_imports_jax():
    code = ("import sys; from gazeshare.model import load_params, params_json_schema; "
            "import gazeshare.cli._validate; "
            f"load_params({str(DATA / 'fitted_subject.json')!r}); params_json_schema(); "
            "assert 'jax' not in sys.modules, 'jax imported'")
    subprocess.run([sys.executable, "-c", code], check=True)


# ---------------------------------------------------------------------------
# Every refusal, with the field it names.

MARK = "\u0000raw\u0000"


def _at(doc, path):
    obj = doc
    for part in path[:-1]:
        obj = obj[part]
    return obj, path[-1]


def set_(path, value):
    def edit(doc):
        obj, key = _at(doc, path)
        obj[key] = value
        return doc
    return edit


def del_(path):
    def edit(doc):
        obj, key = _at(doc, path)
        del obj[key]
        return doc
    return edit


def raw(path, token):
    """Put a literal JSON token (NaN, 1e999, ...) at ``path``."""
    def edit(doc):
        set_(path, MARK)(doc)
        return json.dumps(doc, indent=1).replace(json.dumps(MARK), token)
    return edit


def text(replace_from, replace_to):
    def edit(doc):
        out = json.dumps(doc, indent=1)
        assert replace_from in out, replace_from
        return out.replace(replace_from, replace_to, 1)
    return edit


def literal(data):
    return lambda doc: data


UNC = "uncertainty"
YAW_U = (UNC, "share.yaw_breakpoints_deg")
CASES = [
    # file level
    pytest.param(literal('{"format": "gazeshare.params",}'), "invalid JSON at line 1 column 31",
                 id="json-syntax"),
    pytest.param(literal(""), "invalid JSON at line 1 column 1", id="empty-file"),
    pytest.param(literal(b'{"format": "gazeshare\xff"}'), "not UTF-8 text (byte 0xff at offset 21",
                 id="not-utf8"),
    pytest.param(literal(b" " * (pfm.MAX_FILE_BYTES + 1)), "file is too large", id="too-large"),
    pytest.param(literal("[" * 100_000), "invalid JSON: nested too deeply", id="deep-nesting"),
    pytest.param(literal("1" * 5000), "must be a JSON object (a gazeshare parameter file), got an integer too large", id="huge-integer"),
    pytest.param(literal("[]"), "must be a JSON object", id="top-list"),
    pytest.param(literal("null"), "must be a JSON object (a gazeshare parameter file), got null",
                 id="top-null"),
    pytest.param(literal('"gazeshare.params"'), "must be a JSON object", id="top-string"),
    # format and version
    pytest.param(del_(("format",)), "format: missing; not a gazeshare parameter file",
                 id="format-missing"),
    pytest.param(set_(("format",), "gazeshare.param"), 'format: must be "gazeshare.params", got a '
                 'string ("gazeshare.param")', id="format-wrong"),
    pytest.param(del_(("schema_version",)), "schema_version: missing", id="version-missing"),
    pytest.param(set_(("schema_version",), "1"), "schema_version: must be an integer, got a string",
                 id="version-string"),
    pytest.param(set_(("schema_version",), 1.0), "schema_version: must be an integer, got 1.0",
                 id="version-float"),
    pytest.param(set_(("schema_version",), True), "schema_version: must be an integer, got true",
                 id="version-bool"),
    pytest.param(set_(("schema_version",), 7), "schema_version: 7 was written by a newer gazeshare",
                 id="version-newer"),
    pytest.param(set_(("schema_version",), 0), "schema_version: must be >= 1, got 0",
                 id="version-zero"),
    # missing keys
    pytest.param(del_(("share",)), "share: missing (required)", id="missing-share"),
    pytest.param(del_(("transition",)), "transition: missing (required)", id="missing-transition"),
    pytest.param(del_(("attention",)), "attention: missing (required)", id="missing-attention"),
    pytest.param(del_(("uncertainty",)), "uncertainty: missing (required)", id="missing-uncertainty"),
    pytest.param(del_(("provenance",)), "provenance: missing (required)", id="missing-provenance"),
    pytest.param(del_(("share", "alpha")), "share.alpha: missing (required)", id="missing-alpha"),
    pytest.param(del_(("transition", "t0_s")), "transition.t0_s: missing (required)",
                 id="missing-t0"),
    pytest.param(del_(("attention", "states", "listening")),
                 "attention.states.listening: missing (required)", id="missing-state"),
    pytest.param(del_(("attention", "speech_onset", "L_s")),
                 "attention.speech_onset.L_s: missing (required)", id="missing-onset-L"),
    pytest.param(del_(("provenance", "created_utc")), "provenance.created_utc: missing (required)",
                 id="missing-created"),
    pytest.param(del_((*YAW_U, "ci95_high")),
                 "uncertainty.share.yaw_breakpoints_deg.ci95_high: missing (required)",
                 id="missing-ci-high"),
    # unknown keys at every level
    pytest.param(set_(("comment",), "hi"), "comment: unknown key", id="unknown-top"),
    pytest.param(set_(("share", "gamma"), 0.5), "share.gamma: unknown key (the fields are "
                 "listed in docs/parameter-file.md)", id="unknown-share"),
    pytest.param(set_(("share", "model"), "stahl"), 'share.model: must be one of paper, '
                 'eye_range, got "stahl"', id="unknown-share-model"),
    pytest.param(set_(("transition", "xyz"), 0.5), "transition.xyz: unknown key (the fields are "
                 "listed in docs/parameter-file.md)", id="unknown-transition"),
    pytest.param(set_(("transition", "head_latency"), 0.05),
                 "transition.head_latency: unknown key (did you mean transition.head_latency_s?)",
                 id="unknown-transition-typo"),
    pytest.param(set_(("attention", "states", "sleeping"), {"R": 0.1, "L_s": 1.0}),
                 "attention.states.sleeping: unknown key", id="unknown-state"),
    pytest.param(set_(("attention", "states", "idle", "Rate"), 0.5),
                 "attention.states.idle.Rate: unknown key; expected R, L_s",
                 id="unknown-in-state"),
    pytest.param(set_((*YAW_U, "variance"), [1, 1, 1, 1]),
                 "uncertainty.share.yaw_breakpoints_deg.variance: unknown key",
                 id="unknown-in-uncertainty-entry"),
    pytest.param(set_(("provenance", "author"), "me"), "provenance.author: unknown key",
                 id="unknown-provenance"),
    pytest.param(set_(("provenance", "solver", "tol"), 1e-6), "provenance.solver.tol: unknown key",
                 id="unknown-solver"),
    pytest.param(set_(("provenance", "counts", "people"), 3), "provenance.counts.people: unknown key",
                 id="unknown-counts"),
    pytest.param(set_(("share", "a\nb"), 1), 'share."a\\nb": unknown key', id="unknown-odd-name"),
    # wrong types
    pytest.param(set_(("share",), [1, 2]), "share: must be an object, got a list of 2",
                 id="share-list"),
    pytest.param(set_(("share", "alpha"), "0.9"), 'share.alpha: must be a number, got a string ("0.9")',
                 id="alpha-string"),
    pytest.param(set_(("share", "beta"), True), "share.beta: must be a number, got true (a boolean)",
                 id="beta-bool"),
    pytest.param(set_(("share", "alpha"), None), "share.alpha: must be a number, got null",
                 id="alpha-null"),
    pytest.param(set_(("share", "yaw_breakpoints_deg"), 15),
                 "share.yaw_breakpoints_deg: must be a list of 4 numbers, got 15", id="bp-scalar"),
    pytest.param(set_(("share", "yaw_breakpoints_deg"), [15, 30, 50]),
                 "share.yaw_breakpoints_deg: must have 4 elements, got 3", id="bp-short"),
    pytest.param(set_(("share", "yaw_breakpoints_deg", 1), "30"),
                 "share.yaw_breakpoints_deg[1]: must be a number", id="bp-element-string"),
    pytest.param(set_(("attention", "states", "idle"), 0.5),
                 "attention.states.idle: must be an object, got 0.5", id="state-number"),
    pytest.param(set_(("uncertainty",), []), "uncertainty: must be an object", id="uncertainty-list"),
    # NaN / Infinity / overflow
    pytest.param(raw(("share", "alpha"), "NaN"), "share.alpha: must be a finite number, got NaN",
                 id="alpha-nan"),
    pytest.param(raw(("attention", "motion", "L_s"), "Infinity"),
                 "attention.motion.L_s: must be a finite number, got Infinity", id="L-infinity"),
    pytest.param(raw(("transition", "t0_s"), "-Infinity"),
                 "transition.t0_s: must be a finite number, got -Infinity", id="t0-minus-infinity"),
    pytest.param(raw(("share", "yaw_breakpoints_deg", 3), "1e999"),
                 "share.yaw_breakpoints_deg[3]: must be a finite number, got 1e999", id="bp-overflow"),
    pytest.param(raw(("transition", "t0_s"), "1" * 400),
                 "transition.t0_s: must be a finite number, got an integer too large",
                 id="int-overflow"),
    pytest.param(raw((*YAW_U, "std", 0), "NaN"),
                 "uncertainty.share.yaw_breakpoints_deg.std[0]: must be a finite number, got NaN",
                 id="std-nan"),
    pytest.param(raw(("provenance", "solver", "options", "rtol"), "NaN"),
                 "provenance.solver.options.rtol: must be finite, got NaN", id="options-nan"),
    pytest.param(raw(("provenance", "extra", "deep"), "[[[[NaN]]]]"),
                 "provenance.extra.deep[0][0][0][0]: must be finite, got NaN", id="extra-nan"),
    pytest.param(set_(("provenance", "extra", "deep"), json.loads("[" * 40 + "]" * 40)),
                 "provenance.extra.deep", id="extra-too-deep"),
    # ranges
    pytest.param(set_(("share", "yaw_breakpoints_deg"), [0, 30, 50, 130]),
                 "share.yaw_breakpoints_deg[0]: must be in (0, 180], got 0", id="bp-zero"),
    pytest.param(set_(("share", "yaw_breakpoints_deg"), [15, 30, 50, 181.0]),
                 "share.yaw_breakpoints_deg[3]: must be in (0, 180], got 181.0", id="bp-over-180"),
    pytest.param(set_(("share", "yaw_breakpoints_deg"), [15.0, 30.0, 25.0, 130.0]),
                 "share.yaw_breakpoints_deg[2]: must be greater than share.yaw_breakpoints_deg[1] "
                 "(30.0), got 25.0", id="bp-decreasing"),
    pytest.param(set_(("share", "yaw_breakpoints_deg"), [15.0, 30.0, 30.0, 130.0]),
                 "share.yaw_breakpoints_deg[2]: must be greater than", id="bp-equal"),
    pytest.param(set_(("share", "pitch_breakpoints_deg"), [10.0, 95.0]),
                 "share.pitch_breakpoints_deg[1]: must be in (0, 90], got 95.0", id="pitch-over-90"),
    pytest.param(set_(("share", "pitch_breakpoints_deg"), [20.0, 10.0]),
                 "share.pitch_breakpoints_deg[1]: must be greater than", id="pitch-decreasing"),
    pytest.param(set_(("share", "alpha"), -0.1), "share.alpha: must be in [0, 1], got -0.1",
                 id="alpha-negative"),
    pytest.param(set_(("share", "beta"), 1.01), "share.beta: must be in [0, 1], got 1.01",
                 id="beta-over-1"),
    pytest.param(set_(("attention", "states", "speaking", "R"), 1.2),
                 "attention.states.speaking.R: must be in [0, 1], got 1.2", id="R-over-1"),
    pytest.param(set_(("attention", "motion", "R"), -0.5),
                 "attention.motion.R: must be in [0, 1], got -0.5", id="R-negative"),
    pytest.param(set_(("attention", "states", "idle", "L_s"), 0),
                 "attention.states.idle.L_s: must be in (0, 3600], got 0", id="L-zero"),
    pytest.param(set_(("attention", "states", "idle", "L_s"), -1.0),
                 "attention.states.idle.L_s: must be in (0, 3600], got -1.0", id="L-negative"),
    pytest.param(set_(("attention", "mutual_gaze_aversion_after_s"), -1.0),
                 "attention.mutual_gaze_aversion_after_s: must be in [0, 3600], got -1.0",
                 id="aversion-negative"),
    pytest.param(set_(("transition", "head_latency_s"), -0.01),
                 "transition.head_latency_s: must be in [0, 3600], got -0.01", id="latency-negative"),
    pytest.param(set_(("transition", "eye_peak_velocity_deg_s"), 0),
                 "transition.eye_peak_velocity_deg_s: must be in (0, 5000], got 0",
                 id="velocity-zero"),
    # a velocity no gaze shift has: the runtime's shift would last no time at all
    pytest.param(set_(("transition", "eye_peak_velocity_deg_s"), 1e300),
                 "transition.eye_peak_velocity_deg_s: must be in (0, 5000], got 1e+300",
                 id="velocity-absurd"),
    pytest.param(set_(("transition", "eye_max_deg"), 0.0),
                 "transition.eye_max_deg: must be in (0, 90], got 0.0", id="eye-max-zero"),
    pytest.param(set_(("transition", "eye_max_deg"), 91),
                 "transition.eye_max_deg: must be in (0, 90], got 91", id="eye-max-over-90"),
    pytest.param(set_(("transition", "t0_speech_ref_dbfs"), 3.0),
                 "transition.t0_speech_ref_dbfs: must be in [-200, 0], got 3.0", id="dbfs-positive"),
    # uncertainty
    pytest.param(set_((UNC, "share.gamma"), {"std": 0.1, "ci95_low": 0, "ci95_high": 1}),
                 "uncertainty.share.gamma: not a numeric parameter field", id="unc-unknown-field"),
    pytest.param(set_((UNC, "share"), {"std": 0.1, "ci95_low": 0, "ci95_high": 1}),
                 "uncertainty.share: not a numeric parameter field", id="unc-section"),
    pytest.param(set_((*YAW_U, "std"), 1.0),
                 "uncertainty.share.yaw_breakpoints_deg.std: must be a list of 4 numbers",
                 id="unc-scalar-for-list"),
    pytest.param(set_((*YAW_U, "ci95_low"), [1, 2]),
                 "uncertainty.share.yaw_breakpoints_deg.ci95_low: must have 4 elements",
                 id="unc-short"),
    pytest.param(set_((UNC, "share.alpha", "std"), [0.1]),
                 "uncertainty.share.alpha.std: must be a number, got a list of 1",
                 id="unc-list-for-scalar"),
    pytest.param(set_((UNC, "share.alpha", "std"), -0.1),
                 "uncertainty.share.alpha.std: must be >= 0, got -0.1", id="unc-std-negative"),
    pytest.param(set_((UNC, "share.alpha", "ci95_low"), 0.99),
                 "uncertainty.share.alpha.ci95_low: must be <= ci95_high (0.97), got 0.99",
                 id="unc-ci-reversed"),
    pytest.param(set_((*YAW_U, "std", 0), None),
                 "uncertainty.share.yaw_breakpoints_deg.std[0]: null is only allowed where "
                 "identified is false", id="unc-null-identified"),
    pytest.param(set_((*YAW_U, "identified"), [True, True]),
                 "uncertainty.share.yaw_breakpoints_deg.identified: must have 4 elements",
                 id="unc-identified-short"),
    pytest.param(set_((*YAW_U, "identified"), "no"),
                 "uncertainty.share.yaw_breakpoints_deg.identified: must be true/false or a list",
                 id="unc-identified-string"),
    pytest.param(set_((*YAW_U, "identified", 3), 0),
                 "uncertainty.share.yaw_breakpoints_deg.identified[3]: must be true or false",
                 id="unc-identified-int"),
    pytest.param(set_((UNC, "share.alpha", "identified"), [True]),
                 "uncertainty.share.alpha.identified: must be true or false", id="unc-identified-list"),
    pytest.param(set_((UNC, "share.alpha"), [0.1, 0.8, 1.0]),
                 "uncertainty.share.alpha: must be an object", id="unc-entry-list"),
    # provenance
    pytest.param(set_(("provenance", "created_utc"), "2026-01-15 09:30"),
                 "provenance.created_utc: must look like an ISO 8601 UTC time", id="created-format"),
    pytest.param(set_(("provenance", "created_utc"), "2026-01-15T09:30:00+09:00"),
                 "provenance.created_utc: must look like an ISO 8601 UTC time", id="created-not-utc"),
    pytest.param(set_(("provenance", "created_utc"), "2026-02-30T09:30:00Z"),
                 "provenance.created_utc: not a valid date and time", id="created-no-such-day"),
    pytest.param(set_(("provenance", "created_utc"), "2026-01-15T09:30:00Z\n"),
                 "provenance.created_utc: must look like", id="created-trailing-newline"),
    pytest.param(set_(("provenance", "tool_version"), 1), "provenance.tool_version: must be a string",
                 id="version-number"),
    pytest.param(set_(("provenance", "inputs", 0, "sha256"), "ABC"),
                 "provenance.inputs[0].sha256: must look like 64 lowercase hex digits",
                 id="sha-bad"),
    pytest.param(set_(("provenance", "inputs"), {"path": "x"}),
                 "provenance.inputs: must be a list of objects", id="inputs-object"),
    pytest.param(del_(("provenance", "inputs", 0, "path")),
                 "provenance.inputs[0].path: missing (required)", id="inputs-path-missing"),
    pytest.param(set_(("provenance", "counts", "trials"), -1),
                 "provenance.counts.trials: must be >= 0, got -1", id="counts-negative"),
    pytest.param(set_(("provenance", "counts", "subjects"), True),
                 "provenance.counts.subjects: must be an integer, got true", id="counts-bool"),
    pytest.param(set_(("provenance", "counts", "samples"), 10.0),
                 "provenance.counts.samples: must be an integer, got 10.0", id="counts-float"),
    pytest.param(set_(("provenance", "residual_rms_deg"), -0.5),
                 "provenance.residual_rms_deg: must be >= 0, got -0.5", id="rms-negative"),
    pytest.param(set_(("provenance", "solver", "iterations"), 2.5),
                 "provenance.solver.iterations: must be an integer", id="iterations-float"),
    pytest.param(set_(("provenance", "solver", "converged"), "yes"),
                 "provenance.solver.converged: must be true or false", id="converged-string"),
    pytest.param(del_(("provenance", "solver", "name")), "provenance.solver.name: missing",
                 id="solver-name-missing"),
    pytest.param(set_(("provenance", "solver", "options"), [1]),
                 "provenance.solver.options: must be an object", id="options-list"),
    pytest.param(set_(("provenance", "notes"), ["a"]), "provenance.notes: must be a string",
                 id="notes-list"),
    # duplicate keys
    pytest.param(text('"alpha": 0.93,', '"alpha": 0.93, "alpha": 0.5,'),
                 "share.alpha: duplicate key", id="duplicate-alpha"),
    pytest.param(text('"format": "gazeshare.params",',
                      '"format": "gazeshare.params", "format": "gazeshare.params",'),
                 "format: duplicate key", id="duplicate-top"),
    pytest.param(text('"rtol": 1e-08,', '"rtol": 1e-08, "rtol": 1e-07,'),
                 "provenance.solver.options.rtol: duplicate key", id="duplicate-in-options"),
]
if {"t0_min_s", "t0_max_s"} <= {f.name for f in dataclasses.fields(paper_params().transition)}:
    CASES.append(pytest.param(set_(("transition", "t0_min_s"), 2.0),
                              "transition.t0_min_s: must be <= transition.t0_max_s", id="min-over-max"))


@pytest.mark.parametrize(("edit", "expected"), CASES)
def test_malformed_refused_naming_the_field(tmp_path, fitted_doc, edit, expected):
    path = _write(tmp_path / "p.json", edit(copy.deepcopy(fitted_doc)))
    with pytest.raises(InputError) as info:
        load_params(path)
    message = str(info.value)
    assert message.startswith(f"{path}: {expected}"), message
    assert "\n" not in message


def test_valid_fixture_loads(tmp_path, fitted_doc):
    # The table above is only meaningful if the unedited document loads.
    assert load_params(_write(tmp_path / "p.json", fitted_doc)).params == GEN.fitted()[0]


def test_loading_errors_for_missing_files(tmp_path):
    with pytest.raises(InputError, match=r"nope\.json: cannot read"):
        load_params(tmp_path / "nope.json")
    with pytest.raises(InputError, match="cannot read"):
        load_params(tmp_path)


def test_params_from_dict_names_its_source(fitted_doc):
    doc = copy.deepcopy(fitted_doc)
    doc["share"]["alpha"] = 2
    with pytest.raises(InputError, match=r"^calibration result: share\.alpha: must be in"):
        params_from_dict(doc, source="calibration result")
    assert params_from_dict(fitted_doc).path is None


def test_bom_is_tolerated(tmp_path, fitted_doc):
    path = tmp_path / "bom.json"
    path.write_bytes(b"\xef\xbb\xbf" + json.dumps(fitted_doc).encode())
    assert load_params(path).params == GEN.fitted()[0]


# ---------------------------------------------------------------------------
# Shipped examples, schema and docs.


def test_examples_and_docs_are_up_to_date(tmp_path):
    docs_copy = tmp_path / "doc.md"
    docs_copy.write_text(DOCS.read_text(encoding="utf-8"), encoding="utf-8")
    GEN.main(tmp_path, docs_copy)
    stale = [p.relative_to(tmp_path).as_posix() for p in sorted(tmp_path.rglob("*.json"))
             if p.read_bytes() != (DATA / p.relative_to(tmp_path)).read_bytes()]
    assert not stale, f"stale examples {stale}: run python tests/data/params/make_examples.py"
    assert docs_copy.read_text() == DOCS.read_text(), \
        "docs/parameter-file.md generated parts are stale: run tests/data/params/make_examples.py"


def test_shipped_schema_equals_generated():
    assert SCHEMA_PATH.read_text(encoding="utf-8") == schema_text(), \
        "model/params.schema.json is stale: run python -m gazeshare.model._schema"
    assert shipped_params_json_schema() == params_json_schema()
    jsonschema.Draft202012Validator.check_schema(params_json_schema())


def test_good_examples_load_and_match_the_schema():
    for name in ("paper.json", "fitted_subject.json"):
        pf = load_params(DATA / name)
        VALIDATOR.validate(json.loads((DATA / name).read_text(encoding="utf-8")))
        assert isinstance(pf.params, type(paper_params()))
    assert load_params(DATA / "paper.json").params == paper_params()


MANIFEST = json.loads((DATA / "malformed_expected.json").read_text(encoding="utf-8"))


@pytest.mark.parametrize("name", sorted(MANIFEST))
def test_malformed_examples_refused_and_schema_agrees(name):
    expected = MANIFEST[name]
    path = DATA / "malformed" / name
    with pytest.raises(InputError) as info:
        load_params(path)
    assert str(info.value).startswith(f"{path}: {expected['prefix']}"), str(info.value)
    if expected["schema"] == "unparseable":
        with pytest.raises(ValueError):
            json.loads(path.read_bytes().decode("utf-8"))
        return
    doc = json.loads(path.read_text(encoding="utf-8"))
    errors = list(VALIDATOR.iter_errors(doc))
    # "accepts": a rule JSON Schema cannot express (the loader's alone, documented).
    assert bool(errors) == (expected["schema"] == "rejects"), [e.message for e in errors]


def test_docs_example_loads(tmp_path):
    body = DOCS.read_text(encoding="utf-8").split("<!-- example:begin (generated) -->\n```json\n")[1]
    example = body.split("```")[0]
    assert load_params(_write(tmp_path / "doc.json", example)).params == paper_params()


# ---------------------------------------------------------------------------
# Property tests: the loader never crashes, and agrees with the schema.

json_scalars = (st.none() | st.booleans() | st.integers(-(10**20), 10**20)
                | st.floats(allow_nan=True, allow_infinity=True) | st.text(max_size=8))
json_values = st.recursive(json_scalars,
                           lambda c: st.lists(c, max_size=4)
                           | st.dictionaries(st.text(max_size=6), c, max_size=4),
                           max_leaves=12)
FUZZ = settings(max_examples=200, deadline=None,
                suppress_health_check=[HealthCheck.function_scoped_fixture,
                                       HealthCheck.too_slow])


def _load_or_refuse(path: Path):
    try:
        return load_params(path)
    except InputError as exc:
        message = str(exc)
        assert message.startswith(f"{path}: ") or message.startswith(f"{path}:"), message
        assert "\n" not in message
        return None


@FUZZ
@given(value=json_values)
def test_random_json_never_crashes(tmp_path, value):
    path = tmp_path / "random.json"
    path.write_text(json.dumps(value), encoding="utf-8")
    assert _load_or_refuse(path) is None  # random values are never a valid file


@FUZZ
@given(data=st.binary(max_size=64))
def test_random_bytes_never_crash(tmp_path, data):
    path = tmp_path / "random.bin"
    path.write_bytes(data)
    assert _load_or_refuse(path) is None


@FUZZ
@given(sections=st.dictionaries(st.sampled_from(pfm.TOP_LEVEL_KEYS[2:]), json_values))
def test_random_sections_never_crash(tmp_path, sections):
    path = tmp_path / "sections.json"
    doc = {"format": "gazeshare.params", "schema_version": 1, **sections}
    path.write_text(json.dumps(doc), encoding="utf-8")
    assert _load_or_refuse(path) is None


def _paths(value, prefix=()):
    """Every (path, is_dict_member) location inside a JSON value."""
    if isinstance(value, dict):
        for key, child in value.items():
            yield prefix + (key,)
            yield from _paths(child, prefix + (key,))
    elif isinstance(value, list):
        for i, child in enumerate(value):
            yield prefix + (i,)
            yield from _paths(child, prefix + (i,))


def _fitted_for_fuzz():
    params, uncertainty, provenance = GEN.fitted()
    return params_to_dict(params, uncertainty=uncertainty, provenance=provenance)


FITTED = _fitted_for_fuzz()
FITTED_PATHS = [()] + list(_paths(FITTED))
REQUIRED_LEAF_PARENTS = set(pfm.TOP_LEVEL_KEYS[2:5])


def _dotted(path):
    out = ""
    for part in path:
        out += f"[{part}]" if isinstance(part, int) else (f".{part}" if out else part)
    return out


@FUZZ
@given(target=st.sampled_from(FITTED_PATHS),
       op=st.sampled_from(["delete", "replace", "add"]),
       value=json_values, key=st.text(min_size=1, max_size=6))
def test_mutated_files_load_or_refuse_and_schema_agrees(tmp_path, target, op, value, key):
    doc = copy.deepcopy(FITTED)
    if op == "delete" and target:
        obj, last = _at(doc, target)
        del obj[last]
    elif op == "replace" and target:
        obj, last = _at(doc, target)
        obj[last] = value
    else:
        obj = doc
        for part in target:
            obj = obj[part]
        if not isinstance(obj, (dict, list)):
            obj, last = _at(doc, target) if target else (None, None)
            if obj is None:
                return
            obj[last] = {key: value}
        elif isinstance(obj, dict):
            obj[key] = value
        else:
            obj.append(value)
    path = tmp_path / "mutated.json"
    path.write_text(json.dumps(doc), encoding="utf-8")
    loaded = _load_or_refuse(path)
    # non-finite numbers (NaN, Infinity) are JSON constants, not the text "NaN" (a key or a
    # string may spell it: hypothesis found key="NaN")
    constants = []
    parsed = json.loads(path.read_text(encoding="utf-8"),
                        parse_constant=lambda c: constants.append(c) or float(c))
    has_nonfinite = bool(constants)
    schema_ok = VALIDATOR.is_valid(parsed) and not has_nonfinite
    if loaded is not None:
        assert schema_ok, "the loader accepted a file the schema rejects"
    if (op == "delete" and target and target[0] in REQUIRED_LEAF_PARENTS
            and isinstance(target[-1], str)):
        # A required parameter field was removed: the refusal names it.
        assert loaded is None
        with pytest.raises(InputError, match=f": {_dotted(target)}: missing"):
            load_params(path)


def _leaf_value(leaf, draw):
    rule = leaf.rule
    lo = rule.low if rule.low is not None else -1e3
    hi = rule.high if rule.high is not None else 1e3
    floats = st.floats(lo, hi, exclude_min=rule.low_open, exclude_max=rule.high_open,
                       allow_nan=False, allow_infinity=False)
    if not leaf.shape:
        return draw(floats)
    values = draw(st.lists(floats, min_size=leaf.shape[0], max_size=leaf.shape[0], unique=True))
    return tuple(sorted(values)) if leaf.increasing else tuple(values)


@settings(max_examples=60, deadline=None,
          suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(data=st.data())
def test_random_valid_params_round_trip(tmp_path, data):
    doc = params_to_dict(paper_params())
    values = {}
    for leaf in pfm.leaves():
        if leaf.kind == "number":
            values[leaf.path] = _leaf_value(leaf, data.draw)
            obj = doc
            *head, last = leaf.path.split(".")
            for part in head:
                obj = obj[part]
            obj[last] = list(values[leaf.path]) if leaf.shape else values[leaf.path]
    for low, high in _all_bound_pairs():
        obj = doc
        for part in low.split(".")[:-1]:
            obj = obj[part]
        a, b = low.split(".")[-1], high.split(".")[-1]
        obj[a], obj[b] = sorted((obj[a], obj[b]))
    VALIDATOR.validate(doc)
    pf = params_from_dict(doc)
    path = save_params(tmp_path / "rt.json", pf.params, provenance=pf.provenance, overwrite=True)
    assert load_params(path).params == pf.params


def _all_bound_pairs():
    def walk(node):
        if isinstance(node, pfm.Struct):
            for low, high in pfm._bound_pairs(node):
                yield pfm._join(node.path, low), pfm._join(node.path, high)
            for child in node.children.values():
                yield from walk(child)
    return list(walk(pfm.field_tree()))


def test_field_tree_follows_the_dataclasses():
    paths = set(pfm.numeric_fields())
    for f in dataclasses.fields(paper_params().transition):
        assert f"transition.{f.name}" in paths
    assert "share.yaw_breakpoints_deg" in paths
    assert pfm.numeric_fields()["share.yaw_breakpoints_deg"].shape == (4,)
    assert {f"attention.states.{s}.R" for s in ("idle", "speaking", "speaking_start",
                                                 "speaking_end", "listening")} <= paths


# ---------------------------------------------------------------------------
# gazeshare validate.


def _cli(*argv):
    from gazeshare.cli.main import main

    return main(list(argv))


def test_validate_prints_table(capsys):
    assert _cli("validate", str(DATA / "fitted_subject.json")) == 0
    out = capsys.readouterr().out
    assert "valid gazeshare.params (schema_version 2)" in out
    lines = out.splitlines()
    header = next(line for line in lines if line.startswith("field"))
    assert header.split() == ["field", "file", "reference", "95%", "CI", "note"]
    b4 = next(line for line in lines if line.startswith("share.yaw_breakpoints_deg[3]"))
    assert "not identified" in b4
    alpha = next(line for line in lines if line.startswith("share.alpha "))
    assert alpha.split()[1:4] == ["0.93", "1", "[0.89,"]
    # the verdict follows the interval, not mere inequality
    assert alpha.rstrip().endswith("differs from the paper (outside 95% CI)")  # [0.89, 0.97]
    b1 = next(line for line in lines if line.startswith("share.yaw_breakpoints_deg[0]"))
    assert b1.rstrip().endswith("paper inside 95% CI")  # [15, 18.6] holds 15
    assert "solver optimistix.LevenbergMarquardt (23 iterations, converged)" in out
    # timing references are literature defaults, said as such (the paper gives none)
    lat = next(line for line in lines if line.startswith("transition.head_latency_s"))
    assert "literature default" in lat and "paper" not in lat


def test_validate_json_output(capsys):
    assert _cli("validate", "--json", str(DATA / "fitted_subject.json")) == 0
    result = json.loads(capsys.readouterr().out)
    assert result["valid"] is True
    rows = {r["field"]: r for r in result["results"][0]["fields"]}
    assert rows["share.yaw_breakpoints_deg[3]"]["identified"] is False
    assert rows["share.yaw_breakpoints_deg[0]"]["ci95_low"] == 15.0
    assert rows["transition.head_latency_s"]["value"] == 0.052
    assert rows["transition.head_latency_s"]["paper"] == paper_params().transition.head_latency_s


def test_validate_refuses_bad_file(capsys):
    bad = DATA / "malformed" / "alpha_out_of_range.json"
    assert _cli("validate", str(bad)) == 1
    captured = capsys.readouterr()
    assert captured.err == f"gazeshare validate: error: {bad}: share.alpha: must be in [0, 1], got 1.5\n"
    assert _cli("validate", "--json", str(DATA / "paper.json"), str(bad)) == 1
    captured = capsys.readouterr()
    result = json.loads(captured.out)
    assert [r["valid"] for r in result["results"]] == [True, False]
    assert captured.err.count("\n") == 1


def test_validate_usage_error(capsys):
    with pytest.raises(SystemExit) as info:
        _cli("validate")
    assert info.value.code == 2


def test_validate_console_script_end_to_end(tmp_path):
    good = save_params(tmp_path / "p.json", paper_params())
    run = [sys.executable, "-m", "gazeshare.cli.main", "validate"]
    ok = subprocess.run(run + [str(good)], capture_output=True, text=True)
    assert ok.returncode == 0, ok.stderr
    assert "share.yaw_breakpoints_deg[0]" in ok.stdout
    bad = _write(tmp_path / "bad.json", "{nope")
    refused = subprocess.run(run + [str(bad)], capture_output=True, text=True)
    assert refused.returncode == 1
    assert refused.stderr.strip().startswith(f"gazeshare validate: error: {bad}: invalid JSON")
    assert "Traceback" not in refused.stderr
    usage = subprocess.run(run, capture_output=True, text=True)
    assert usage.returncode == 2
