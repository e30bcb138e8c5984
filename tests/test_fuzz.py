"""Fuzzing every input format, cheaply: the contract is exit 1 with one line naming the file
(or, for cue logs, skip and count), never a traceback, never a hang, bounded memory.

Structure-aware inputs come from hypothesis; byte-level ones are mutations of real files
(``tests/fuzz_inputs.py``, also used by ``benchmarks/bench_fuzz.py``, which runs 3,000+):
boundary numbers, type confusion, unicode edge cases, duplicate column names, declared
sizes against the bytes, truncation at chunk boundaries, outputs that are inputs or links.
"""

import json
import random
import signal
import subprocess
import sys
import textwrap
from contextlib import contextmanager
from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import fuzz_inputs as fz
from gazeshare.cli.main import main
from gazeshare.errors import InputError
from gazeshare.model import params_from_dict
from gazeshare._io import parse_json
from gazeshare.runtime import CueParser, default_scene, parse_scene

HERE = Path(__file__).parent


@contextmanager
def _time_limit(seconds):
    def alarm(signum, frame):
        raise TimeoutError(f"no answer within {seconds} s (a hang)")
    old = signal.signal(signal.SIGALRM, alarm)
    signal.alarm(seconds)
    try:
        yield
    finally:
        signal.alarm(0)
        signal.signal(signal.SIGALRM, old)


# -- structure: hypothesis --------------------------------------------------------------

_scalars = st.one_of(st.none(), st.booleans(), st.integers(-10**30, 10**30),
                     st.floats(allow_nan=True, allow_infinity=True), st.text(max_size=8))
_json = st.recursive(_scalars, lambda kids: st.one_of(
    st.lists(kids, max_size=4), st.dictionaries(st.text(max_size=6), kids, max_size=4)),
    max_leaves=20)
_SCENE = json.loads((HERE.parent / "runtime" / "weapon_shop_scene.json").read_text())
_PARAMS = json.loads((HERE / "data" / "params" / "fitted_subject.json").read_text())
_FEW = settings(max_examples=60, deadline=None,
                suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])


def _graft(doc, rng_path, value):
    """``doc`` with the value at a path chosen by ``rng_path`` replaced by ``value``."""
    doc = json.loads(json.dumps(doc))
    holder, key = None, None
    node = doc
    for step in rng_path:
        if isinstance(node, dict) and node:
            key = sorted(node)[step % len(node)]
        elif isinstance(node, list) and node:
            key = step % len(node)
        else:
            break
        holder, node = node, node[key]
    if holder is None:
        return value
    holder[key] = value
    return doc


def _text(value):
    return json.dumps(value, allow_nan=True)


@_FEW
@given(path=st.lists(st.integers(0, 50), max_size=5), value=_json)
def test_scene_fields_any_value(path, value):
    text = _text(_graft(_SCENE, path, value))
    try:
        parse_scene(parse_json(text, "s.json"), "s.json")
    except InputError as exc:
        assert "\n" not in str(exc) and str(exc).startswith("s.json: ")


@_FEW
@given(path=st.lists(st.integers(0, 50), max_size=5), value=_json)
def test_parameter_fields_any_value(path, value):
    text = _text(_graft(_PARAMS, path, value))
    try:
        params_from_dict(parse_json(text, "p.json", duplicates=True), source="p.json")
    except InputError as exc:
        assert "\n" not in str(exc) and str(exc).startswith("p.json: ")


@_FEW
@given(cue=st.dictionaries(st.sampled_from(["t", "type", "scene_m", "screen_px", "camera_px",
                                            "amount", "dbfs", "state", "text", "duration_s",
                                            "event"]), _json, max_size=6),
       kind=st.sampled_from(["user_face", "user_gaze", "motion", "speech_level",
                             "character_speech", "asr"]))
def test_cue_lines_any_value(cue, kind):
    cue.setdefault("type", kind)
    parser = CueParser(default_scene())
    got = parser.parse_line(_text(cue), 1)
    assert (got is None) == (parser.bad_total == 1)


