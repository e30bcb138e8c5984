"""Calibration benchmarks: accuracy, interval coverage, speed, and the baselines.

Run: ``python benchmarks/bench_fitting.py [--quick] [--x64]``. Everything is
measured in this one run on the same data and printed as tables:

1. accuracy on synthetic cohorts (gazeshare.data_synthetic, endpoint noise
   1.5 deg on every channel, 300 trials per subject over +-150 deg yaw):
   median absolute breakpoint and weight errors, 95% interval coverage;
2. speed after compilation: one subject, and 1,000 subjects x 200 trials in
   one batched solve (chunks of units, one compile); compile time
   separately; the solver (optimistix.least_squares with ShareLM,
   fitting/_optx_lm.py) against the hand-written Levenberg-Marquardt loop it
   replaced (benchmarks/_old_lm.py, kept here only for this comparison) on the
   same 1,000 subjects: convergence, accuracy, agreement and seconds (best of
   alternating runs, with profile intervals, the default, and with Wald intervals
   only; skipped with --quick; ``--speed-only`` runs just this comparison,
   ``--speed-subjects`` sets its size);
3. baselines on the same subjects: scipy.optimize.least_squares looping over
   subjects on the same (exact) model with the same Huber loss, and pwlf
   fitting each component's share curve on its own (breakpoints only);
4. timing: latencies from recordings;
5. devices: 10,000 subjects x 200 trials on 1 and 2 JAX devices (host devices in
   subprocesses; ``--devices-only`` runs just this section), with the speed-up and
   whether the fits are identical;
6. end to end (``--end-to-end N``; ``--end-to-end-only`` runs just this section): N
   subjects x 200 trials written to one CSV, ``gazeshare calibrate`` on it (defaults:
   profile intervals, the model selection, report; ``--no-figures``) as whole processes,
   a first run at this unit count and a repeat, beside the plain scipy script
   (``benchmarks/scipy_share_fit.py``: pandas + ``least_squares`` per subject) and the
   scipy loop of section 3 on the same CSV, from one start and from three (the best
   kept: the baseline issue 26 names).

Targets (issue 4): breakpoints <= 0.5 deg, alpha/beta <= 0.02, coverage
90-98%, one subject <= 50 ms, 1,000 x 200 <= 5 s, compile <= 20 s, scipy
>= 10x slower and not more accurate, pwlf less accurate on breakpoints,
latencies within 10 ms. The speed targets and the scipy ratio are for the fit with its
Gauss-Newton covariance (``intervals="wald"``, an estimate as scipy's is); the default
profile-likelihood intervals, about 10x the fit's time, are printed beside them.
"""

from __future__ import annotations

import argparse
import os
import sys
import time


def _args():
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--quick", action="store_true", help="smaller sizes (a smoke run)")
    p.add_argument("--x64", action="store_true", help="float64 (default: JAX's float32)")
    p.add_argument("--no-devices", action="store_true",
                   help="skip section 5 (the 1- and 2-device subprocess runs)")
    p.add_argument("--devices-only", action="store_true",
                   help="only section 5 (10,000 subjects x 200 trials on 1 and 2 devices)")
    p.add_argument("--speed-only", action="store_true",
                   help="only section 2's solver comparison: the optimistix build against the "
                        "hand-written loop on --speed-subjects x 200 trials, with profile "
                        "intervals and Wald only, in alternating pairs")
    p.add_argument("--speed-subjects", type=int, default=1000, metavar="S",
                   help="subjects of section 2's solver comparison (default 1000)")
    p.add_argument("--pairs", type=int, default=2, metavar="P",
                   help="alternating (loop, optimistix) timed pairs after the first calls "
                        "(default 2)")
    p.add_argument("--end-to-end", type=int, default=0, metavar="N",
                   help="section 6 with N subjects x 200 trials (default 0: skipped)")
    p.add_argument("--end-to-end-only", action="store_true", help="only section 6")
    p.add_argument("--scale-child", type=int, default=0, metavar="N", help=argparse.SUPPRESS)
    p.add_argument("--scale-subjects", type=int, default=10000, metavar="S",
                   help="subjects of section 5 (default 10000)")
    p.add_argument("--scale-repeats", type=int, default=2, metavar="R",
                   help="timed fits after the first in section 5 (best of R; default 2)")
    return p.parse_args()


