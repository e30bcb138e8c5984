"""A small study end to end: ``gazeshare calibrate`` against the plain scipy script.

Run: ``python benchmarks/bench_small_study.py [--runs N] [--subjects S] [--trials T]``.

One run measures, on the same table (``gazeshare synth``: S subjects x T trials,
endpoint CSV; default 8 x 300):

1. the first ``gazeshare calibrate`` on a fresh install: an empty cache folder
   (``GAZESHARE_CACHE_DIR``) and an empty matplotlib config folder (``MPLCONFIGDIR``:
   its font cache is built on the first figure), report and figures included;
2. whole processes in turn, A B A B ...: A = ``gazeshare calibrate`` with report
   and figures (warm cache: the second run onwards), B =
   ``benchmarks/scipy_share_fit.py`` (the script a user would write: pandas +
   scipy.optimize.least_squares per subject, parameters to a CSV). Each run's
   wall time and CPU seconds (user + sys, from the operating system's accounting
   of the finished child) are recorded; the medians and the median of the paired
   ratios A/B are printed (pairs taken in turn, so a drift in the machine's speed
   hits both). C, in the same turns: ``python -c "import jax, pandas"``, the imports
   alone that ``calibrate`` cannot do without (its floor with JAX: no table read, no
   solve, no figure), so the ratio C/B says how close to the scipy script any JAX
   program can come here.

Bytecode: the README's install (``pip install -e .``) byte-compiles every dependency
it installs (pip's default), and Python writes the ``.pyc`` of gazeshare's own modules
on their first import. By default (``--bytecode install``) the children reproduce that
in a folder of their own (``PYTHONPYCACHEPREFIX`` under the temporary folder, so the
venv's ``__pycache__`` and an inherited ``PYTHONDONTWRITEBYTECODE`` play no part):
before the first run ``python -m compileall`` compiles the standard library and
site-packages into it (the install step, timed apart, not counted); gazeshare's own
modules are compiled by the first run. ``--bytecode none`` runs every child with
``PYTHONDONTWRITEBYTECODE=1`` and no prefix: whatever bytecode the environment holds,
nothing written (how the figures before 2026-12-18 were measured, on a venv installed
by uv, which does not byte-compile: every run compiled the dependencies' sources).

Targets: first run <= 15 s; warm calibrate <= 3x the scipy script, the floor (importing JAX
and pandas) printed beside it.
"""

from __future__ import annotations

import argparse
import os
import resource
import statistics
import subprocess
import sysconfig
import sys
import tempfile
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent


def _args():
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--runs", type=int, default=7, help="counted pairs (default 7)")
    p.add_argument("--subjects", type=int, default=8)
    p.add_argument("--trials", type=int, default=300)
    p.add_argument("--bytecode", choices=("install", "none"), default="install",
                   help="install: dependencies byte-compiled as pip installs them (default); "
                   "none: no bytecode written or read from a prefix (PYTHONDONTWRITEBYTECODE=1)")
    return p.parse_args()


def child_env(tmp: Path, bytecode: str) -> tuple[dict, float]:
    """The children's environment and the seconds the install-time compile took."""
    env = dict(os.environ)
    if bytecode == "none":
        env["PYTHONDONTWRITEBYTECODE"] = "1"
        env.pop("PYTHONPYCACHEPREFIX", None)
        return env, 0.0
    env.pop("PYTHONDONTWRITEBYTECODE", None)
    env["PYTHONPYCACHEPREFIX"] = str(tmp / "pycache")
    roots = sorted({sysconfig.get_paths()[k] for k in ("stdlib", "purelib", "platlib")})
    t = time.perf_counter()
    subprocess.run([sys.executable, "-m", "compileall", "-q", "-j", "0", *roots], env=env,
                   stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)  # some test files
    return env, time.perf_counter() - t  # of packages do not compile: as with pip


def timed(cmd, env=None):
    """(wall s, cpu s) of one whole child process."""
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    t = time.perf_counter()
    out = subprocess.run(cmd, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                         text=True)
    wall = time.perf_counter() - t
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    if out.returncode != 0:
        sys.exit(f"{' '.join(map(str, cmd))} failed:\n{out.stderr[-2000:]}")
    cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    return wall, cpu