@_FEW
@given(blob=st.binary(max_size=300))
def test_json_reader_any_bytes(blob):
    try:
        parse_json(blob.decode("utf-8", errors="surrogateescape"), "x.json")
    except InputError as exc:
        assert "\n" not in str(exc)
    except UnicodeEncodeError:
        pass  # not text at all; the file reader refuses it before parsing


# -- bytes: mutations of real files, through the command line ----------------------------

_CHEAP = ("params", "scene", "cues", "head-track", "wav", "skeleton-map", "bvh", "salient360",
          "salient360-dyn", "xdf", "neon-csv", "mat")


@pytest.fixture(scope="module")
def seeds(tmp_path_factory):
    work = tmp_path_factory.mktemp("seeds")
    return {name: fz.FORMATS[name].seed(work) for name in _CHEAP}


@pytest.mark.parametrize("name", _CHEAP)
def test_mutated_real_files_through_the_cli(name, seeds, tmp_path, capsys):
    rng = random.Random(f"{name}-12")
    fmt = fz.FORMATS[name]
    outcomes = []
    for i in range(len(fz.SPECIAL) + 8):  # every special file, then 8 random mutations
        work = tmp_path / str(i)
        work.mkdir()
        special = fz.SPECIAL[i] if i < len(fz.SPECIAL) and i != 1 else None  # dev-zero: below
        v = fz.make_variant(fmt, work, rng, special=special, seeds=seeds[name])
        with _time_limit(30):
            rc = main(v.argv)
        out, err = capsys.readouterr()
        outcome = fz.classify(v, rc, err, out, False)
        outcomes.append(outcome)
        assert outcome in ("clean", "skipped", "accepted"), (v.label, v.argv, rc, err)
    assert "clean" in outcomes or name == "cues"


def test_devices_and_fifos_in_bounded_memory(tmp_path):
    """``/dev/zero`` behind a symlink, for every format, in a child limited to 2 GiB."""
    script = textwrap.dedent(f"""
        import random, resource, sys
        from pathlib import Path
        resource.setrlimit(resource.RLIMIT_AS, (2 << 30, 2 << 30))
        sys.path.insert(0, {str(HERE)!r})
        import fuzz_inputs as fz
        from gazeshare.cli.main import main
        base = Path({str(tmp_path)!r})
        bad = []
        for name in {list(fz.FORMATS)!r}:
            if name in ("clocks", "table"):
                continue  # need a synthetic cohort: covered by benchmarks/bench_fuzz.py
            work = base / name
            work.mkdir()
            for special in ("dev-zero", "fifo"):
                w = work / special
                w.mkdir()
                v = fz.make_variant(fz.FORMATS[name], w, random.Random(0), special=special)
                if main(v.argv) != 1:
                    bad.append((name, special))
        print("BAD", bad)
    """)
    done = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True,
                          timeout=120)
    assert "Traceback" not in done.stderr, done.stderr[-2000:]
    assert "BAD []" in done.stdout, (done.stdout, done.stderr[-2000:])
    lines = [ln for ln in done.stderr.splitlines() if ": error: " in ln]
    assert len(lines) == 2 * (len(fz.FORMATS) - 2), done.stderr


def test_a_library_parser_error_of_any_kind_is_the_files_refusal(tmp_path):
    """scipy and pyxdf raise many kinds of errors on a damaged file (a bit-flipped .mat gave
    an UnboundLocalError inside scipy's reader): every one is a one-line refusal naming the
    file and the kind, never a traceback; our own refusals pass through unchanged."""
    from gazeshare.errors import InputError
    from gazeshare.importers._common import library_read

    path = tmp_path / "s.mat"
    with pytest.raises(InputError) as info:
        with library_read(path, "a MATLAB v5 .mat file"):
            raise UnboundLocalError("local variable 'arr' referenced before assignment")
    msg = str(info.value)
    assert msg.startswith(f"{path}: cannot read as a MATLAB v5 .mat file (UnboundLocalError")
    assert "\n" not in msg
    with pytest.raises(InputError, match="^ours$"):
        with library_read(path, "XDF"):
            raise InputError("ours")
