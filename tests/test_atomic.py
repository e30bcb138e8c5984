"""Nothing half-written, nothing left over: temp names, stale sweeps, a crash-safe folder swap.

The fault injection kills a forked child (``os._exit``, no cleanup runs) at every step of
the swap and checks that the output folder holds the old or the new output, and that the
next run leaves nothing behind.
"""

import os
import time

import pytest

from gazeshare.cli.main import main
from gazeshare.errors import InputError
from gazeshare._io import _atomic
from gazeshare._io import (
    OLD_MARK,
    atomic_write_text,
    is_temp_name,
    new_temp_dir,
    swap_in_dir,
    sweep_stale,
)
from gazeshare._io import TEMP_MARK, read_json

STEPS = ("new folder complete", "old folder aside", "new folder in place", "old folder removed")


def _killed_at(step, work, monkeypatch_exchange=False):
    """Run ``work`` in a child that dies (no cleanup) when the write reaches ``step``."""
    pid = os.fork()
    if pid == 0:  # the child
        try:
            if monkeypatch_exchange:
                def no_exchange(a, b):
                    raise OSError(22, "Invalid argument")
                _atomic._exchange = no_exchange

            def die(name, where=None):
                if name == step:
                    os._exit(9)
            _atomic._step = die
            work()
        finally:
            os._exit(0)
    _, status = os.waitpid(pid, 0)
    return os.waitstatus_to_exitcode(status)


def _contents(folder):
    return {p.name: p.read_text() for p in folder.iterdir()} if folder.is_dir() else None


@pytest.mark.parametrize("fallback", [False, True], ids=["exchange", "two-renames"])
@pytest.mark.parametrize("step", STEPS)
def test_swap_killed_at_every_step_keeps_old_or_new(tmp_path, step, fallback):
    out = tmp_path / "calib"
    out.mkdir()
    (out / "calibration.json").write_text("old")

    def work():
        tmp = new_temp_dir(out)
        (tmp / "calibration.json").write_text("new")
        swap_in_dir(tmp, out)

    code = _killed_at(step, work, monkeypatch_exchange=fallback)
    assert code in (0, 9)
    seen = _contents(out)
    if fallback and step == "old folder aside":
        # the one moment of the two-rename fallback without DIR: the next run puts it back
        assert seen is None and any(p.name.endswith(OLD_MARK) for p in tmp_path.iterdir())
    else:
        assert seen in ({"calibration.json": "old"}, {"calibration.json": "new"}), step
    if step in ("new folder in place", "old folder removed"):
        assert seen == {"calibration.json": "new"}
    # the next run (started after the killed one) removes or restores the leftovers
    sweep_stale(tmp_path, now=time.time() + 1)
    assert _contents(out) in ({"calibration.json": "old"}, {"calibration.json": "new"})
    assert sorted(p.name for p in tmp_path.iterdir()) == ["calib"]


def test_atomic_file_killed_before_rename(tmp_path):
    target = tmp_path / "params.json"
    target.write_text('{"old": 1}')
    assert _killed_at("file written", lambda: atomic_write_text(target, '{"new": 1}')) == 9
    assert target.read_text() == '{"old": 1}'
    (left,) = [p for p in tmp_path.iterdir() if p != target]
    assert TEMP_MARK in left.name and left.name.startswith(".params.json.")
    with pytest.raises(InputError, match="temporary file"):
        read_json(left)  # never read as an input
    sweep_stale(tmp_path, now=time.time() + 1)
    assert list(tmp_path.iterdir()) == [target]


def test_sweep_keeps_what_is_not_stale_or_not_ours(tmp_path):
    fresh = tmp_path / f".trace.csv.abcdefgh{TEMP_MARK}"
    fresh.write_text("a run still writing")
    user = tmp_path / ".trace.csv.notes"
    user.write_text("the user's own file")
    old = tmp_path / f".trace.csv.ijklmnop{TEMP_MARK}"
    old.write_text("killed")
    legacy = tmp_path / ".calib.partial-qrstuvwx"
    legacy.mkdir()
    past = time.time() - 3600
    for p in (old, legacy, user):
        os.utime(p, (past, past))
    removed = sweep_stale(tmp_path, now=time.time() - 60)
    assert sorted(p.name for p in removed) == sorted([old.name, legacy.name])
    assert fresh.exists() and user.exists()
    assert is_temp_name(fresh.name) and not is_temp_name(user.name)


def test_next_run_removes_a_killed_runs_trace_temp(tmp_path, capsys):
    out = tmp_path / "out"
    out.mkdir()
    stale = [out / f".trace.csv.abcd1234{TEMP_MARK}", out / ".trace.csv.efgh5678.part"]
    for p in stale:
        p.write_text("t,x\n0,")
        os.utime(p, (_atomic.RUN_STARTED - 10, _atomic.RUN_STARTED - 10))
    assert main(["run", "--trace", str(out / "trace.csv"), "--seconds", "0.1"]) == 0
    # (and the record of what gazeshare wrote there, docs/conventions.md)
    assert sorted(p.name for p in out.iterdir()) == [".gazeshare-written.json", "trace.csv"]
