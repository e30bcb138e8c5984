"""The one reading discipline (gazeshare._io): strict numbers, unique names, dtype gates,
declared sizes, bounded quotes, folded library warnings; and the bounds on time, the output
rules (collisions, inputs, symlinks, the lock) and live-input checks that use it."""

import json
import logging
import os
import sys
import warnings
from pathlib import Path

import numpy as np
import pytest

from gazeshare.cli.main import main
from gazeshare.errors import MAX_MESSAGE_CHARS, InputError
from gazeshare._io import (
    Range,
    check_declared,
    folded_warnings,
    numeric_values,
    parse_integer,
    parse_number,
    quote,
    unique_names,
)

HERE = Path(__file__).parent
CUES = HERE / "data" / "runtime" / "weapon_shop_cues.jsonl"
SCENE = HERE.parent / "runtime" / "weapon_shop_scene.json"


@pytest.mark.parametrize("text", ["1_0", "\u0661\u0662", "\uff11", "0x10", "inf", "nan",
                                  "Infinity", "1e400", "", " ", "1e", ".", "--1", "1,5",
                                  "9" * 5000])
def test_only_ascii_decimal_finite_numbers(text):
    with pytest.raises(InputError) as exc:
        parse_number(text, "f.csv: line 2")
    assert str(exc.value).startswith("f.csv: line 2: ") and len(str(exc.value)) < 300


@pytest.mark.parametrize("text, value", [("3.5", 3.5), (" -2e3 ", -2000.0), ("+.5", 0.5),
                                         ("5.", 5.0), ("0", 0.0), ("5e-324", 5e-324)])
def test_plain_numbers_read(text, value):
    assert parse_number(text, "x") == value


def test_ranges_and_integers():
    with pytest.raises(InputError, match=r"must be in \[0, 10\], got '11'"):
        parse_number("11", "x", Range(0.0, 10.0))
    assert parse_integer("42", "x", 0, 100) == 42
    for bad in ("4.0", "1e3", "0x1", "-1"):
        with pytest.raises(InputError):
            parse_integer(bad, "x", 0, 100)


def test_unique_names_and_quotes():
    unique_names(["a", "b"], "f")
    with pytest.raises(InputError, match="'a' appears more than once"):
        unique_names(["a", "b", "a"], "f")
    q = quote("x" * 5000)
    assert len(q) < 120 and "5000 characters" in q
    assert "\n" not in quote("a\nb") and quote("\ud800") == "'\\\\ud800'"
    assert len(str(InputError("y" * 10 ** 6))) <= MAX_MESSAGE_CHARS


def test_dtype_gate():
    import scipy.sparse

    assert numeric_values(np.arange(3), "v").dtype == np.float64
    for bad, what in ((np.ones(3, complex), "complex"), (np.ones(3, bool), "booleans"),
                      (np.array(["a"]), "text"), (scipy.sparse.eye(3), "sparse"),
                      (np.array([1.0, np.inf]), "finite")):
        with pytest.raises(InputError, match=what):
            numeric_values(bad, "v")
    assert np.isnan(numeric_values(np.array([np.nan]), "v")).all()  # a lost sample


def test_declared_size_before_allocation():
    check_declared(10, 8, 80, "f", "samples")
    with pytest.raises(InputError, match="declares 4000000000 samples"):
        check_declared(4_000_000_000, 8, 12_000, "f", "samples")


def test_library_warnings_fold_into_the_refusal():
    log = logging.getLogger("pyxdf")
    with pytest.raises(InputError, match=r"f: bad \(pyxdf said: chunk corrupt\)"):
        with folded_warnings():
            log.warning("chunk corrupt")
            raise InputError("f: bad")
    with warnings.catch_warnings(record=True) as seen:
        warnings.simplefilter("always")
        with folded_warnings():
            warnings.warn("kept")
    assert [str(w.message) for w in seen] == ["kept"]


# -- through the command line -------------------------------------------------------------

def test_the_command_line_holds_library_warnings_one_way(tmp_path, capsys, monkeypatch):
    """One holder (gazeshare._io.HeldWarnings) for the reader's fold and the command line:
    a refused input's line names the first held warning (and how many more), a command that
    succeeds prints each once, after its work; a reader names a Python warning so too."""
    from gazeshare.cli import _validate

    def refused(args):
        logging.getLogger("pyxdf").warning("chunk corrupt")
        logging.getLogger("pylsl").warning("clock offset")
        raise InputError("f: bad")

    def fine(args):
        logging.getLogger("pyxdf").warning("clock reset")
        print("done", file=sys.stderr)
        return 0

    pf = tmp_path / "p.json"
    monkeypatch.setattr(_validate, "run", refused)
    assert main(["validate", str(pf)]) == 1
    assert _err(capsys) == ("gazeshare validate: error: f: bad (pyxdf said: chunk corrupt "
                            "and 1 more)")
    with folded_warnings():  # inside a reader: the same fold, a Python warning named so
        pass
    with pytest.raises(InputError, match=r"^f: bad \(python said: odd header\)$"):
        with folded_warnings():
            warnings.warn("odd header")
            raise InputError("f: bad")
    monkeypatch.setattr(_validate, "run", fine)
    assert main(["validate", str(pf)]) == 0
    assert capsys.readouterr().err.splitlines() == [
        "done", "gazeshare validate: warning: pyxdf: clock reset"]


