"""The JavaScript runtime in web/ against the Python one (docs/web.md).

Node's own tests (``node --test web/test/``) run from here, so the README's test command
covers them; the golden traces are regenerated with the Python CLI and replayed in
JavaScript, the node twin of ``gazeshare run`` is checked byte for byte against the Python
command, and the readers of both runtimes are given the same bad files and must say the same
line. The browser test (web/test-browser/) loads the example page in headless Chromium.
"""

from __future__ import annotations

import copy
import gzip
import json
import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
WEB = ROOT / "web"
NODE = shutil.which("node")
SHOP = ROOT / "tests/data/runtime/weapon_shop_cues.jsonl"
PAPER = ROOT / "tests/data/params/paper.json"
FITTED = ROOT / "tests/data/params/fitted_subject.json"
EYE_RANGE = WEB / "test/golden/eye_range_params.json"  # calibrated, share.model "eye_range"
MALFORMED = ROOT / "tests/data/params/malformed"

pytestmark = pytest.mark.skipif(
    (NODE is None or not (WEB / "node_modules").is_dir()) and not os.environ.get("GAZESHARE_REQUIRE_NODE"),
    reason="Node.js and `npm ci` in web/ are needed for the JavaScript runtime's tests")


def _node(*args, env=None, timeout=300, check=True):
    proc = subprocess.run([NODE, *map(str, args)], cwd=ROOT, capture_output=True, text=True,
                          timeout=timeout, env={**os.environ, **(env or {})})
    if check and proc.returncode:
        raise AssertionError(f"node {' '.join(map(str, args))} exited {proc.returncode}:\n"
                             f"{proc.stdout[-4000:]}\n{proc.stderr[-4000:]}")
    return proc


def _test_files(folder):
    # explicit files: `node --test FOLDER` reads a folder differently across Node versions
    return sorted(str(p.relative_to(ROOT)) for p in (WEB / folder).glob("*.test.js"))


def test_node_test_suite():
    _node("--test", *_test_files("test"))


def test_golden_traces_regenerated_by_the_python_cli(tmp_path):
    """A fresh set from the Python CLI replays in JavaScript, and equals the committed set
    (so the node suite's goldens are the Python runtime of today)."""
    subprocess.run([sys.executable, str(WEB / "test/golden/make_golden.py"), str(tmp_path)],
                   cwd=ROOT, check=True, capture_output=True, timeout=300)
    _node("--test", "web/test/golden.test.js", env={"GAZESHARE_GOLDEN_DIR": str(tmp_path)})
    committed = WEB / "test/golden/cases"
    fresh = gzip.decompress((tmp_path / "eye_range_split.json.gz").read_bytes())
    assert fresh == gzip.decompress((committed / "eye_range_split.json.gz").read_bytes()), (
        "web/test/golden/cases/eye_range_split.json.gz is stale: rerun "
        "python web/test/golden/make_golden.py")
    cases = sorted(p for p in tmp_path.iterdir() if (p / "args.json").is_file())
    assert len(cases) >= 8
    for case in cases:
        for name in ("trace.csv.gz", "full.csv.gz"):
            fresh = gzip.decompress((case / name).read_bytes()).decode()
            old = gzip.decompress((committed / case.name / name).read_bytes()).decode()
            assert _same_trace(fresh, old), (f"web/test/golden/cases/{case.name}/{name} is "
                                             "stale: rerun python web/test/golden/make_golden.py")


def _same_trace(a: str, b: str, tol: float = 1e-9) -> bool:
    """Two CSV traces with the same rows, the same text in every field and numbers within
    ``tol`` (relative above 1). numpy's sin, cos, exp and arctan2 take other code paths on
    CPUs with AVX-512, so a trace written on another machine can differ in its last bits."""
    ra, rb = a.splitlines(), b.splitlines()
    if len(ra) != len(rb):
        return False
    for la, lb in zip(ra, rb):
        fa, fb = la.split(","), lb.split(",")
        if len(fa) != len(fb):
            return False
        for x, y in zip(fa, fb):
            if x == y:
                continue
            try:
                u, v = float(x), float(y)
            except ValueError:
                return False
            if not abs(u - v) <= tol * max(1.0, abs(u)):
                return False
    return True


