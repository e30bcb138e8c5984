"""The share model the data choose, on synthetic two-target cohorts.

Run: ``nice python benchmarks/bench_eye_range.py [--people 5] [--trials 40] [--torso]
[--null N] [--null-torso N] [--seed 1]``.

1. *Labs like the real one*: ``--people`` subjects, six blocks (A = 20 ... 150 deg, one
   block each, alternating shifts between +-A/2, ``--trials`` per block), eye and head in
   the world (``--torso``: head on torso and torso), from the eye-range model and from the
   paper's; each cohort through :func:`gazeshare.fitting.calibrate` with its defaults. Per
   person: trials recorded and used, the model chosen, the verdict on it and each
   channel's residual scale against the flexible curve's (and the paper fit's, for
   comparison).
2. *False selection*: ``--null`` subjects (``--null-torso`` with the torso) drawn from the
   paper's model, each compared as calibrate compares them
   (:func:`gazeshare.fitting._eye_range_fit.select_all`): the share that chooses the
   eye-range model (target at most 0.05), with its binomial standard error.
"""

from __future__ import annotations

import argparse
import os
import sys
import time

import numpy as np

from gazeshare.data_synthetic import EyeRangePopulation, TwoTargetDesign, sample_two_target
from gazeshare.fitting import _eye_range_fit as E


def _args():
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--people", type=int, default=5)
    p.add_argument("--trials", type=int, default=40, help="trials per block")
    p.add_argument("--torso", action="store_true")
    p.add_argument("--null", type=int, default=40, help="paper-model subjects, eye+head")
    p.add_argument("--null-torso", type=int, default=0, help="paper-model subjects, torso")
    p.add_argument("--seed", type=int, default=1)
    return p.parse_args()


def lab(model, args):
    from gazeshare.fitting import calibrate

    design = TwoTargetDesign(trials_per_block=args.trials, torso=args.torso)
    c = sample_two_target(args.seed, args.people, design, EyeRangePopulation(model=model))
    t0 = time.perf_counter()
    r = calibrate(c.endpoints, by="subject")
    secs = time.perf_counter() - t0
    print(f"\n### Truth: {model} model ({args.people} people, {len(design.amplitudes_deg)} "
          f"blocks of {args.trials}, {'with torso' if args.torso else 'eye + head in the world'}"
          f"; calibrate defaults, {secs:.0f} s)")
    print("| person | trials recorded | used | chosen | verdict (chosen) | eye ratio | "
          "head ratio | torso ratio | paper fit: verdict, eye / head ratio |")
    print("|---|---|---|---|---|---|---|---|---|")
    recorded = c.endpoints.groupby("subject").size()
    for i, u in enumerate(r.ids):
        s = r.selection[i]
        g = E.goodness(r, i)
        gp = r.goodness[i]

        def ratio(gg, ch):
            v = gg["channels"].get(ch)
            return "-" if v is None else f"{v['ratio']:.2f}"

        print(f"| {u} | {recorded[u]} | {int(r.n_trials[i])} | {s.selected} | {g['verdict']} | "
              f"{ratio(g, 'eye_yaw_deg')} | {ratio(g, 'head_yaw_deg')} | "
              f"{ratio(g, 'torso_yaw_deg')} | {gp['verdict']}, {ratio(gp, 'eye_yaw_deg')} / "
              f"{ratio(gp, 'head_yaw_deg')} |", flush=True)
    print("(ratio: the chosen model's robust residual scale over the flexible share curve's, "
          "which takes the start into account; the verdict allows 1 + 0.15 + 1.5/sqrt(n))")


def null_rate(n, torso, args):
    design = TwoTargetDesign(trials_per_block=args.trials, torso=torso)
    c = sample_two_target(1000 + args.seed, n, design, EyeRangePopulation(model="paper"))
    from gazeshare.fitting import check_table

    table, info = check_table(c.endpoints, "null cohort", csv=False)
    t0 = time.perf_counter()
    _, _, sels = E.select_all(table, "subject", list(c.truth), info.fold_torso, info.has_root)
    zs = [s.z for s in sels]
    rate = float(np.mean(np.array(zs) > E.SELECT_Z))
    se = np.sqrt(rate * (1 - rate) / n) if n else float("nan")
    print(f"| paper truth, {args.trials}/block, {'torso' if torso else 'eye+head'} | {n} | "
          f"{rate:.3f} ({se:.3f}) | {np.median(zs):+.2f} | {time.perf_counter() - t0:.0f} |",
          flush=True)


def main():
    args = _args()
    print(f"# bench_eye_range (seed {args.seed}, {os.cpu_count()} CPUs, load "
          f"{os.getloadavg()[0]:.1f} at the start)")
    for model in ("eye_range", "paper"):
        lab(model, args)
    if args.null or args.null_torso:
        print("\n### False selection: the eye-range model chosen on paper-model data "
              "(target <= 0.05)")
        print("| cohort | subjects | chose eye_range (SE) | median z | s |")
        print("|---|---|---|---|---|")
        if args.null:
            null_rate(args.null, False, args)
        if args.null_torso:
            null_rate(args.null_torso, True, args)


if __name__ == "__main__":
    sys.exit(main())
