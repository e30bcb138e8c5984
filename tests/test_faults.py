"""Kill every writing verb at every rename of its output writes (fault injection): what is
left is the old set of outputs or the new one, and the next run replaces it without --force
and leaves nothing behind.

A child process runs the verb and dies (``os._exit``, no clean-up) at the k-th of the write
steps that sit at a rename (``gazeshare._io._atomic._step``: just before each rename, once
the ownership record knows the new contents; just after it; the set's journal written and
removed), for k = 1, 2 ... until the verb gets through. The children are forked from a
helper process that has imported gazeshare but started no JAX backend and no thread, so the
fork is safe and each kill costs one run of the verb. The killed run writes other outputs
than the run before it, so the two sets differ; after the kill (and the roll-forward the
next writer does first) the outputs must be one set or the other, never a mix.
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
from gazeshare._io import _atomic, is_temp_name, roll_forward

ROOT = Path(__file__).resolve().parents[1]
CUES = ROOT / "tests" / "data" / "runtime" / "weapon_shop_cues.jsonl"
BVH = sorted((ROOT / "tests" / "data" / "importers" / "bvh").glob("*.bvh"))[0]

ZYGOTE = r"""
import json, os, sys, threading
AT_RENAMES = {"record updated", "journal written", "file in place", "new folder in place",
              "old folder aside", "old folder removed", "journal removed"}
import gazeshare.data_synthetic, gazeshare.fitting, gazeshare.importers, gazeshare.runtime
from gazeshare.cli.main import main
from gazeshare._io import _atomic
assert threading.active_count() == 1  # forking is safe: no thread, no JAX backend yet
for line in sys.stdin:
    k, argv, err_path = json.loads(line)
    pid = os.fork()
    if pid == 0:
        seen = [0]
        def die(name):
            if name not in AT_RENAMES:
                return
            seen[0] += 1
            if seen[0] == k:
                os._exit(9)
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


@pytest.fixture(scope="module")
def zygote(tmp_path_factory):
    # the children share compiled JAX code through a persistent cache (synth's sampling)
    cache = tmp_path_factory.mktemp("jax-cache")
    env = {**os.environ, "JAX_COMPILATION_CACHE_DIR": str(cache),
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
                 "--min-amplitude", "6" if second else "5"],
                [work / "rec.csv", work / "rec.endpoints.csv", work / "rec.import.json"])
    if verb == "calibrate":
        return (["calibrate", str(work / "coh" / "endpoints.csv"), "-o", str(work / "cal"),
                 "--no-figures", "--quiet", "--no-timing",
                 "--by", "subject" if second else "pooled"], [work / "cal"])
    raise AssertionError(verb)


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
    argv = [_verb(verb, work, False)[0], _verb(verb, work, True)[0]]
    outs = _verb(verb, work, False)[1]
    sets = []
    for a in argv:
        assert main(a) == 0
        sets.append(_snapshot(outs))
    assert sets[0] != sets[1]  # the two sets can be told apart
    capsys.readouterr()
    for k in range(1, 60):
        # the outputs are set k % 2 (from the last run); the killed run writes the other
        now, other = k % 2, 1 - k % 2
        code = kill_at(k, argv[other], work.parent / "child.err")
        err = (work.parent / "child.err").read_text()
        assert code in (0, 9), err[-2000:]
        assert "Traceback" not in err, err[-2000:]
        for folder in {Path(p).parent for p in outs}:
            roll_forward(folder)
        assert _snapshot(outs) in (sets[now], sets[other]), (verb, k)
        # the next run (its start after the killed one's) accepts them without --force
        _atomic.RUN_STARTED = time.time() + 1
        _atomic._SWEPT.clear()
        rc = main(argv[other])
        err = capsys.readouterr().err
        assert rc == 0, (verb, k, err)
        assert _leftovers(work) == [], (verb, k)
        if code == 0:  # the verb got through every step: all were tried
            return k
    pytest.fail(f"{verb} wrote with more than 59 steps")


@pytest.mark.parametrize("verb", ["synth", "run", "import"])
def test_killed_at_every_step_leaves_old_or_new(tmp_path, verb, capsys, zygote):
    work = tmp_path / "w"
    work.mkdir()
    assert _kill_at_every_step(work, verb, capsys, zygote) >= 3


@pytest.mark.skipif(not os.environ.get("GAZESHARE_SLOW_FAULTS"), reason="each kill compiles "
                    "a calibration (minutes); GAZESHARE_SLOW_FAULTS=1 runs it. Its writes are "
                    "synth's (a folder swapped in, then the record), tested above")
def test_calibrate_killed_at_every_step_leaves_old_or_new(tmp_path, capsys, zygote):
    work = tmp_path / "w"
    work.mkdir()
    assert main(["synth", "-o", str(work / "coh"), "--subjects", "1", "--trials", "6",
                 "--quiet", "--format", "csv"]) == 0
    assert _kill_at_every_step(work, "calibrate", capsys, zygote) >= 3