def _summary(text):
    return re.sub(r" in [0-9.]+ s;", " in X s;", text)


@pytest.mark.parametrize("args", [
    [],
    ["--seed", "7", "--characters", "3"],
    ["--params", str(FITTED), "--seed", "3", "--rate", "45"],
    ["--params", str(EYE_RANGE), "--seed", "2", "--characters", "2"],
    ["--no-reactive", "--no-dialogue", "--seconds", "8"],
])
def test_node_twin_writes_the_python_trace(tmp_path, args):
    py, js = tmp_path / "py.csv", tmp_path / "js.csv"
    base = ["--cues", str(SHOP), *args]
    p = subprocess.run([sys.executable, "-m", "gazeshare", "run", *base, "--trace", str(py)],
                       cwd=ROOT, capture_output=True, text=True, check=True, timeout=120)
    j = _node("web/bin/gazeshare-run.js", *base, "--trace", js)
    assert py.read_bytes() == js.read_bytes()
    assert _summary(j.stdout) == _summary(p.stdout)
    # the record of written files is shared: each command may replace the other's trace
    _node("web/bin/gazeshare-run.js", *base, "--trace", py)
    subprocess.run([sys.executable, "-m", "gazeshare", "run", *base, "--trace", str(js)],
                   cwd=ROOT, capture_output=True, check=True, timeout=120)


# -- the same bad input, the same line ----------------------------------------------------

def _paper_doc():
    return json.loads(PAPER.read_text(encoding="utf-8"))


def _leaf_paths(doc, prefix=()):
    for key, value in doc.items():
        if isinstance(value, dict):
            yield from _leaf_paths(value, prefix + (key,))
        else:
            yield prefix + (key,)


def _set(doc, path, value):
    node = doc
    for key in path[:-1]:
        node = node[key]
    if value is _DELETE:
        del node[path[-1]]
    else:
        node[path[-1]] = value


_DELETE = object()
_BAD_VALUES = [-1.0, 0, 1e9, "x", True, None, [], {}, 1.5, [1.0, 2.0], -0.0001, 200]