ARGS = _args() if __name__ == "__main__" else None
if ARGS is not None and ARGS.x64:
    os.environ["JAX_ENABLE_X64"] = "1"
if ARGS is not None and ARGS.scale_child:  # section 5's child: N host devices (before JAX)
    os.environ["XLA_FLAGS"] = (os.environ.get("XLA_FLAGS", "") + " --xla_force_host_platform_"
                               f"device_count={ARGS.scale_child}").strip()

import numpy as np  # noqa: E402

from gazeshare.data_synthetic import NoiseModel, sample_cohort  # noqa: E402
from gazeshare.fitting import CHANNELS, check_table, fit_share  # noqa: E402
from gazeshare.model import ShareParams, share_angles  # noqa: E402
from _truth import truth_matrix  # noqa: E402  (benchmarks/ is on sys.path)

NOISE = NoiseModel(endpoint_eye_sd_deg=1.5, endpoint_mocap_sd_deg=1.5, eye_drift_sd_deg=0.0,
                   mocap_drift_sd_deg=0.0)


def cohort_table(seed, n_subjects, n_trials):
    c = sample_cohort(seed, n_subjects, n_trials, endpoints_only=True,
                      yaw_range_deg=(-150.0, 150.0), noise=NOISE)
    clean, info = check_table(c.endpoints, "synthetic", csv=False)
    return c, clean, info


def timed(fn, repeat=1):
    best = np.inf
    out = None
    for _ in range(repeat):
        t = time.perf_counter()
        out = fn()
        best = min(best, time.perf_counter() - t)
    return out, best


# ---------------------------------------------------------------------------
# Baselines.

def _exact(th, yaw, pitch, imp):
    sp = ShareParams(tuple(th[:4]), (th[4], th[5]), th[6], th[7])
    a = share_angles(yaw, pitch, sp, importance=imp)
    return np.stack([getattr(a, c) for c in CHANNELS], axis=-1)


SCIPY_STARTS = np.array([[15.0, 30.0, 50.0, 130.0, 10.0, 20.0, 0.95, 0.95],
                         [10.0, 20.0, 40.0, 110.0, 7.0, 15.0, 0.8, 0.8],
                         [22.0, 40.0, 65.0, 150.0, 14.0, 28.0, 0.95, 0.7]])
"""The scipy loop's starts: the paper's values; with ``starts=3`` (the baseline issue 26
names: "3 starts, no interval"), two more, lower and higher, and the best of the three."""


def scipy_fit(df_subject, sigma, starts=1):
    """scipy.optimize.least_squares on the same model, loss and channel weights, from the
    first ``starts`` of :data:`SCIPY_STARTS` (the lowest cost kept)."""
    from scipy.optimize import least_squares

    yaw = df_subject["target_yaw_deg"].to_numpy()
    pitch = df_subject["target_pitch_deg"].to_numpy()
    imp = df_subject["importance_scale"].to_numpy()
    obs = df_subject[list(CHANNELS)].to_numpy(dtype=float)
    ok = np.isfinite(obs)
    obs0 = np.where(ok, obs, 0.0)

    def resid(th):
        d = (_exact(th, yaw, pitch, imp) - obs0) * ok
        d = d - d.sum(0) / np.maximum(ok.sum(0), 1) * ok  # same offset projection
        return (d / sigma).ravel()

    lo = np.array([0.5, 1.5, 2.5, 3.5, 0.5, 1.5, -0.05, -0.05])
    hi = np.array([60.0, 90.0, 120.0, 180.0, 45.0, 60.0, 1.05, 1.05])
    sol = min((least_squares(resid, x0, bounds=(lo, hi), loss="huber", f_scale=2.5,
                             x_scale="jac") for x0 in SCIPY_STARTS[:starts]),
              key=lambda r: r.cost)
    th = sol.x.copy()
    th[6:] = np.clip(th[6:], 0, 1)
    return th


