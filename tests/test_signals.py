"""Ctrl-C (SIGINT) at several instants of every writing verb: one line "interrupted",
exit 130, no traceback, nothing left behind; never a segfault or a silent exit 0.

The command runs as it is installed (``python -m gazeshare``), since the interpreter's own
start and end are part of what an interrupt can hit. The instants: while the modules import,
and while the verb works (a realtime replay; a calibration's fit)."""

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from gazeshare._io import is_temp_name

HERE = Path(__file__).parent
CUES = HERE / "data" / "runtime" / "weapon_shop_cues.jsonl"
BVH = sorted((HERE / "data" / "importers" / "bvh").glob("*.bvh"))[0]


def _argv(verb, work: Path):
    return {
        "synth": ["synth", "-o", str(work / "coh2"), "--subjects", "40", "--trials", "40",
                  "--quiet"],
        "run": ["run", "--cues", str(CUES), "--realtime", "--seconds", "20", "--trace",
                str(work / "t.csv"), "--bvh", str(work / "m.bvh")],
        "import": ["import", str(BVH), "-o", str(work / "rec.csv"), "--quiet"],
        "calibrate": ["calibrate", str(work / "coh" / "recordings.csv"), "-o",
                      str(work / "cal"), "--no-figures", "--quiet", "--timing"],
    }[verb]


@pytest.fixture(scope="module")
def work(tmp_path_factory):
    from gazeshare.cli.main import main

    w = tmp_path_factory.mktemp("sig")
    assert main(["synth", "-o", str(w / "coh"), "--subjects", "1", "--trials", "8",
                 "--quiet", "--format", "csv"]) == 0
    return w


CASES = [("synth", 0.3), ("synth", 2.5), ("run", 3.0), ("import", 0.3), ("calibrate", 0.3),
         ("calibrate", 4.0)]


def test_sigint_at_several_instants_of_each_verb(work):
    procs = []
    for i, (verb, delay) in enumerate(CASES):  # two at a time: the machine has two cores
        w = work / f"{verb}-{i}"
        w.mkdir()
        (w / "coh").symlink_to(work / "coh")
        p = subprocess.Popen([sys.executable, "-m", "gazeshare", *_argv(verb, w)],
                             stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True,
                             env={**os.environ, "JAX_PLATFORMS": "cpu"})
        procs.append((verb, delay, w, p, time.monotonic()))
        if len(procs) % 2 == 0 or i == len(CASES) - 1:
            for verb_, delay_, w_, p_, t0 in procs[-2:] if len(procs) % 2 == 0 else procs[-1:]:
                time.sleep(max(0.0, t0 + delay_ - time.monotonic()))
                p_.send_signal(signal.SIGINT)
            for verb_, delay_, w_, p_, _ in procs[-2:] if len(procs) % 2 == 0 else procs[-1:]:
                p_.wait(timeout=120)
    for verb, delay, w, p, _ in procs:
        err = p.stderr.read()
        lines = [ln for ln in err.splitlines() if ln.strip()]
        # -2: the signal came before the interpreter had started, or after the command had
        # ended (the shell says 130 too)
        assert p.returncode in (130, 0, -2), (verb, delay, p.returncode, err[-1500:])
        assert "Traceback" not in err and "Exception ignored" not in err, (verb, err[-1500:])
        if p.returncode == -2:
            assert not any(": error: " in ln for ln in lines), (verb, delay, err[-1500:])
        elif p.returncode == 130:
            assert lines == [f"gazeshare {verb}: interrupted"], (verb, delay, err[-1500:])
        else:  # it finished before the signal came: a normal run, nothing said
            assert "Traceback" not in err and "Exception ignored" not in err, (verb, err)
        left = [q.name for q in w.rglob("*") if is_temp_name(q.name)
                or q.name == ".gazeshare-lock"]
        assert left == [], (verb, delay, left)
    # the interrupts that came while the verb worked were seen as interrupts
    assert sum(p.returncode == 130 for *_, p, _ in procs) >= 4


def test_ctrl_c_waits_for_the_renames_of_a_set(tmp_path, monkeypatch, capsys):
    """Ctrl-C between the renames of run's trace and BVH: the set is completed first, then
    the command stops ("interrupted", 130) with the new set in place and nothing left."""
    from gazeshare.cli.main import main
    from gazeshare._io import JOURNAL, _atomic

    argv = ["run", "--cues", str(CUES), "--seconds", "1", "--trace", str(tmp_path / "t.csv"),
            "--bvh", str(tmp_path / "m.bvh")]
    sent = []

    def step(name, where=None):
        if name == "file in place" and not sent:  # the first file of the set renamed
            sent.append(name)
            os.kill(os.getpid(), signal.SIGINT)
            time.sleep(0.1)  # the handler has run (held by the renames)

    monkeypatch.setattr(_atomic, "_step", step)
    rc = main(argv)
    err = capsys.readouterr().err
    assert rc == 130 and err.strip().endswith("gazeshare run: interrupted"), err
    assert (tmp_path / "t.csv").is_file() and (tmp_path / "m.bvh").is_file()
    assert not (tmp_path / JOURNAL).exists()
    assert not [p.name for p in tmp_path.iterdir() if is_temp_name(p.name)]
