"""Nothing half-written, nothing left over: temp names, stale sweeps, a crash-safe folder swap.

The fault injection kills a forked child (``os._exit``, no cleanup runs) at every step of
the swap and checks that the output folder holds the old or the new output, and that the
next run leaves nothing behind.
"""

import os
import time
from pathlib import Path

import pytest

from gazeshare.cli.main import main
from gazeshare.errors import InputError
from gazeshare._io import _atomic
from gazeshare._io import (
    OLD_MARK,
    atomic_write_bytes,
    atomic_write_text,
    is_temp_name,
    new_temp_dir,
    swap_in_dir,
    sweep_stale,
)
from gazeshare._io import TEMP_MARK, read_json

PARAMS = Path(__file__).parent / "data" / "params" / "fitted_subject.json"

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


# ---------------------------------------------------------------------------------------
# A set of files swapped in as one (output_set): a reader never sees old and new mixed.


class _Stopped(BaseException):
    """Stands for a kill in the middle of a set's renames (nothing after it runs)."""


def _half_swapped(folder, monkeypatch):
    """a.csv and b.bvh written as one set, then a new set stopped after its first rename:
    a new a.csv beside the old b.bvh, the journal saying what is left to do."""
    from gazeshare._io import JOURNAL, output_set

    with output_set():
        atomic_write_text(folder / "a.csv", "old a\n")
        atomic_write_text(folder / "b.bvh", "old b\n")

    def stop(name, where=None):
        if name == "file in place":
            raise _Stopped

    monkeypatch.setattr(_atomic, "_step", stop)
    with pytest.raises(_Stopped), output_set():
        atomic_write_text(folder / "a.csv", "new a\n")
        atomic_write_text(folder / "b.bvh", "new b\n")
    monkeypatch.undo()
    assert (folder / "a.csv").read_text() == "new a\n"
    assert (folder / "b.bvh").read_text() == "old b\n" and (folder / JOURNAL).exists()


def test_a_reader_completes_a_half_swapped_set(tmp_path, monkeypatch):
    from gazeshare._io import JOURNAL, LOCK, read_input_text

    _half_swapped(tmp_path, monkeypatch)
    (tmp_path / "c.txt").write_text("not in the set\n")
    assert read_input_text(tmp_path / "c.txt") == "not in the set\n"
    assert (tmp_path / JOURNAL).exists()  # a file outside the set is read as it is
    assert read_input_text(tmp_path / "b.bvh") == "new b\n"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.csv", "b.bvh", "c.txt"]
    assert not (tmp_path / JOURNAL).exists() and not (tmp_path / LOCK).exists()


def test_a_reader_waits_for_the_writer_of_a_set_then_refuses(tmp_path, monkeypatch):
    import fcntl

    from gazeshare._io import JOURNAL, LOCK, read_input_text

    _half_swapped(tmp_path, monkeypatch)
    monkeypatch.setattr(_atomic, "SETTLE_WAIT_S", 0.2)
    (tmp_path / LOCK).write_text("gazeshare run, pid 1 on host\n")
    fd = os.open(tmp_path / LOCK, os.O_RDWR)
    fcntl.flock(fd, fcntl.LOCK_EX)  # a live writer (another open file: flock refuses us)
    try:
        with pytest.raises(InputError) as exc:
            read_input_text(tmp_path / "a.csv")
        line = str(exc.value)
        assert "another gazeshare (gazeshare run, pid 1 on host) is replacing a.csv, b.bvh " \
               "here and has not finished" in line and "\n" not in line
        assert (tmp_path / "b.bvh").read_text() == "old b\n"  # nothing touched
    finally:
        os.close(fd)
    os.unlink(tmp_path / LOCK)  # the writer is gone: the reader completes the set
    assert read_input_text(tmp_path / "a.csv") == "new a\n"
    assert (tmp_path / "b.bvh").read_text() == "new b\n" and not (tmp_path / JOURNAL).exists()


def test_a_set_that_cannot_be_completed_is_refused(tmp_path, monkeypatch, capsys):
    from gazeshare._io import JOURNAL

    _half_swapped(tmp_path, monkeypatch)
    os.unlink(tmp_path / "b.bvh")
    (tmp_path / "b.bvh").mkdir()  # the rename of the rest cannot replace a folder
    (tmp_path / "b.bvh" / "x").write_text("")
    with pytest.raises(InputError) as exc:
        _atomic.finish_set(tmp_path, reading="a.csv")
    assert "was stopped while it replaced a.csv, b.bvh as one set, and the set cannot be " \
           "completed here" in str(exc.value)
    assert (tmp_path / JOURNAL).exists()  # still marked unfinished
    # the command line: one line, exit 1
    assert main(["view", str(tmp_path / "a.csv"), "--seconds", "0.01"]) == 1
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "cannot be completed here" in err


def test_figures_are_one_set(tmp_path, monkeypatch, capsys):
    """`figures` replaces its four PNGs together: stopped after its first rename, the
    journal marks the set, and the next run completes it and replaces it without --force."""
    from gazeshare._io import JOURNAL

    out = tmp_path / "figs"
    assert main(["figures", "-o", str(out)]) == 0
    first = {p.name: p.read_bytes() for p in out.glob("*.png")}
    assert len(first) == 4
    seen = []

    def stop(name, where=None):
        seen.append(name)
        if name == "file in place" and "journal written" in seen:
            raise _Stopped

    monkeypatch.setattr(_atomic, "_step", stop)
    with pytest.raises(_Stopped):
        main(["figures", "-o", str(out), "--params", str(PARAMS)])
    monkeypatch.undo()
    assert (out / JOURNAL).exists()
    changed = [n for n, b in first.items() if (out / n).read_bytes() != b]
    assert len(changed) == 1  # a mix on disk, marked unfinished
    monkeypatch.setattr(_atomic, "RUN_STARTED", time.time() + 1)
    monkeypatch.setattr(_atomic, "_SWEPT", set())
    assert main(["figures", "-o", str(out)]) == 0, capsys.readouterr().err
    assert {p.name: p.read_bytes() for p in out.glob("*.png")} == first
    assert not any(is_temp_name(p.name) for p in out.iterdir())


def test_files_of_a_temporary_folder_are_synced_once_with_it(tmp_path, monkeypatch):
    """``durable=False`` (a file inside a folder that swap_in_dir syncs as a whole) writes
    atomically without an fsync of its own; the default syncs the file and its folder."""
    from gazeshare.model import paper_params, save_params

    synced = []
    real_fsync = os.fsync
    monkeypatch.setattr(os, "fsync", lambda fd: (synced.append(fd), real_fsync(fd))[1])
    atomic_write_bytes(tmp_path / "a.txt", b"one", durable=False)
    save_params(tmp_path / "p.json", paper_params(), overwrite=True, durable=False)
    assert (tmp_path / "a.txt").read_bytes() == b"one" and (tmp_path / "p.json").is_file()
    assert synced == []
    atomic_write_bytes(tmp_path / "a.txt", b"two")
    assert (tmp_path / "a.txt").read_bytes() == b"two" and len(synced) == 2  # file, folder
