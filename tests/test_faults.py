"""Kill every writing verb at every rename of its output writes (fault injection): what is
left is the old set of outputs or the new one, a reader of a set of files completes a half
swapped-in set before it reads, and the next run replaces the outputs without --force and
leaves nothing behind.

A child process runs the verb and is killed (SIGKILL, no clean-up) at the k-th of the write
steps that sit at a rename of what others see (``gazeshare._io._atomic._step``: just before
each rename, once the ownership record knows the new contents; just after it; the set's
journal written and removed; not the renames inside a temporary folder), for k = 1, 2 ...
until the verb gets through. The children are forked from a helper process that has
imported gazeshare and JAX but started no JAX backend and no thread, so the fork is safe and
each kill costs one run of the verb; they share compiled code through the command line's
compile cache. The killed run writes other outputs than the run before it, so the two sets
differ: after the kill the outputs are one set or the other, or (killed between the renames
of a set) a set its journal marks as unfinished, which the reader completes.
"""

import hashlib
import json
import os
import subprocess
import sys
import time
from pathlib import Path

import pytest

from gazeshare.cli.main import main
from gazeshare._io import JOURNAL, _atomic, is_temp_name

ROOT = Path(__file__).resolve().parents[1]
CUES = ROOT / "tests" / "data" / "runtime" / "weapon_shop_cues.jsonl"
BVH = sorted((ROOT / "tests" / "data" / "importers" / "bvh").glob("*.bvh"))[0]

ZYGOTE = r"""
import json, os, signal, sys, threading
from pathlib import Path
AT_RENAMES = {"record updated", "journal written", "file in place", "new folder in place",
              "old folder aside", "old folder removed", "journal removed"}
import importlib, pkgutil
import gazeshare.data_synthetic, gazeshare.fitting, gazeshare.importers, gazeshare.runtime
for m in pkgutil.iter_modules(gazeshare.fitting.__path__):  # JAX too (no thread starts)
    importlib.import_module("gazeshare.fitting." + m.name)
from gazeshare.cli.main import main
from gazeshare._io import _atomic, is_temp_name
assert threading.active_count() == 1  # forking is safe: no thread, no JAX backend yet
for line in sys.stdin:
    k, argv, err_path = json.loads(line)
    pid = os.fork()
    if pid == 0:
        seen = [0]
        def die(name, where=None):
            # a rename inside a temporary folder (calibrate's files in the folder it swaps
            # in) is no step of the outputs: nobody sees it
            if name not in AT_RENAMES or any(map(is_temp_name, Path(where).parts)):
                return
            seen[0] += 1
            if seen[0] == k:
                os.kill(os.getpid(), signal.SIGKILL)
        _atomic._step = die
        err = os.open(err_path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC)
        os.dup2(err, 2)
        os.dup2(os.open(os.devnull, os.O_WRONLY), 1)
        try:
            rc = main(argv)
        finally:
            sys.stderr.flush()
        os._exit(rc)
    _, status = os.waitpid(pid, 0)
    print(os.waitstatus_to_exitcode(status), flush=True)
"""
KILLED = -9  # the child's exit code: killed by SIGKILL


@pytest.fixture(scope="module")
def zygote(tmp_path_factory):
    # the children share compiled JAX code with each other and with this process through
    # the compile cache the command line uses (synth's sampling, calibrate's solvers)
    from gazeshare.fitting._api import enable_compile_cache

    cache = enable_compile_cache() or tmp_path_factory.mktemp("jax-cache")
    env = {**os.environ, "GAZESHARE_CACHE_DIR": str(cache),
           "JAX_COMPILATION_CACHE_DIR": str(cache),
           "JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS": "0",
           "JAX_PERSISTENT_CACHE_MIN_ENTRY_SIZE_BYTES": "0"}
    proc = subprocess.Popen([sys.executable, "-c", ZYGOTE], stdin=subprocess.PIPE,
                            stdout=subprocess.PIPE, text=True, env=env)

    def kill_at(k, argv, err_path):
        proc.stdin.write(json.dumps([k, argv, str(err_path)]) + "\n")
        proc.stdin.flush()
        line = proc.stdout.readline()
        assert line, "the fork helper died"
        return int(line)
    yield kill_at
    proc.stdin.close()
    proc.wait(timeout=30)


def _verb(verb, work: Path, second: bool):
    """(argv, output paths) of a verb; ``second``: the run whose outputs differ."""
    if verb == "synth":
        out = work / "coh"
        return (["synth", "-o", str(out), "--subjects", "1", "--trials", "3", "--quiet",
                 "--format", "csv", "--seed", "2" if second else "1"], [out])
    if verb == "run":
        return (["run", "--cues", str(CUES), "--seconds", "3" if second else "2", "--trace",
                 str(work / "t.csv"), "--bvh", str(work / "m.bvh")],
                [work / "t.csv", work / "m.bvh"])
    if verb == "import":
        return (["import", str(BVH), "-o", str(work / "rec.csv"), "--quiet",
                 "--subject", "b" if second else "a"],  # all three files differ
                [work / "rec.csv", work / "rec.endpoints.csv", work / "rec.import.json"])
    if verb == "calibrate":
        # the cheapest fit (its writes are those of any calibration)
        return (["calibrate", str(work / "coh" / "endpoints.csv"), "-o", str(work / "cal"),
                 "--no-figures", "--quiet", "--no-timing", "--share-model", "paper",
                 "--by", "subject" if second else "pooled"], [work / "cal"])
    raise AssertionError(verb)