def _param_variants():
    """Bad (and some good) parameter documents as text: every field given every kind of
    wrong value or removed, unknown and misspelt keys, versions, uncertainty and provenance
    entries, and the paper file cut short or with a character inserted."""
    out = []
    paper = _paper_doc()
    paper.setdefault("uncertainty", {})
    for path in _leaf_paths({k: v for k, v in paper.items() if k in ("share", "transition", "attention", "eyes")}):
        for value in _BAD_VALUES + [_DELETE]:
            doc = copy.deepcopy(paper)
            _set(doc, path, value)
            out.append(json.dumps(doc, indent=1))
    for path, value in [(("format",), "gazeshare.scene"), (("schema_version",), 1.0),
                        (("schema_version",), "1"), (("schema_version",), 2), (("schema_version",), 0),
                        (("transition", "head_latency"), 0.1), (("share", "alphaa"), 1.0),
                        (("extra_top",), 1), (("transition", "t0_min_s"), 2.0),
                        (("share", "yaw_breakpoints_deg"), [15.0, 30.0, 30.0, 130.0]),
                        (("share", "yaw_breakpoints_deg"), [15.0, 30.0, 50.0]),
                        (("uncertainty", "share.alpha"), {"std": 0.1, "ci95_low": 0.9, "ci95_high": 0.8}),
                        (("uncertainty", "share.alpah"), {"std": 0.1, "ci95_low": 0.8, "ci95_high": 0.9}),
                        (("uncertainty", "share.yaw_breakpoints_deg"),
                         {"std": [1, 2, 3, 4], "ci95_low": [1, None, 3, 4], "ci95_high": [2, 3, 4, 5],
                          "identified": [True, False, True, True]}),
                        (("uncertainty", "share.yaw_breakpoints_deg"),
                         {"std": [1, 2, 3], "ci95_low": [1, 2, 3, 4], "ci95_high": [2, 3, 4, 5]}),
                        (("uncertainty", "share.beta"), {"std": -1, "ci95_low": 0, "ci95_high": 1}),
                        (("uncertainty", "share.beta"), {"std": None, "ci95_low": 0, "ci95_high": 1}),
                        (("uncertainty", "share.beta"), {"std": 1, "ci95_low": 0, "ci95_high": 1,
                                                         "identified": "yes"}),
                        (("uncertainty", "weird key!"), {}),
                        (("provenance", "created_utc"), "2026-02-30T12:00:00Z"),
                        (("provenance", "created_utc"), "2026-01-31 12:00:00"),
                        (("provenance", "created_utc"), "2026-01-31T12:00:00.123456789+00:00"),
                        (("provenance", "inputs"), [{"path": "a", "sha256": "ABC"}]),
                        (("provenance", "inputs"), [{"path": "a", "sha256": "0" * 64, "bytes": -1}]),
                        (("provenance", "inputs"), {"path": "a"}),
                        (("provenance", "counts"), {"subjects": 3, "trails": 4}),
                        (("provenance", "counts"), {"subjects": 2.5}),
                        (("provenance", "solver"), {"name": "x", "options": {"tol": 1e-9, "a": [1, {"b": None}]},
                                                    "iterations": None, "converged": "yes"}),
                        (("provenance", "goodness_of_fit"), {"verdict": "fine", "residual_scale_deg": 1,
                                                             "noise_deg": 1}),
                        (("provenance", "goodness_of_fit"), {"verdict": "adequate", "residual_scale_deg": -1,
                                                             "noise_deg": 1}),
                        (("provenance", "residual_rms_deg"), -0.5), (("provenance", "notes"), 3),
                        (("provenance", "extra"), []), (("provenance", "tool_version"), None),
                        (("eyes",), _DELETE), (("eyes",), []), (("eyes", "blink_rate_per_min", "idle"), 130),
                        (("eyes", "blink_rate_per_min", "dancing"), 3), (("eyes", "face_talking"), _DELETE),
                        (("eyes", "face_talking", "interval_mean_s"), 0.01)]:
        doc = copy.deepcopy(paper)
        doc.setdefault("provenance", {"tool_version": "0", "created_utc": "2026-01-01T00:00:00Z"})
        _set(doc, path, value)
        out.append(json.dumps(doc, indent=1))
    out += _version1_variants(paper)
    text = PAPER.read_text(encoding="utf-8")
    out += ["[1, 2]", "", "  ", '{"format": "gazeshare.params", "schema_version": 1, "share": {"alpha": NaN}}',
            text.replace('"alpha": 1.0', '"alpha": 1.0, "alpha": 0.5'),
            text.replace('"beta": 1.0', '"beta": Infinity'),
            text.replace('"beta": 1.0', '"beta": ' + "1" * 120),
            text.replace('"beta": 1.0', '"beta": 1' + "0" * 400 + ".0"),
            text.replace('"beta": 1.0', '"beta": -Infinity')]
    # escapes of half a character pair: refused alone, read as a pair or as escaped backslashes
    out += [text.replace('"paper"', f'"{esc}"') for esc in
            ("\\ud800", "\\udc00x", "\\ud83d\\ude00", "\\\\ud800", "\\\\\\ud800", "a\\uD83Dz")]
    for i in range(0, len(text), max(1, len(text) // 40)):
        out.append(text[:i])
        out.append(text[:i] + "}" + text[i:])
        out.append(text[:i] + ",," + text[i:])
    return out


_V2_SHARE_FIELDS = ("model", "eye_start_gain", "head_gain", "eye_range_deg", "head_start_gain")


def _version1_variants(paper):
    """Version-1 documents (the paper's model, without the share model's fields), good and
    bad, and the fields version 2 added given wrong values."""
    v1 = copy.deepcopy(paper)
    v1["schema_version"] = 1
    for key in _V2_SHARE_FIELDS:
        del v1["share"][key]
    out = [json.dumps(v1, indent=1)]
    for path in _leaf_paths({"share": v1["share"]}):
        for value in _BAD_VALUES + [_DELETE]:
            doc = copy.deepcopy(v1)
            _set(doc, path, value)
            out.append(json.dumps(doc, indent=1))
    for path, value in [(("share", "model"), "eye_range"), (("share", "model"), "paper"),
                        (("share", "head_gain"), 0.5), (("share", "alphaa"), 1.0),
                        (("share",), []), (("share",), _DELETE), (("share",), "x")]:
        doc = copy.deepcopy(v1)
        _set(doc, path, value)
        out.append(json.dumps(doc, indent=1))
    both = copy.deepcopy(paper)
    both["schema_version"] = 1  # every version-2 field already there
    out.append(json.dumps(both, indent=1))
    text = json.dumps(v1, indent=1)
    out += [text.replace('"alpha": 1.0', '"alpha": 1.0, "alpha": 0.5'),
            text.replace('"beta": 1.0', '"beta": 1.0, "model": "paper", "model": "eye_range"')]
    selection = {"selected": "eye_range", "rule": "5-fold held-out residual, paired one-sided test 5%",
                 "candidates": {"paper": {"heldout_scale_deg": 9.1}, "eye_range": {"heldout_scale_deg": 2.2}}}
    for change in [{}, {"selected": "stahl"}, {"selected": 2}, {"selected": ["paper"]},
                   {"selected": "\u00e9"}, {"candidates": []}, {"candidates": None},
                   {"rule": _DELETE}, {"candidates": _DELETE}, {"extra": {"a": [1, None]}}]:
        sel = {**selection, **change}
        sel = {k: v for k, v in sel.items() if v is not _DELETE}
        doc = copy.deepcopy(paper)
        doc["provenance"] = {"tool_version": "0", "created_utc": "2026-01-01T00:00:00Z",
                             "model_selection": sel}
        out.append(json.dumps(doc, indent=1))
    for value in ([], "paper", None):
        doc = copy.deepcopy(paper)
        doc["provenance"] = {"tool_version": "0", "created_utc": "2026-01-01T00:00:00Z",
                             "model_selection": value}
        out.append(json.dumps(doc, indent=1))
    for value in ("eye-range", "Paper", "", "\u00e9" * 100):
        doc = copy.deepcopy(paper)
        doc["share"]["model"] = value
        out.append(json.dumps(doc, indent=1))
    doc = copy.deepcopy(paper)
    doc["schema_version"] = 3
    out.append(json.dumps(doc, indent=1))
    return out


def _python_reads(kind, path):
    from gazeshare.model import InputError, load_params
    from gazeshare.runtime import load_scene

    try:
        if kind == "params":
            load_params(path)
        else:
            load_scene(path)
    except InputError as exc:
        return str(exc)
    return None


def _compare_readers(kind, files):
    lines = _node("web/test/tools/read-files.js", kind, *files).stdout.splitlines()
    js = {rec["file"]: rec.get("error") for rec in map(json.loads, lines)}
    wrong = []
    for f in files:
        want = _python_reads(kind, f)
        if js[str(f)] != want:
            wrong.append(f"{Path(f).name}:\n  Python: {want}\n  JS:     {js[str(f)]}")
    assert not wrong, f"{len(wrong)} of {len(files)} files read differently:\n" + "\n".join(wrong[:10])


def test_parameter_files_same_checks_and_messages(tmp_path):
    files = [str(p) for p in sorted(MALFORMED.iterdir())] + [str(PAPER), str(FITTED), str(EYE_RANGE)]
    for i, text in enumerate(_param_variants()):
        path = tmp_path / f"p{i:04d}.json"
        path.write_text(text, encoding="utf-8")
        files.append(str(path))
    (tmp_path / "folder.json").mkdir()
    (tmp_path / "bom.json").write_bytes(b"\xef\xbb\xbf" + PAPER.read_bytes())
    (tmp_path / "latin1.json").write_bytes(PAPER.read_bytes().replace(b"gazeshare.params", b"gaze\xe9"))
    (tmp_path / "utf16.json").write_bytes(PAPER.read_text(encoding="utf-8").encode("utf-16"))
    files += [str(tmp_path / n) for n in ("folder.json", "bom.json", "latin1.json", "utf16.json", "missing.json")]
    assert len(files) > 500
    _compare_readers("params", files)


def _scene_variants():
    base = json.loads((ROOT / "runtime/weapon_shop_scene.json").read_text(encoding="utf-8"))
    out = []
    for path, value in [(("format",), "x"), (("schema_version",), 2), (("schema_version",), True),
                        (("zzz",), 1), (("character", "yaw_deg"), 400), (("character", "eye_height_m"), 0),
                        (("character", "colour"), 1), (("virtual_camera", "position_m"), [0, 0, -1]),
                        (("virtual_camera", "position_m"), [0, 0]), (("screen", "height_m"), 3.0),
                        (("screen", "window_px"), [0, 10]), (("webcam", "hfov_deg"), 200),
                        (("webcam", "mirrored"), "no"), (("points_of_interest",), []),
                        (("points_of_interest", "spear", "importance"), "huge"),
                        (("points_of_interest", "spear", "radius_m"), -1),
                        (("points_of_interest", "spear", "position_m"), _DELETE),
                        (("idle_targets",), ["nowhere"]), (("idle_targets",), "door"),
                        (("controller", "speech_threshold_dbfs"), 30),
                        (("controller", "mutual_gaze_aversion_probability"), 1.5),
                        (("controller", "motion_hold_s"), None), (("controller", "cue_timeout_s"), None),
                        (("controller", "unknown_s"), 1), (("dialogue", "rules"), {}),
                        (("dialogue", "rules"), [{"match": [], "reply": "a", "duration_s": 1}]),
                        (("dialogue", "rules"), [{"match": "a", "reply": "", "duration_s": 1}]),
                        (("dialogue", "rules"), [{"match": "a", "reply": "b"}]),
                        (("dialogue", "reply_delay_s"), -1), (("name",), ""),
                        (("idle_targets",), ["door", "shelf", "door"]),
                        (("screen", "window_px"), [640.5, 480]),
                        (("dialogue", "rules"), [{"match": "Hello!", "reply": "a", "duration_s": 1},
                                                 {"match": ["x", "hello"], "reply": "b",
                                                  "duration_s": 1}]),
                        (("dialogue", "rules"), [{"match": "?!", "reply": "a", "duration_s": 1}])]:
        doc = copy.deepcopy(base)
        _set(doc, path, value)
        out.append(json.dumps(doc))
    return out + ["{", "[]", '{"format": "gazeshare.scene", "schema_version": 1, "a": 1, "a": 2}']


def test_scene_files_same_checks_and_messages(tmp_path):
    files = []
    for i, text in enumerate(_scene_variants()):
        path = tmp_path / f"s{i:03d}.json"
        path.write_text(text, encoding="utf-8")
        files.append(str(path))
    _compare_readers("scene", files + [str(ROOT / "runtime/weapon_shop_scene.json")])


def test_cue_logs_same_cues_and_warnings(tmp_path):
    from gazeshare.runtime import CueParser, default_scene, iter_cue_file

    lines = [b'{"t": 0, "type": "user_face", "camera_px": [320, 369]}', b"not json", b"[1]", b"{}",
             b'{"t": 0.1}', b'{"t": "x", "type": "asr"}', b'{"t": 0.2, "type": "dance"}',
             b'{"t": 0.1, "type": "asr", "text": "hello"}', b'{"t": 0.05, "type": "asr", "text": "late"}',
             b'{"t": 9000, "type": "asr", "text": "far"}', b'{"t": 0.3, "type": "motion", "amount": -1, '
             b'"scene_m": [0, 0, 1]}', b'{"t": 0.3, "type": "motion", "amount": 0.2, "camera_px": [1, 2]}',
             b'{"t": 0.4, "type": "speech_level", "dbfs": -Infinity}', b'{"t": 0.4, "type": "speech_level", '
             b'"dbfs": NaN}', b'{"t": 0.5, "type": "speech_level", "dbfs": -20, "event": "onset"}',
             b'{"t": 0.6, "type": "user_gaze", "screen_px": [960, 300]}', b'{"t": 0.6, "type": "user_gaze", '
             b'"screen_px": [960]}', b'{"t": 0.7, "type": "character_speech", "state": "middle"}',
             b'{"t": 0.7, "type": "character_speech", "state": "start", "duration_s": 0}',
             b'{"t": 0.8, "type": "asr", "text": 5}', b'{"t": 0.8, "type": "asr", "text": "a", "t": 0.9}',
             b'{"t": 1, "type": "asr", "text": "\xff"}', b'{"a": [[[[[[[[[1]]]]]]]]]}', b"  ", b"\xef\xbb\xbfx",
             b'{"t": 1, "type": "user_face", "scene_m": [0, 0, 1e400]}', b"{" + b" " * 70000 + b"}"]
    path = tmp_path / "cues.jsonl"
    path.write_bytes(b"\n".join(lines) + b"\n")
    warnings = []
    parser = CueParser(default_scene(), warn=warnings.append, source=str(path))
    cues = [[c.t, c.code, list(c.point_m) if c.point_m else None, None if c.value != c.value else c.value,
             c.text] for c in iter_cue_file(path, parser)]
    rec = json.loads(_node("web/test/tools/read-files.js", "cues", path).stdout)
    assert rec["value"]["warnings"] == warnings
    assert rec["value"]["bad"] == parser.bad and rec["value"]["counts"] == parser.counts
    assert len(rec["value"]["cues"]) == len(cues)
    for ours, theirs in zip(rec["value"]["cues"], cues):
        assert ours[1:2] + ours[4:] == theirs[1:2] + theirs[4:]
        assert ours[0] == pytest.approx(theirs[0]) and ours[3] == pytest.approx(theirs[3])
        assert (ours[2] is None) == (theirs[2] is None)
        if ours[2]:
            assert ours[2] == pytest.approx(theirs[2], abs=1e-12)


def test_cue_values_beyond_their_range_same_refusals(tmp_path):
    """A negative time, a motion amount, a level or a point beyond any real one: a bad
    cue each, with one message in both runtimes."""
    from gazeshare.runtime import CueParser, default_scene, iter_cue_file

    for i, line in enumerate([
            b'{"t": -1, "type": "asr", "text": "early"}',
            b'{"t": 0.3, "type": "motion", "amount": 1e308, "camera_px": [1, 2]}',
            b'{"t": 0.4, "type": "speech_level", "dbfs": 500}',
            b'{"t": 0.5, "type": "user_face", "scene_m": [0, 1e5, 1]}',
            b'{"t": 0.6, "type": "user_gaze", "screen_px": [1e7, 300]}']):
        path = tmp_path / f"cues{i}.jsonl"
        path.write_bytes(line + b"\n")
        warnings = []
        parser = CueParser(default_scene(), warn=warnings.append, source=str(path))
        assert list(iter_cue_file(path, parser)) == [] and parser.bad["bad_value"] == 1
        rec = json.loads(_node("web/test/tools/read-files.js", "cues", path).stdout)
        assert rec["value"]["warnings"] == warnings and len(warnings) == 1


@pytest.mark.parametrize("args", [
    ["--cues", "nowhere.jsonl"],
    ["--cues", "tests/data"],
    ["--cues", str(SHOP), "--params", str(MALFORMED / "alpha_out_of_range.json")],
    ["--cues", str(SHOP), "--params", str(MALFORMED / "syntax_error.json")],
    ["--cues", str(SHOP), "--scene", str(PAPER)],
])
def test_node_twin_refuses_as_the_python_command(tmp_path, args):
    p = subprocess.run([sys.executable, "-m", "gazeshare", "run", *args, "--trace",
                        str(tmp_path / "a.csv")], cwd=ROOT, capture_output=True, text=True, timeout=120)
    j = _node("web/bin/gazeshare-run.js", *args, "--trace", tmp_path / "b.csv", check=False)
    assert (p.returncode, j.returncode) == (1, 1)
    assert j.stderr == p.stderr
    assert not list(tmp_path.iterdir())


# -- the browser and the package -------------------------------------------------------------

CHROMIUM = os.environ.get("GAZESHARE_CHROMIUM", "/usr/bin/chromium")


@pytest.mark.skipif(not Path(CHROMIUM).exists() and not os.environ.get("GAZESHARE_REQUIRE_NODE"),
                    reason="headless Chromium (/usr/bin/chromium) is needed for the browser test")
def test_example_page_in_headless_chromium():
    """The example page with the test avatar and a WAV microphone: eyes and head turn toward
    the camera within 250 ms of each speech onset, and the avatar blinks (web/test-browser/)."""
    proc = _node("--test", *_test_files("test-browser"), timeout=240, check=False)
    assert proc.returncode == 0, proc.stdout[-6000:] + proc.stderr[-3000:]


def test_test_avatar_is_what_the_script_builds(tmp_path):
    out = tmp_path / "avatar.vrm"
    _node("web/tools/make-test-avatar.js", out)
    assert out.read_bytes() == (WEB / "examples/assets/gazeshare-test-avatar.vrm").read_bytes()


def test_npm_pack_installs_and_imports_in_a_fresh_project(tmp_path):
    npm = shutil.which("npm")
    if npm is None:
        pytest.skip("npm is needed to pack the JavaScript package")
    packed = subprocess.run([npm, "pack", "--pack-destination", str(tmp_path), "--json"], cwd=WEB,
                            capture_output=True, text=True, check=True, timeout=120)
    tarball = tmp_path / json.loads(packed.stdout)[0]["filename"]
    app = tmp_path / "app"
    app.mkdir()
    (app / "package.json").write_text('{"name": "app", "version": "1.0.0", "type": "module"}\n')
    subprocess.run([npm, "install", "--offline", "--no-audit", "--no-fund", str(tarball)], cwd=app,
                   capture_output=True, text=True, check=True, timeout=180)
    (app / "main.js").write_text(
        'import { Character, Controller, paperParams } from "gazeshare";\n'
        'import { applyPose } from "gazeshare/vrm";\n'
        'import { startVoiceActivity } from "gazeshare/vad";\n'
        'const ch = new Character({ seed: 1 });\n'
        'ch.update(0.5); ch.speechStart(-20); const p = ch.update(0.5);\n'
        'console.log(JSON.stringify({ state: p.attention_state, listening: p.conversation_state,\n'
        '  fns: [typeof applyPose, typeof startVoiceActivity, typeof Controller, typeof paperParams] }));\n')
    run = _node(app / "main.js")
    out = json.loads(run.stdout)
    assert out == {"state": "user", "listening": "listening", "fns": ["function"] * 4}
    twin = subprocess.run([npm, "exec", "--offline", "--", "gazeshare-run", "--cues", str(SHOP), "--seconds", "2"],
                          cwd=app, capture_output=True, text=True, timeout=120)
    assert twin.returncode == 0 and "120 ticks" in twin.stdout, twin.stdout + twin.stderr
