"""What the default profile-likelihood intervals cost over Wald intervals, in one process.

Run: ``python benchmarks/bench_profile.py [--sizes 1x300,100x200] [--repeats 3]``. For each
size (subjects x trials; synthetic, 1.5 deg endpoint noise, yaw +-150 deg; one subject is
fitted pooled, several by subject without pooling) ``fit_share`` runs with
``intervals="wald"`` and ``intervals="profile"`` in alternation after one call of each
(compilation), and the best wall and CPU seconds of each are printed with their ratio.
Run it with another checkout's interpreter to compare that code on the same machine in
the same minutes (the ratio is the figure that survives a shared machine).
"""

from __future__ import annotations

import argparse
import os
import time


def _args():
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--sizes", default="1x300,100x200",
                   help="comma list of SUBJECTSxTRIALS (default 1x300,100x200)")
    p.add_argument("--repeats", type=int, default=3, help="timed pairs per size (default 3)")
    return p.parse_args()


def _cohort(n, trials):
    from gazeshare.data_synthetic import NoiseModel, sample_cohort
    from gazeshare.fitting import check_table

    noise = NoiseModel(endpoint_eye_sd_deg=1.5, endpoint_mocap_sd_deg=1.5,
                       eye_drift_sd_deg=0.0, mocap_drift_sd_deg=0.0)
    c = sample_cohort(7, n, trials, endpoints_only=True, yaw_range_deg=(-150.0, 150.0),
                      noise=noise)
    table, info = check_table(c.endpoints, "synthetic", csv=False)
    by = dict(by="pooled") if n == 1 else dict(by="subject", pooling="none")
    return table, dict(info=info, **by)


def _timed(fn):
    wall, cpu = time.perf_counter(), time.process_time()
    fn()
    return time.perf_counter() - wall, time.process_time() - cpu


def main():
    args = _args()
    from gazeshare.fitting import fit_share

    where = os.path.dirname(__import__("gazeshare.fitting").fitting.__file__)
    print(f"# bench_profile: code at {where}, {os.cpu_count()} CPUs, load "
          f"{os.getloadavg()[0]:.1f}, {time.strftime('%Y-%m-%d %H:%M:%S UTC', time.gmtime())}")
    print("| size | Wald s (wall / CPU) | profile s (wall / CPU) | profile / Wald (wall; CPU) |")
    print("|---|---|---|---|")
    for size in args.sizes.split(","):
        n, trials = (int(x) for x in size.split("x"))
        table, kw = _cohort(n, trials)
        best = {}
        for how in ("wald", "profile"):  # the first calls compile
            fit_share(table, intervals=how, **kw)
        for _ in range(args.repeats):
            for how in ("wald", "profile"):
                t = _timed(lambda: fit_share(table, intervals=how, **kw))
                old = best.get(how, (float("inf"),) * 2)
                best[how] = (min(old[0], t[0]), min(old[1], t[1]))
        w, p = best["wald"], best["profile"]
        print(f"| {n} x {trials} | {w[0]:.3f} / {w[1]:.3f} | {p[0]:.3f} / {p[1]:.3f} | "
              f"{p[0] / w[0]:.2f}x; {p[1] / w[1]:.2f}x |", flush=True)
    print(f"# done, load {os.getloadavg()[0]:.1f}")


if __name__ == "__main__":
    main()