def _err(capsys):
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1, err
    return err[0]


def test_time_bounds_for_the_whole_session(tmp_path, capsys):
    scene = json.loads(SCENE.read_text())
    scene["dialogue"]["reply_delay_s"] = 1e308
    (tmp_path / "s.json").write_text(json.dumps(scene))
    assert main(["run", "--scene", str(tmp_path / "s.json"), "--seconds", "1"]) == 1
    assert "reply_delay_s': must be in [0, 3600]" in _err(capsys)
    scene["dialogue"]["reply_delay_s"] = 0.4
    scene["screen"]["window_px"] = [5e-324, 1080]
    (tmp_path / "s.json").write_text(json.dumps(scene))
    assert main(["run", "--scene", str(tmp_path / "s.json"), "--seconds", "1"]) == 1
    assert "window_px[0]': must be in [1, 100000]" in _err(capsys)
    # cues just under the step bound: the session as a whole ends by 3600 s
    log = "".join(json.dumps({"t": 3599.0 * i, "type": "speech_level", "dbfs": -20}) + "\n"
                  for i in range(6))
    (tmp_path / "c.jsonl").write_text(log)
    assert main(["run", "--cues", str(tmp_path / "c.jsonl")]) == 0
    out = capsys.readouterr().out
    assert "time_jump 4" in out
    (tmp_path / "e.jsonl").write_text("")
    assert main(["run", "--cues", str(tmp_path / "e.jsonl"), "--trace",
                 str(tmp_path / "t.csv")]) == 1
    assert "no cue in it (an empty log)" in _err(capsys) and not (tmp_path / "t.csv").exists()


def test_outputs_cannot_collide_eat_inputs_or_be_links(tmp_path, capsys):
    x = tmp_path / "x.out"
    assert main(["run", "--cues", str(CUES), "--seconds", "1", "--trace", str(x),
                 "--bvh", str(x)]) == 1
    assert "name the same file" in _err(capsys)
    assert main(["run", "--cues", str(CUES), "--seconds", "1", "--trace", str(CUES)]) == 1
    assert "is (or holds) the input" in _err(capsys)
    coh = tmp_path / "coh"
    assert main(["synth", "-o", str(coh), "--subjects", "1", "--trials", "3", "--quiet",
                 "--format", "csv"]) == 0
    capsys.readouterr()
    before = (coh / "endpoints.csv").read_bytes()
    assert main(["calibrate", str(coh / "endpoints.csv"), "-o", str(coh), "--quiet"]) == 1
    assert "is (or holds) the input" in _err(capsys)
    assert (coh / "endpoints.csv").read_bytes() == before
    (tmp_path / "link").symlink_to(tmp_path / "elsewhere")
    assert main(["synth", "-o", str(tmp_path / "link"), "--subjects", "1", "--trials",
                 "3", "--quiet"]) == 1
    assert "is a symbolic link" in _err(capsys) and not (tmp_path / "elsewhere").exists()
    assert main(["synth", "-o", "", "--subjects", "1", "--trials", "3"]) == 1
    assert "an empty path" in _err(capsys)


def test_a_second_writer_is_refused_naming_the_holder(tmp_path, capsys):
    import fcntl

    (tmp_path / ".gazeshare-lock").write_text("gazeshare calibrate, pid 1 on host\n")
    fd = os.open(tmp_path / ".gazeshare-lock", os.O_RDWR)
    fcntl.flock(fd, fcntl.LOCK_EX)  # another open file: flock refuses this process too
    try:
        assert main(["run", "--cues", str(CUES), "--seconds", "1", "--trace",
                     str(tmp_path / "t.csv")]) == 1
        assert "another gazeshare is writing here (gazeshare calibrate, pid 1" in _err(capsys)
    finally:
        os.close(fd)
    assert main(["run", "--cues", str(CUES), "--seconds", "1", "--trace",
                 str(tmp_path / "t.csv")]) == 0
    assert not (tmp_path / ".gazeshare-lock").exists()


def test_a_writer_waits_for_a_reader_completing_a_set(tmp_path, capsys):
    """A reader that completes a killed command's set holds the folder's lock for a moment
    (its holder line says so): a writer starting then waits instead of being refused."""
    import fcntl
    import threading

    from gazeshare._io import BRIEF

    (tmp_path / ".gazeshare-lock").write_text(BRIEF + "gazeshare view, pid 1 on host\n")
    fd = os.open(tmp_path / ".gazeshare-lock", os.O_RDWR)
    fcntl.flock(fd, fcntl.LOCK_EX)

    def done():  # what the reader does when the renames are done
        os.unlink(tmp_path / ".gazeshare-lock")
        os.close(fd)

    threading.Timer(0.3, done).start()
    assert main(["run", "--cues", str(CUES), "--seconds", "1", "--trace",
                 str(tmp_path / "t.csv")]) == 0, _err(capsys)
    assert (tmp_path / "t.csv").is_file()


