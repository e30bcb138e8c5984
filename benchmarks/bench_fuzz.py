"""Malformed inputs through the real command line: one clean line, or a traceback, a hang,
garbage accepted?

Every format gazeshare reads (parameter file, scene, cue log, head-track CSV, sound file,
skeleton map, clocks.json, BVH, Neon/Invisible CSV, Salient360 CSV in both layouts, XDF,
a MATLAB .mat read through a column map, measurement table) gets variants made from real files (``tests/fuzz_inputs.py``: byte, text and JSON
mutations; boundary numbers (subnormals, 1.8e308, ``1_0``, Arabic-Indic and full-width digits,
hex); structure-aware type confusion (a bool, a list, a quoted comma where a number is);
unicode edge cases (a lone surrogate escape, bidi and zero-width marks, NUL, U+2028, a
64 KB line); duplicate column names; declared sizes against the bytes (BVH ``Frames``, XDF
chunk lengths and sample counts); truncation at chunk boundaries; XDF structure faults
(labels beyond channels, equal timestamps, absurd rates); .mat fields of another type
(logical, complex, char, sparse, a matrix, a struct, integers); special files; and outputs that
are the input or a symlink, with the input checked unchanged). Each variant runs ``gazeshare.cli.main.main(argv)`` in a
worker process (its stdout and stderr captured at the file-descriptor level, so a library
printing on its own is seen), with a time limit per command and a memory limit per worker.

    python benchmarks/bench_fuzz.py [--variants 3000] [--seed 0] [--only FORMAT ...]

Prints one row per format: clean refusals (exit 1, one line naming the file), skipped and
counted (cue logs), accepted (a mutation that left a valid file, exit 0), tracebacks,
messy (exit 1 but not one line naming the file), hangs, memory, garbage accepted (exit 0 on
a variant that must be refused). Target: 0 in the last five columns. ``--show N`` lists the
first N failures with their command and output.
"""

from __future__ import annotations

import argparse
import json
import os
import random
import select
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests"))

import fuzz_inputs as fz  # noqa: E402

SHARE = {"params": 120, "scene": 120, "cues": 120, "head-track": 90, "wav": 50,
         "skeleton-map": 90, "clocks": 60, "bvh": 100, "neon-csv": 70, "salient360": 80,
         "xdf": 80, "table": 30, "salient360-dyn": 60, "mat": 90}
LIMIT_S = {"run": 30.0, "import": 60.0, "calibrate": 180.0}
MEMORY_LIMIT_BYTES = 3 << 30

WORKER = r"""
import json, os, resource, sys, traceback
os.environ.setdefault("JAX_PLATFORMS", "cpu")
from gazeshare.cli.main import main
res = os.fdopen(os.dup(1), "w")
for line in sys.stdin:
    job = json.loads(line)
    with open(job["out"], "wb") as out, open(job["err"], "wb") as err:
        sys.stdout.flush(); sys.stderr.flush()
        s1, s2 = os.dup(1), os.dup(2)
        os.dup2(out.fileno(), 1); os.dup2(err.fileno(), 2)
        try:
            os.chdir(job["cwd"])
            rc = main(job["argv"])
        except SystemExit as exc:
            rc = exc.code if isinstance(exc.code, int) else 2
        except BaseException:
            traceback.print_exc()
            rc = None
        finally:
            sys.stdout.flush(); sys.stderr.flush()
            os.dup2(s1, 1); os.dup2(s2, 2); os.close(s1); os.close(s2)
    res.write(json.dumps({"rc": rc}) + "\n"); res.flush()
"""


