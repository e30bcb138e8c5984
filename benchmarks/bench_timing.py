"""Timing intervals against the truth, and the timing fit's time, on synthetic cohorts.

Run: ``nice python benchmarks/bench_timing.py [--subjects 48] [--cells default,40,noise2]
[--seed 11]``.

Each cell is a ``gazeshare synth`` cohort (recordings at 120 Hz unless the cell says
otherwise), calibrated by :func:`gazeshare.fitting.calibrate` with its defaults. Per
timing field: the units whose field is identified, the share of their 95% intervals that
cover the truth (target 0.92-0.98), the mean and SD of ``z = (fit - truth) / SE`` (0 and 1
when the standard errors are right), and the timing fit's wall time (a second fit of the
same units, compiled).

Cells: ``default`` (80 trials), ``40`` (40 trials), ``200`` (200 trials), ``noise2``
(every noise level doubled), ``60hz`` (recordings at 60 Hz).

Two-target cells (:func:`gazeshare.data_synthetic.sample_two_target` with its time courses
at 200 Hz, six blocks of 40 shifts, every shift from where the last one ended, drawn from
the eye-range model; the truth's timing drawn around the synthetic population's):
``2t`` (eye and head in the world, a seated subject whose trunk does not turn), ``2t-torso``
(head on torso and torso measured, the trunk turning), ``2t-trunk`` (the head in the world
while the trunk turns: the head's timing then absorbs the torso's, and this cell measures
by how much), ``2t-paper`` (as ``2t-torso``, drawn from the paper's model: the units the
data leave with it are timed against it, from their starts).
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import pandas as pd

CELLS = {"default": [], "40": ["--trials", "40"], "200": ["--trials", "200"],
         "noise2": ["--noise-scale", "2"], "60hz": ["--rate", "60"]}
TWO_TARGET = {"2t": dict(torso=False), "2t-torso": dict(torso=True),
              "2t-trunk": dict(torso=False, trunk_turns=True),
              "2t-paper": dict(torso=True, model="paper")}


def _args():
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--subjects", type=int, default=48)
    p.add_argument("--cells", default="default,40,noise2")
    p.add_argument("--seed", type=int, default=11)
    return p.parse_args()


def _cohort(folder: Path, cell: str, subjects: int, seed: int):
    extra = CELLS[cell]
    trials = [] if "--trials" in extra else ["--trials", "80"]
    subprocess.run([sys.executable, "-m", "gazeshare", "synth", "-o", str(folder),
                    "--subjects", str(subjects), "--seed", str(seed), "--quiet",
                    "--no-lab-formats", "--format", "parquet", *trials, *extra], check=True)


def _two_target(cell: str, subjects: int, seed: int):
    """``(calibration, truth table)`` of a two-target cell, fitted in this process."""
    from gazeshare.data_synthetic import EyeRangePopulation, TwoTargetDesign, sample_two_target
    from gazeshare.fitting import TIMING_FIELDS, calibrate

    spec = dict(TWO_TARGET[cell])
    population = EyeRangePopulation(model=spec.pop("model", "eye_range"))
    cohort = sample_two_target(seed, subjects, TwoTargetDesign(**spec), population,
                               recordings=True)
    truth = pd.DataFrame([{"subject": u, **{f: getattr(p.transition, f)
                                            for f in TIMING_FIELDS}}
                          for u, p in cohort.truth.items()])
    calib = calibrate(cohort.recordings)
    chosen = [s.selected for s in calib.selection]
    print(f"\n{cell}: share model chosen: "
          + ", ".join(f"{m} {chosen.count(m)}" for m in sorted(set(chosen))))
    return calib, truth


def _rows(timing, truth):
    from gazeshare.fitting import TIMING_FIELDS

    tr = truth.set_index("subject").loc[[str(u) for u in timing.ids]]
    rows = []
    for k, f in enumerate(TIMING_FIELDS):
        ok = timing.identified[:, k]
        t = tr[f].to_numpy(float)[ok]
        z = (timing.values[ok, k] - t) / timing.std[ok, k]
        cover = (timing.ci_low[ok, k] <= t) & (t <= timing.ci_high[ok, k])
        rows.append({"field": f, "identified": int(ok.sum()),
                     "coverage": float(cover.mean()) if ok.any() else float("nan"),
                     "mean z": float(np.mean(z)) if ok.any() else float("nan"),
                     "SD z": float(np.std(z, ddof=1)) if ok.sum() > 1 else float("nan")})
    return pd.DataFrame(rows)


def main() -> int:
    from gazeshare.fitting import calibrate
    from gazeshare.fitting._timing import fit_timing

    args = _args()
    for cell in args.cells.split(","):
        if cell in TWO_TARGET:
            calib, truth = _two_target(cell, args.subjects, args.seed)
            t0 = time.perf_counter()
            fit_timing(calib.share, calib.recordings, selection=calib.selection)
            secs = time.perf_counter() - t0
        else:
            with tempfile.TemporaryDirectory() as tmp:
                folder = Path(tmp) / "cohort"
                _cohort(folder, cell, args.subjects, args.seed)
                calib = calibrate([folder])
                t0 = time.perf_counter()
                fit_timing(calib.share, calib.recordings)
                secs = time.perf_counter() - t0
                truth = pd.read_csv(folder / "truth" / "cohort.csv")
        table = _rows(calib.timing, truth)
        inside = table["coverage"].between(0.92, 0.98)
        print(f"\n### cell {cell}: {args.subjects} subjects, seed {args.seed}; timing fit "
              f"{secs:.1f} s ({1000 * secs / args.subjects:.0f} ms a unit, compiled), "
              f"{int(calib.timing.n_trials.min())}-{int(calib.timing.n_trials.max())} trials "
              "a unit")
        print("| field | identified | coverage | mean z | SD z |")
        print("|---|---|---|---|---|")
        for r, ok in zip(table.itertuples(index=False), inside):
            print(f"| {r.field} | {r.identified} | {r.coverage:.3f}{'' if ok else '*'} | "
                  f"{r._3:+.2f} | {r._4:.2f} |")
        covered = (table["coverage"] * table["identified"]).sum()
        print(f"intervals covering: {covered:.0f} of {table['identified'].sum()} "
              f"({covered / table['identified'].sum():.3f}); * outside 0.92-0.98")
    return 0


if __name__ == "__main__":
    sys.exit(main())