@pytest.mark.parametrize("spec, needle", [
    ("opentrack://127.0.0.1:4242?rate=0", "option rate='0' is not valid (must be in (0, 1000])"),
    ("opentrack://127.0.0.1:4242?silence_s=-1", "silence_s='-1' is not valid"),
    ("opentrack://127.0.0.1:4242?yaw_sign=1_0", "yaw_sign='1_0' is not valid"),
    ("hatire:///dev/null?baud=1e9", "baud='1e9' is not valid"),
    ("opentrack://no.such.host.invalid:4242", "cannot use host 'no.such.host.invalid'"),
    ("opentrack://127.0.0.1:", "a host or port is missing"),
])
def test_live_query_options_range_checked(spec, needle, capsys):
    assert main(["run", "--head-tracker", spec, "--seconds", "0.1"]) == 1
    line = _err(capsys)
    assert "--head-tracker" in line and needle in line


def test_absurd_poses_are_counted(tmp_path):
    from gazeshare.sensors._base import CueQueue, Faults, SessionClock
    from gazeshare.sensors._headtrack import _HeadSensor

    faults = Faults()
    s = _HeadSensor(SessionClock(), CueQueue(), faults)
    s.on_pose(0.0, 1e6, 0.0)
    s.on_pose(0.1, 0.0, 400.0)
    s.on_pose(0.2, 5.0, 0.0)
    assert s.absurd == 2 and s.poses == 3
    assert any("no head can take" in str(f) for f in faults)


def test_output_sets_with_relative_paths(tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    assert main(["run", "--cues", str(CUES), "--seconds", "1", "--trace", "t.csv",
                 "--bvh", "m.bvh"]) == 0
    assert (tmp_path / "t.csv").is_file() and (tmp_path / "m.bvh").is_file()
    assert sorted(p.name for p in tmp_path.iterdir()) == [".gazeshare-written.json",
                                                           "m.bvh", "t.csv"]


LOCK_STRESS = r"""
import os, sys, time
from gazeshare._io import FolderBusy, lock_folder, unlock_folder
folder, inside = sys.argv[1], os.path.join(sys.argv[1], "inside")
end = time.monotonic() + float(sys.argv[2])
held = overlaps = 0
while time.monotonic() < end:
    try:
        lock_folder(folder, "stress")
    except FolderBusy:
        continue
    held += 1
    try:  # nobody else may be inside while this process holds the lock
        os.close(os.open(inside, os.O_CREAT | os.O_EXCL | os.O_WRONLY))
        os.unlink(inside)
    except FileExistsError:
        overlaps += 1
    unlock_folder(folder)
print(held, overlaps)
"""


def test_the_lock_is_held_by_one_process_at_a_time(tmp_path):
    """Writers that take and drop one folder's lock as fast as they can: never two inside at
    once (a releaser removing the lock file lets a third create a new one while a second
    locks the removed one: acquirers re-check the file they locked)."""
    import subprocess
    import sys

    procs = [subprocess.Popen([sys.executable, "-c", LOCK_STRESS, str(tmp_path), "1.5"],
                              stdout=subprocess.PIPE, text=True) for _ in range(3)]
    counts = [tuple(map(int, p.communicate(timeout=60)[0].split())) for p in procs]
    assert all(p.returncode == 0 for p in procs)
    assert sum(h for h, _ in counts) > 50 and sum(o for _, o in counts) == 0, counts
    assert sorted(p.name for p in tmp_path.iterdir()) == []  # the lock file goes with its holder


def test_ctrl_c_while_a_folder_lock_is_taken_leaves_no_lock_file(tmp_path, monkeypatch):
    """A Ctrl-C after the lock file is made and held but before the process has it on its
    list (writing the holder's line) removes the file: nothing at exit would (before, an
    interrupted `gazeshare synth` could leave `.gazeshare-lock` behind)."""
    import os

    import pytest

    from gazeshare._io import _lock

    def interrupted(*a):
        raise KeyboardInterrupt

    monkeypatch.setattr(_lock.os, "pwrite", interrupted)
    with pytest.raises(KeyboardInterrupt):
        _lock.lock_folder(tmp_path, "gazeshare synth, pid 1")
    assert not (tmp_path / _lock.LOCK).exists()
    monkeypatch.undo()
    assert _lock.lock_folder(tmp_path, "gazeshare synth, pid 1")  # free: taken again
    _lock.unlock_folder(tmp_path)
    assert not (tmp_path / _lock.LOCK).exists()