def pwlf_fit(df_subject):
    """pwlf on each share curve separately: eye/A (b1, b2, c1, c2) and torso/A (b3, b4)."""
    import pwlf

    yaw = df_subject["target_yaw_deg"].to_numpy()
    pitch = df_subject["target_pitch_deg"].to_numpy()
    out = np.full(6, np.nan)

    def breaks(x, y, n_seg, lo, hi):
        m = np.isfinite(y) & (x > lo) & (x < hi)
        model = pwlf.PiecewiseLinFit(x[m], y[m], seed=0)
        b = model.fit(n_seg)
        return np.sort(b[1:-1])

    ay = np.abs(yaw)
    ap = np.abs(pitch)
    with np.errstate(all="ignore"):
        eye_ratio = df_subject["eye_yaw_deg"].to_numpy() / yaw
        torso_ratio = df_subject["torso_yaw_deg"].to_numpy() / yaw
        eye_p_ratio = df_subject["eye_pitch_deg"].to_numpy() / pitch
    out[0:2] = breaks(ay, eye_ratio, 3, 3.0, 80.0)
    # torso share: 0 below b3, rising to b4; beyond b4 the root takes the rest
    out[2:4] = breaks(ay, torso_ratio, 3, 10.0, 180.0)
    out[4:6] = breaks(ap, eye_p_ratio, 3, 2.0, 60.0)
    return out


# ---------------------------------------------------------------------------

def scale_child(n_subjects):
    """Section 5 in a child process: one fit of ``n_subjects`` x 200 trials on every device."""
    import hashlib
    import json

    import jax

    load0 = os.getloadavg()[0]
    t = time.perf_counter()
    c, table, info = cohort_table(7, n_subjects, 200)
    draw = time.perf_counter() - t
    t, cpu = time.perf_counter(), time.process_time()
    fit_share(table, info=info, by="subject", pooling="none")
    first = time.perf_counter() - t
    first_cpu = time.process_time() - cpu
    cpus = []

    def fit():
        c0 = time.process_time()
        out = fit_share(table, info=info, by="subject", pooling="none")
        cpus.append(time.process_time() - c0)
        return out

    r, best = timed(fit, max(ARGS.scale_repeats, 1))
    err = np.abs(r.theta - truth_matrix(c, r.ids))
    print(json.dumps({"devices": len(jax.devices()), "first": first, "fit": best,
                      "first_cpu": first_cpu, "fit_cpu": min(cpus), "draw": draw,
                      "load": [load0, os.getloadavg()[0]],
                      "theta_sha": hashlib.sha256(np.ascontiguousarray(r.theta).tobytes())
                      .hexdigest()[:16], "bp_err": float(np.median(err[:, :6])),
                      "converged": float(r.converged.mean())}))


def devices_section(n_subjects):
    """5. The same population fit on 1 and 2 devices (subprocesses: host devices)."""
    import json
    import subprocess

    rows = []
    for n in (1, 2):
        cmd = [sys.executable, __file__, "--scale-child", str(n), "--scale-subjects",
               str(n_subjects), "--scale-repeats", str(ARGS.scale_repeats)] + (
            ["--x64"] if ARGS.x64 else [])
        out = subprocess.run(cmd, capture_output=True, text=True, check=True,
                             env=dict(os.environ, GAZESHARE_CACHE_DIR="off"))
        rows.append(json.loads(out.stdout.strip().splitlines()[-1]))
    one, two = rows
    print(f"\n## 5. Devices: {n_subjects} subjects x 200 trials, the unit axis sharded over "
          f"every JAX device (host devices: XLA_FLAGS=--xla_force_host_platform_device_count; "
          f"{os.cpu_count()} CPUs, load {os.getloadavg()[0]:.1f})")
    print("| devices | first call (compile) s | fit s | fit CPU s | speed-up | median bp error | "
          "converged | theta (sha256) | load during |")
    print("|---|---|---|---|---|---|---|---|---|")
    for r in rows:
        print(f"| {r['devices']} | {r['first']:.2f} | {r['fit']:.2f} | {r['fit_cpu']:.2f} | "
              f"{one['fit'] / r['fit']:.2f}x | {r['bp_err']:.3f} | {r['converged']:.3f} | "
              f"{r['theta_sha']} | {r['load'][0]:.1f} -> {r['load'][1]:.1f} |")
    print(f"| identical theta on 1 and 2 devices | {one['theta_sha'] == two['theta_sha']} "
          "| | | | | | | |")
    print(f"(fit: best of {ARGS.scale_repeats} after the first call; drawing the cohort took "
          f"{one['draw']:.0f} s per child, not counted)")