def _read(verb, work: Path, capsys):
    """A gazeshare command that reads the verb's outputs (from another folder, so that it
    does not write there); None for a verb whose output is one folder, swapped in whole."""
    if verb == "import":  # calibrate reads the endpoints (this recording has no usable
        # trial: it refuses after reading them, one line)
        rc = main(["calibrate", str(work / "rec.endpoints.csv"), "-o",
                   str(work.parent / "elsewhere" / "cal"), "--quiet", "--no-figures"])
        assert rc == 1 and "no trial left to calibrate" in capsys.readouterr().err
    elif verb == "run":
        rc = main(["view", str(work / "t.csv"), str(work / "m.bvh"), "--serve",
                   "127.0.0.1:0", "--seconds", "0.01"])
        assert rc == 0, capsys.readouterr().err
    else:
        return None
    return True

def _snapshot(paths):
    """Which outputs are there: their hashes (a calibration folder, whose files carry the
    time they were written: its file names and level)."""
    cal = paths[0] / "calibration.json"
    if cal.is_file():
        names = sorted(str(f.relative_to(paths[0])) for f in paths[0].rglob("*"))
        return names, json.loads(cal.read_text())["level"]
    out = {}
    for p in paths:
        files = sorted(p.rglob("*")) if p.is_dir() else [p]
        for f in files:
            if f.is_file() and not is_temp_name(f.name):
                out[str(f)] = hashlib.sha256(f.read_bytes()).hexdigest()
    return out


def _leftovers(work: Path):
    return sorted(p.name for p in work.rglob("*") if is_temp_name(p.name)
                  or p.name == ".gazeshare-lock")


def _kill_at_every_step(work, verb, capsys, kill_at):
    """Kill the verb at its k-th rename step for k = 1, 2 ...; after each kill, a reader of
    the outputs (if the verb writes several files as one set) sees the old set or the new
    one, and so does the next run, which replaces them without --force. Returns (the
    number of steps, how many kills left a set half swapped in)."""
    argv = [_verb(verb, work, False)[0], _verb(verb, work, True)[0]]
    outs = _verb(verb, work, False)[1]
    sets = []
    for a in argv:
        assert main(a) == 0
        sets.append(_snapshot(outs))
    assert sets[0] != sets[1]  # the two sets can be told apart
    capsys.readouterr()
    half = 0
    for k in range(1, 60):
        # the outputs are set k % 2 (from the last run); the killed run writes the other
        now, other = k % 2, 1 - k % 2
        code = kill_at(k, argv[other], work.parent / "child.err")
        err = (work.parent / "child.err").read_text()
        assert code in (0, KILLED), err[-2000:]
        assert "Traceback" not in err, err[-2000:]
        if _snapshot(outs) not in (sets[now], sets[other]):
            half += 1  # the kill fell inside the set's renames: the journal marks it
            assert (work / JOURNAL).exists(), (verb, k)
        if _read(verb, work, capsys):  # the reader finishes the swap before it reads
            assert not (work / JOURNAL).exists(), (verb, k)
            assert _snapshot(outs) in (sets[now], sets[other]), (verb, k)
        # the next run (its start after the killed one's) accepts them without --force
        _atomic.RUN_STARTED = time.time() + 1
        _atomic._SWEPT.clear()
        rc = main(argv[other])
        err = capsys.readouterr().err
        assert rc == 0, (verb, k, err)
        assert _snapshot(outs) == sets[other], (verb, k)
        assert _leftovers(work) == [], (verb, k)
        if code == 0:  # the verb got through every step: all were tried
            return k, half
    pytest.fail(f"{verb} wrote with more than 59 steps")


@pytest.mark.parametrize("verb", ["synth", "run", "import"])
def test_killed_at_every_step_leaves_old_or_new(tmp_path, verb, capsys, zygote):
    work = tmp_path / "w"
    work.mkdir()
    steps, half = _kill_at_every_step(work, verb, capsys, zygote)
    assert steps >= 3
    # a set of files (run's trace and BVH, import's three) was left half swapped in by the
    # kills between its renames, and its reader completed it
    assert half == (0 if verb == "synth" else len(_verb(verb, work, False)[1]) - 1)


def test_calibrate_killed_at_every_step_leaves_old_or_new(tmp_path, capsys, zygote):
    work = tmp_path / "w"
    work.mkdir()
    assert main(["synth", "-o", str(work / "coh"), "--subjects", "1", "--trials", "6",
                 "--quiet", "--format", "csv"]) == 0
    assert _kill_at_every_step(work, "calibrate", capsys, zygote)[0] >= 3