class Worker:
    def __init__(self):
        self.proc = subprocess.Popen([sys.executable, "-c", WORKER], stdin=subprocess.PIPE,
                                     stdout=subprocess.PIPE, cwd=ROOT, text=True,
                                     start_new_session=True)

    def rss(self) -> int:
        try:
            with open(f"/proc/{self.proc.pid}/status") as fh:
                for line in fh:
                    if line.startswith("VmRSS:"):
                        return int(line.split()[1]) * 1024
        except OSError:
            pass
        return 0

    def run(self, job: dict, limit_s: float):
        """(rc, outcome) where outcome is None, 'hang' or 'memory'."""
        self.proc.stdin.write(json.dumps(job) + "\n")
        self.proc.stdin.flush()
        deadline = time.monotonic() + limit_s
        peak = 0
        while True:
            left = deadline - time.monotonic()
            if left <= 0:
                return None, "hang", peak
            ready, _, _ = select.select([self.proc.stdout], [], [], min(0.05, left))
            peak = max(peak, self.rss())
            if peak > MEMORY_LIMIT_BYTES:
                return None, "memory", peak
            if ready:
                line = self.proc.stdout.readline()
                if not line:  # the worker died (a crash)
                    return None, "crash", peak
                return json.loads(line)["rc"], None, peak

    def kill(self):
        try:
            os.killpg(self.proc.pid, 9)
        except OSError:
            pass
        self.proc.wait()


COLUMNS = ("clean", "skipped", "accepted", "traceback", "messy", "hang", "memory", "garbage")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--variants", type=int, default=3000)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--only", nargs="*", choices=sorted(fz.FORMATS))
    ap.add_argument("--show", type=int, default=10, help="list the first N failures")
    ap.add_argument("--keep", type=Path, help="copy each failing variant's folder here")
    args = ap.parse_args(argv)
    names = args.only or list(fz.FORMATS)
    total = sum(SHARE[n] for n in names)
    counts = {n: max(len(fz.SPECIAL) + 1, round(SHARE[n] * args.variants / total))
              for n in names}
    rng = random.Random(args.seed)
    base = Path(tempfile.mkdtemp(prefix="gazeshare-fuzz-"))
    table = {n: dict.fromkeys(COLUMNS, 0) for n in names}
    failures = []
    worker = Worker()
    peak_all = 0
    t0 = time.monotonic()
    try:
        for name in names:
            fmt = fz.FORMATS[name]
            seeds = fmt.seed(base / "seed-work")
            for i in range(counts[name]):
                work = base / f"{name}-{i}"
                work.mkdir()
                special = fz.SPECIAL[i] if i < len(fz.SPECIAL) else None
                v = fz.make_variant(fmt, work, rng, special=special, seeds=seeds)
                job = {"argv": v.argv, "cwd": str(work), "out": str(work / "_out"),
                       "err": str(work / "_err")}
                rc, trouble, peak = worker.run(job, LIMIT_S[v.argv[0]])
                peak_all = max(peak_all, peak)
                if trouble is not None:
                    worker.kill()
                    worker = Worker()
                    outcome = {"crash": "traceback"}.get(trouble, trouble)
                    err = out = ""
                else:
                    out = (work / "_out").read_text(errors="replace")
                    err = (work / "_err").read_text(errors="replace")
                    outcome = fz.classify(v, rc, err, out, False)
                table[name][outcome] += 1
                if outcome in ("traceback", "messy", "hang", "memory", "garbage"):
                    failures.append((name, v.label, outcome, v.argv, rc, err[-600:]))
                    if args.keep:
                        shutil.copytree(work, args.keep / work.name, dirs_exist_ok=True)
                shutil.rmtree(work, ignore_errors=True)
    finally:
        worker.kill()
        shutil.rmtree(base, ignore_errors=True)
    wall = time.monotonic() - t0
    n = sum(sum(r.values()) for r in table.values())
    print(f"bench_fuzz: {n} variants over {len(names)} formats in {wall:.0f} s "
          f"(seed {args.seed}; worker peak RSS {peak_all / 2**20:.0f} MiB)")
    print()
    print("| format | " + " | ".join(COLUMNS) + " |")
    print("|---|" + "---:|" * len(COLUMNS))
    for name in names:
        print(f"| {name} | " + " | ".join(str(table[name][c]) for c in COLUMNS) + " |")
    print("| **all** | " + " | ".join(str(sum(table[n][c] for n in names)) for c in COLUMNS)
          + " |")
    for name, label, outcome, argv, rc, err in failures[:args.show]:
        print(f"\n[{outcome}] {name}: {label}: rc={rc}: {' '.join(map(repr, argv))}\n{err}")
    bad = sum(table[n][c] for n in names for c in COLUMNS[3:])
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