def compare_loop(big, binfo, cb, intervals="profile", pairs=2, first=None):
    """The optimistix build against the hand-written loop (benchmarks/_old_lm.py) on the
    same cohort: first calls (compile), then ``pairs`` alternating (loop, optimistix) timed
    fits, so both see the same load. ``first``: an optimistix first call already made,
    ``(result, seconds)``. Returns a dict of the figures."""
    import _old_lm

    def fit(build):
        t = time.perf_counter()
        if build == "loop":
            with _old_lm.old_loop():
                r = fit_share(big, info=binfo, by="subject", pooling="none", intervals=intervals)
        else:
            r = fit_share(big, info=binfo, by="subject", pooling="none", intervals=intervals)
        t = time.perf_counter() - t
        print(f"#   {intervals}, {build}: {t:.2f} s ({time.strftime('%H:%M:%S', time.gmtime())} "
              f"UTC, load {os.getloadavg()[0]:.2f})", file=sys.stderr, flush=True)
        return r, t

    rn, t_new_first = fit("optimistix") if first is None else first
    ro, t_old_first = fit("loop")
    t_new, t_old = [], []
    for _ in range(pairs):
        ro, t = fit("loop")
        t_old.append(t)
        rn, t = fit("optimistix")
        t_new.append(t)
    truth = truth_matrix(cb, rn.ids)
    e_new, e_old = np.abs(rn.theta - truth), np.abs(ro.theta - truth)
    d = np.abs(rn.theta - ro.theta)
    width = rn.ci_high - rn.ci_low
    with np.errstate(invalid="ignore", divide="ignore"):
        d_ci = np.fmax(np.abs(rn.ci_low - ro.ci_low), np.abs(rn.ci_high - ro.ci_high)) / width
    return dict(
        intervals=intervals, new=rn, old=ro, t_new_first=t_new_first, t_old_first=t_old_first,
        t_new=min(t_new), t_old=min(t_old), ratio=min(t_new) / min(t_old),
        pair_ratios=[a / b for a, b in zip(t_new, t_old)],
        acc_new=(np.median(e_new[:, :6]), np.median(e_new[:, 6:]), rn.converged.mean()),
        acc_old=(np.median(e_old[:, :6]), np.median(e_old[:, 6:]), ro.converged.mean()),
        diff=(float(np.nanmax(d[:, :6])), float(np.nanmax(d[:, 6:])),
              float(np.nanmax(d_ci)) if np.isfinite(d_ci).any() else np.nan,
              float((rn.converged == ro.converged).mean()),
              bool(np.array_equal(np.isfinite(rn.ci_low), np.isfinite(ro.ci_low)))))