def main():
    args = _args()
    gz = [sys.executable, "-m", "gazeshare"]
    load0 = os.getloadavg()
    with tempfile.TemporaryDirectory(prefix="bench_small_") as tmp:
        tmp = Path(tmp)
        base, install_s = child_env(tmp, args.bytecode)
        subprocess.run(gz + ["synth", "-o", str(tmp / "cohort"), "--subjects",
                             str(args.subjects), "--trials", str(args.trials), "--endpoints",
                             "--format", "csv", "--no-lab-formats", "--quiet"], check=True,
                       env=dict(base, PYTHONPYCACHEPREFIX=str(tmp / "synth_pycache"))
                       if args.bytecode == "install" else base)
        table = tmp / "cohort" / "endpoints.csv"
        # a fresh install: no compile cache and no matplotlib font cache yet (both
        # fill on the first run)
        env = dict(base, GAZESHARE_CACHE_DIR=str(tmp / "cache"),
                   MPLCONFIGDIR=str(tmp / "mplconfig"))
        a_cmd = gz + ["calibrate", str(table), "-o", str(tmp / "calibration"), "--quiet",
                      "--force"]
        b_cmd = [sys.executable, str(HERE / "scipy_share_fit.py"), str(table),
                 str(tmp / "scipy_fit.csv")]
        first = timed(a_cmd, env)
        second = timed(a_cmd, env)
        c_cmd = [sys.executable, "-c", "import jax, pandas"]
        timed(b_cmd, base)  # warm-up: the OS file cache holds scipy's files too
        timed(c_cmd, base)
        rows, floor = [], []
        for _ in range(args.runs):
            rows.append((timed(a_cmd, env), timed(b_cmd, base)))
            floor.append(timed(c_cmd, base))
        figures = sorted(p.name for p in (tmp / "calibration" / "figures").iterdir())
    load1 = os.getloadavg()

    med = statistics.median
    a_wall = [a[0] for a, _ in rows]
    b_wall = [b[0] for _, b in rows]
    a_cpu = [a[1] for a, _ in rows]
    b_cpu = [b[1] for _, b in rows]
    r_wall = [a / b for a, b in zip(a_wall, b_wall)]
    r_cpu = [a / b for a, b in zip(a_cpu, b_cpu)]
    print(f"# bench_small_study: {args.subjects} subjects x {args.trials} trials from CSV, "
          f"{os.cpu_count()} CPUs, load average {load0[0]:.2f} {load0[1]:.2f} {load0[2]:.2f} "
          f"before, {load1[0]:.2f} {load1[1]:.2f} {load1[2]:.2f} after")
    if args.bytecode == "install":
        print(f"bytecode: standard library and site-packages compiled at 'install' "
              f"({install_s:.1f} s, not counted); gazeshare's own by the first run")
    else:
        print("bytecode: none written (PYTHONDONTWRITEBYTECODE=1), none read from a prefix")
    print(f"calibrate writes report.md, parameter files, tables and figures: {', '.join(figures)}")
    print("| case | wall s (median) | CPU s (median) | target |")
    print("|---|---|---|---|")
    print(f"| calibrate, fresh install (empty cache) | {first[0]:.2f} | {first[1]:.2f} | "
          "wall <= 15 |")
    print(f"| calibrate, second run | {second[0]:.2f} | {second[1]:.2f} | |")
    print(f"| calibrate, warm ({args.runs} runs) | {med(a_wall):.2f} "
          f"({min(a_wall):.2f}-{max(a_wall):.2f}) | {med(a_cpu):.2f} | |")
    print(f"| scipy script ({args.runs} runs) | {med(b_wall):.2f} "
          f"({min(b_wall):.2f}-{max(b_wall):.2f}) | {med(b_cpu):.2f} | |")
    c_wall = [c[0] for c in floor]
    print(f"| floor: python -c 'import jax, pandas' ({args.runs} runs) | {med(c_wall):.2f} "
          f"({min(c_wall):.2f}-{max(c_wall):.2f}) | {med(c[1] for c in floor):.2f} | |")
    print(f"| **paired ratio calibrate / scipy, wall** | {med(r_wall):.2f} "
          f"({min(r_wall):.2f}-{max(r_wall):.2f}) | | <= 3 |")
    print(f"| paired ratio calibrate / scipy, CPU | | {med(r_cpu):.2f} "
          f"({min(r_cpu):.2f}-{max(r_cpu):.2f}) | |")
    r_floor = [c / b for c, b in zip(c_wall, b_wall)]
    print(f"| paired ratio floor (JAX + pandas imports) / scipy, wall | {med(r_floor):.2f} "
          f"({min(r_floor):.2f}-{max(r_floor):.2f}) | | |")


if __name__ == "__main__":
    sys.exit(main())