def print_comparison(c, n_big):
    what = ("profile intervals (the default)" if c["intervals"] == "profile"
            else "Wald intervals only")
    pr = ", ".join(f"{x:.2f}" for x in c["pair_ratios"])
    print(f"| {n_big} x 200, {what}: optimistix build, first call (compile) | "
          f"{c['t_new_first']:.2f} | |")
    print(f"| same, hand-written LM loop, first call (compile) | {c['t_old_first']:.2f} | |")
    print(f"| same, optimistix build (best of {len(c['pair_ratios'])}) | {c['t_new']:.2f} | |")
    print(f"| same, hand-written LM loop (best of {len(c['pair_ratios'])}) | {c['t_old']:.2f} "
          f"(optimistix build / loop: {c['ratio']:.2f}x the time; pairs {pr}) | "
          "optimistix within 1.2x |")
    a, b = c["acc_new"], c["acc_old"]
    print(f"| (accuracy: median bp error {a[0]:.3f} / {b[0]:.3f}, weights {a[1]:.4f} / "
          f"{b[1]:.4f}, converged {a[2]:.3f} / {b[2]:.3f}: optimistix / loop) | | |")
    d = c["diff"]
    print(f"| (optimistix vs loop: max abs difference breakpoints {d[0]:.4f} deg, weights "
          f"{d[1]:.5f}; interval ends {d[2]:.3f} of the interval's width at most; same "
          f"converged flag {d[3]:.3f}; same intervals reported {d[4]}) | | |")


def speed_only():
    import jax

    dtype = "float64" if jax.config.jax_enable_x64 else "float32"
    n_big = ARGS.speed_subjects
    print(f"# bench_fitting --speed-only ({dtype}, {os.cpu_count()} CPUs, load "
          f"{os.getloadavg()[0]:.1f}, {time.strftime('%Y-%m-%d %H:%M:%S UTC', time.gmtime())})")
    cb, big, binfo = cohort_table(7, n_big, 200)
    print("\n## 2. Speed: the optimistix build against the hand-written loop "
          f"({n_big} subjects x 200 trials, by subject, no pooling)")
    print("| case | seconds | target |")
    print("|---|---|---|")
    for iv in ("wald", "profile"):
        c = compare_loop(big, binfo, cb, iv, ARGS.pairs)
        print_comparison(c, n_big)
        print(f"| (load average now {os.getloadavg()[0]:.2f}) | | |", flush=True)
    print(f"# done {time.strftime('%H:%M:%S UTC', time.gmtime())}, load "
          f"{', '.join(f'{x:.2f}' for x in os.getloadavg())}")


def _wall(cmd, env=None):
    import subprocess

    t = time.perf_counter()
    subprocess.run(cmd, check=True, capture_output=True, env=env)
    return time.perf_counter() - t


def end_to_end(n):
    """6. ``gazeshare calibrate`` on an N x 200 CSV against the scipy baselines."""
    import shutil
    import tempfile

    here = os.path.dirname(os.path.abspath(__file__))
    tmp = tempfile.mkdtemp(prefix="gazeshare-e2e-")
    try:
        c, clean, _ = cohort_table(11, n, 200)
        csv, small = os.path.join(tmp, "cohort.csv"), os.path.join(tmp, "small.csv")
        c.endpoints.to_csv(csv, index=False)
        cohort_table(12, 24, 200)[0].endpoints.to_csv(small, index=False)
        cli = [sys.executable, "-m", "gazeshare.cli.main"]
        cal = lambda o, f=csv: cli + ["calibrate", f, "-o",  # noqa: E731
                                      os.path.join(tmp, o), "--no-figures", "--quiet",
                                      "--force"]
        script = [sys.executable, os.path.join(here, "scipy_share_fit.py"), csv,
                  os.path.join(tmp, "scipy.csv")]
        # a compile cache of its own, warmed by this code at another unit count only: the
        # first run below is a new unit count, not a new program
        env = dict(os.environ, GAZESHARE_CACHE_DIR=os.path.join(tmp, "cache"))
        t_warm = _wall(cal("warm", small), env)
        t_first = _wall(cal("first"), env)
        t_script = _wall(script)
        t_repeat = _wall(cal("repeat"), env)
        sigma = np.full(len(CHANNELS), 1.5)
        t_loop = {}
        for k in (1, 3):
            t0 = time.perf_counter()
            for _, df in clean.groupby("subject", sort=False):
                scipy_fit(df, sigma, starts=k)
            t_loop[k] = time.perf_counter() - t0
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    print(f"\n## 6. End to end, {n} subjects x 200 trials from one CSV (load "
          f"{os.getloadavg()[0]:.1f})")
    print("| case | wall s | ratio |")
    print("|---|---|---|")
    print(f"| calibrate, 24 subjects (an empty compile cache: compiles) | {t_warm:.2f} | |")
    print(f"| calibrate, first run at this unit count | {t_first:.2f} | "
          f"{t_first / t_repeat:.2f}x the repeat (target <= 1.3) |")
    print(f"| calibrate, repeat | {t_repeat:.2f} | |")
    print(f"| plain scipy script (scipy_share_fit.py, whole process) | {t_script:.2f} | "
          f"{t_script / t_repeat:.2f}x calibrate's time |")
    for k, what in ((1, "one start"), (3, "3 starts, the best kept")):
        print(f"| scipy loop of section 3, {what} (in process, gazeshare.model's exact "
              f"model) | {t_loop[k]:.2f} | {t_loop[k] / t_repeat:.2f}x calibrate's time "
              "(target >= 10) |")


def main():
    if ARGS.end_to_end_only:
        return end_to_end(ARGS.end_to_end or 1000)
    if ARGS.scale_child:
        return scale_child(ARGS.scale_subjects)
    if ARGS.devices_only:
        return devices_section(ARGS.scale_subjects)
    if ARGS.speed_only:
        return speed_only()
    quick = ARGS.quick
    import jax

    dtype = "float64" if jax.config.jax_enable_x64 else "float32"
    print(f"# bench_fitting ({dtype}, {os.cpu_count()} CPUs, load "
          f"{os.getloadavg()[0]:.1f}; other engineers are using this machine)")

    # 1. accuracy and coverage --------------------------------------------------
    reps, n_subj = (2, 8) if quick else (5, 20)
    errs, hits, fits = [], [], []
    t_compile = None
    for rep in range(reps):
        c, clean, info = cohort_table(100 + rep, n_subj, 300)
        t = time.perf_counter()
        r = fit_share(clean, info=info, by="subject", pooling="none")
        if t_compile is None:
            t_compile = time.perf_counter() - t
        truth = truth_matrix(c, r.ids)
        errs.append(np.abs(r.theta - truth))
        hits.append((truth >= r.ci_low) & (truth <= r.ci_high))
        fits.append((c, clean, r, truth))
    err = np.concatenate(errs)
    hit = np.concatenate(hits)
    names = ["b1", "b2", "b3", "b4", "c1", "c2", "alpha", "beta"]
    print("\n## 1. Accuracy (1.5 deg noise, 300 trials/subject, +-150 deg; "
          f"{reps} cohorts x {n_subj} subjects)")
    print("| parameter | median abs error | 95% CI coverage |")
    print("|---|---|---|")
    for k, n in enumerate(names):
        print(f"| {n} | {np.median(err[:, k]):.3f} | {hit[:, k].mean():.3f} |")
    bp = float(np.median(err[:, :6]))
    w = float(np.median(err[:, 6:]))
    cov = float(hit.mean())
    print(f"| **breakpoints** | {bp:.3f} (target <= 0.5) | |")
    print(f"| **alpha, beta** | {w:.4f} (target <= 0.02) | |")
    print(f"| **all** | | {cov:.3f} (target 0.90-0.98) |")

    # 2. speed ------------------------------------------------------------------
    c, clean, r0 = fits[0][0], fits[0][1], fits[0][2]
    one = clean[clean["subject"] == r0.ids[0]]
    _ = fit_share(one, info=info, by="pooled")  # compile for this shape
    _, t_one = timed(lambda: fit_share(one, info=info, by="pooled"), repeat=5)
    # the targets (one subject, 1,000 x 200, scipy) were set for the fit with its
    # Gauss-Newton covariance: Wald intervals only, as a bare least-squares fit gives
    _ = fit_share(one, info=info, by="pooled", intervals="wald")
    _, t_one_w = timed(lambda: fit_share(one, info=info, by="pooled", intervals="wald"), repeat=5)
    n_big = 100 if quick else ARGS.speed_subjects
    cb, big, binfo = cohort_table(7, n_big, 200)
    t = time.perf_counter()
    rb = fit_share(big, info=binfo, by="subject", pooling="none")
    t_first = time.perf_counter() - t
    cmp = None
    if quick:
        rb, t_big = timed(lambda: fit_share(big, info=binfo, by="subject", pooling="none"))
        _ = fit_share(big, info=binfo, by="subject", pooling="none", intervals="wald")
        _, t_big_w = timed(lambda: fit_share(big, info=binfo, by="subject", pooling="none",
                                             intervals="wald"))
    else:  # the hand-written loop the optimistix build replaced, same subjects
        cmp = [compare_loop(big, binfo, cb, "profile", ARGS.pairs, first=(rb, t_first)),
               compare_loop(big, binfo, cb, "wald", ARGS.pairs)]
        rb, t_big = cmp[0]["new"], cmp[0]["t_new"]
        t_big_w = cmp[1]["t_new"]
    big_err = np.abs(rb.theta - truth_matrix(cb, rb.ids))
    from gazeshare.fitting._batch_solver import units_per_call

    print("\n## 2. Speed (after compilation; fit_share = batched solve in chunks of "
          f"{units_per_call()} units + covariance)")
    print("| case | seconds | target |")
    print("|---|---|---|")
    print(f"| compile + first fit, {n_subj} subjects x 300 | {t_compile:.2f} | compile <= 20 |")
    print(f"| one subject x 300 trials, Wald intervals | {t_one_w * 1000:.1f} ms | <= 50 ms |")
    print(f"| one subject x 300 trials, profile intervals (the default) | {t_one * 1000:.1f} ms "
          "| |")
    print(f"| {n_big} subjects x 200 trials, first call (compile) | {t_first:.2f} | |")
    print(f"| {n_big} subjects x 200 trials, Wald intervals | {t_big_w:.2f} | "
          "<= 5 s (1,000) |")
    print(f"| {n_big} subjects x 200 trials, profile intervals (the default) | {t_big:.2f} | |")
    print(f"| (accuracy there: median bp error {np.median(big_err[:, :6]):.3f}, "
          f"weights {np.median(big_err[:, 6:]):.4f}, converged {rb.converged.mean():.3f}) | | |")
    for c in cmp or ():
        print_comparison(c, n_big)

    # 3. baselines on the same subjects ------------------------------------------
    n_base = 5 if quick else 20
    ids = rb.ids[:n_base]
    truth_b = truth_matrix(cb, ids)
    t = time.perf_counter()
    sc = np.array([scipy_fit(big[big["subject"] == s], rb.sigma_deg[i])
                   for i, s in enumerate(ids)])
    t_scipy = time.perf_counter() - t
    sub = big[big["subject"].isin(ids)]
    # scipy gives an estimate and no interval: ours is timed the same way (Wald: the
    # estimate and its Gauss-Newton covariance), and with the default profile intervals
    _ = fit_share(sub, info=binfo, by="subject", pooling="none", intervals="wald")
    rs, t_ours = timed(lambda: fit_share(sub, info=binfo, by="subject", pooling="none",
                                         intervals="wald"), 3)
    _ = fit_share(sub, info=binfo, by="subject", pooling="none")
    _, t_ours_p = timed(lambda: fit_share(sub, info=binfo, by="subject", pooling="none"), 3)
    e_ours = np.abs(rs.theta - truth_b)
    e_sc = np.abs(sc - truth_b)
    t = time.perf_counter()
    pw = np.array([pwlf_fit(big[big["subject"] == s]) for s in ids])
    t_pwlf = time.perf_counter() - t
    e_pw = np.abs(pw - truth_b[:, :6])
    per_ours_big = t_big_w / n_big
    print(f"\n## 3. Baselines ({n_base} subjects x 200 trials of the {n_big}-subject cohort, "
          "same data)")
    print("| method | seconds | s/subject | median bp error | median weight error |")
    print("|---|---|---|---|---|")
    print(f"| gazeshare, these {n_base} in one vmapped solve (Wald) | {t_ours:.3f} | "
          f"{t_ours / n_base:.4f} | {np.median(e_ours[:, :6]):.3f} | "
          f"{np.median(e_ours[:, 6:]):.4f} |")
    print(f"| the same with profile intervals (the default) | {t_ours_p:.3f} | "
          f"{t_ours_p / n_base:.4f} | | |")
    print(f"| gazeshare, all {n_big} in one solve (from 2., Wald) | {t_big_w:.2f} | "
          f"{per_ours_big:.4f} | {np.median(big_err[:, :6]):.3f} | "
          f"{np.median(big_err[:, 6:]):.4f} |")
    print(f"| scipy least_squares loop | {t_scipy:.3f} | {t_scipy / n_base:.4f} | "
          f"{np.median(e_sc[:, :6]):.3f} | {np.median(e_sc[:, 6:]):.4f} |")
    print(f"| pwlf per curve | {t_pwlf:.3f} | {t_pwlf / n_base:.4f} | "
          f"{np.nanmedian(e_pw):.3f} | - |")
    print("\n| ratio | value | target |")
    print("|---|---|---|")
    print(f"| scipy time / ours (Wald), {n_base} subjects | {t_scipy / t_ours:.1f}x | >= 10x |")
    print(f"| scipy time / ours (Wald), per subject at {n_big} | "
          f"{(t_scipy / n_base) / per_ours_big:.1f}x | >= 10x |")
    print(f"| scipy time / ours with profile intervals, {n_base} subjects | "
          f"{t_scipy / t_ours_p:.1f}x | (scipy gives no interval) |")
    print(f"| scipy bp error / ours | {np.median(e_sc[:, :6]) / np.median(e_ours[:, :6]):.2f} | "
          ">= 1 (not more accurate) |")
    print(f"| pwlf bp error / ours | {np.nanmedian(e_pw) / np.median(e_ours[:, :6]):.2f} | > 1 |")
    per_param = " | ".join(f"{n} {np.median(e_ours[:, k]):.2f}/{np.median(e_sc[:, k]):.2f}/"
                           f"{np.nanmedian(e_pw[:, k]):.2f}" for k, n in enumerate(names[:6]))
    print(f"\nper breakpoint (ours/scipy/pwlf): {per_param}")

    # 4. timing -------------------------------------------------------------------
    from gazeshare.fitting import TIMING_FIELDS, fit_timing

    nt = 2 if quick else 4
    ct = sample_cohort(31, nt, 60, rate_hz=120.0, duration_s=2.0, yaw_range_deg=(-150, 150))
    rec, rinfo = check_table(ct.recordings, "rec", csv=False)
    rt = fit_share(rec, info=rinfo, by="subject", pooling="none")
    tt, t_timing = timed(lambda: fit_timing(rt))
    print(f"\n## 4. Timing from recordings ({nt} subjects x 60 trials at 120 Hz, "
          f"{tt.n_trials.min()} trials used each; {t_timing:.1f} s incl. compile)")
    print("| subject | t0 err ms | head latency err ms | torso latency err ms | "
          "root latency err ms |")
    print("|---|---|---|---|---|")
    k = {f: j for j, f in enumerate(TIMING_FIELDS)}
    lat = []
    for i, s in enumerate(tt.ids):
        truth_t = ct.truth[s].transition
        e = [(tt.t0_s[i] - truth_t.t0_s) * 1000]
        for f in ("head_latency_s", "torso_latency_s", "root_latency_s"):
            e.append((tt.values[i, k[f]] - getattr(truth_t, f)) * 1000
                     if tt.identified[i, k[f]] else np.nan)
        lat.extend(np.abs(e[1:]))
        print(f"| {s} | " + " | ".join(f"{x:+.1f}" for x in e) + " |")
    print(f"| **max abs latency error** | | {np.nanmax(lat):.1f} ms (target <= 10) | | |")

    # 6. end to end ---------------------------------------------------------------
    if ARGS.end_to_end:
        end_to_end(ARGS.end_to_end)
    # 5. devices ------------------------------------------------------------------
    if ARGS.no_devices:
        return None
    devices_section(1000 if quick else ARGS.scale_subjects)


if __name__ == "__main__":
    sys.exit(main())
