"""Runtime controller benchmarks: per-tick cost, vectorised characters, an hour's replay with
flat memory, reaction latency. Prints measured vs target in one table.

    python benchmarks/bench_runtime.py [--quick]

    python benchmarks/bench_runtime.py --ticks-only [--baseline REF]

Targets (issue 5): one character <= 20 us per tick on average; 100 characters vectorised
<= 500 us per tick; one hour at 60 Hz replays in seconds with no memory growth; the
attention state changes on the first tick after a speech onset cue. Issue 14: the live
browser view (``run --view``) with a headless Chromium connected costs at most 10 us more
per tick than the same ticks without it. Issue 28 (the living eyes): one character <= 10
us per tick, 100 characters <= 500 us, side by side with the code of ``--baseline REF``
(default ``main``: a git ref of this repository, exported to a temporary folder and imported
from there in its own processes, alternating with this checkout's).
"""

from __future__ import annotations

import argparse
import gc
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from gazeshare.runtime import Controller, CueParser, TraceSink, default_scene, run_session

LOG = Path(__file__).parents[1] / "tests" / "data" / "runtime" / "weapon_shop_cues.jsonl"
PERIOD_S = 20.0  # the example log is tiled every 20 s


def tiled_cues(parser, seconds):
    """The weapon-shop log repeated to ``seconds`` (a live-like cue rate: ~27 cues/s)."""
    base = [json.loads(line) for line in LOG.read_text().splitlines()]
    offset = 0.0
    while offset < seconds:
        for c in base:
            d = dict(c)
            d["t"] = c["t"] + offset
            if d["t"] >= seconds:
                return
            cue = parser.parse(d)
            if cue is not None:
                yield cue
        offset += PERIOD_S


def rss_mib():
    with open("/proc/self/statm") as fh:
        return int(fh.read().split()[1]) * os.sysconf("SC_PAGE_SIZE") / 2**20


def per_tick_us(n, seconds, *, cues, rate=60.0, seed=0, sink=None):
    scene = default_scene()
    ctl = Controller(scene=scene, n_characters=n, rate_hz=rate, seed=seed)
    parser = CueParser(scene)
    # parsed beforehand: this times the tick alone (parsing is timed separately)
    stream = iter(list(tiled_cues(parser, seconds)) if cues else ())
    nxt = next(stream, None)
    ticks = int(seconds * rate)
    batch = []
    gc.collect()
    t0 = time.perf_counter()
    for k in range(ticks):
        t = k / rate
        batch.clear()
        while nxt is not None and nxt.t <= t:
            batch.append(nxt)
            nxt = next(stream, None)
        ctl.tick(batch)
        if sink is not None:
            sink.write(ctl)
    wall = time.perf_counter() - t0
    return wall / ticks * 1e6


def paced_ticks(seconds, *, sink=None, rate=60.0):
    """One character ticked at wall-clock pace (as ``run --view`` runs): per tick, the cost
    (tick + sink, us of wall time), how late the tick started after its time (us), and the
    tick thread's own CPU time (us; without the time other processes or threads held the
    CPU or the interpreter lock meanwhile)."""
    scene = default_scene()
    ctl = Controller(scene=scene, rate_hz=rate, seed=0, record_events=True)
    stream = iter(list(tiled_cues(CueParser(scene), seconds)))
    nxt = next(stream, None)
    ticks = int(seconds * rate)
    cost, late, cpu = np.empty(ticks), np.empty(ticks), np.empty(ticks)
    batch = []
    wall0 = time.perf_counter()
    for k in range(ticks):
        t = k / rate
        left = wall0 + t - time.perf_counter()
        if left > 0:
            time.sleep(left)
        t0 = time.perf_counter()
        c0 = time.thread_time()
        late[k] = t0 - (wall0 + t)
        batch.clear()
        while nxt is not None and nxt.t <= t:
            batch.append(nxt)
            nxt = next(stream, None)
        ctl.tick(batch)
        if sink is not None:
            sink.write(ctl)
        cost[k] = time.perf_counter() - t0
        cpu[k] = time.thread_time() - c0
    return cost * 1e6, late * 1e6, cpu * 1e6


def _alternate(seconds, sink, reps):
    """``reps`` pairs of paced segments, with the sink then without (alternating, so that
    the machine's load drifts alike over both): concatenated per-tick costs and lateness,
    and the per-pair differences of the mean cost."""
    out = {"view": ([], [], []), "base": ([], [], [])}
    diffs = []
    for _ in range(reps):
        v = paced_ticks(seconds / reps, sink=sink)
        b = paced_ticks(seconds / reps)
        for acc, got in ((out["view"], v), (out["base"], b)):
            for a, g in zip(acc, got):
                a.append(g)
        diffs.append((v[0].mean() - b[0].mean(), v[2].mean() - b[2].mean()))
    cat = {k: tuple(np.concatenate(a) for a in arrs) for k, arrs in out.items()}
    return cat["view"], cat["base"], np.array(diffs)


def view_costs(seconds=20.0, unpaced_s=600.0, reps=3):
    """The live view's cost, a headless Chromium connected: ticks at wall-clock pace with
    and without the view's sink (cost and start lateness per tick), and the same ticks
    unpaced (a replay as fast as it goes: the view's 30 Hz work then shares the CPU with the
    tick loop; ``run --view`` paces a replay, so this is an upper bound)."""
    from gazeshare.view import LiveView
    from gazeshare.view._browser import BrowserMissing, HeadlessBrowser

    view = LiveView("127.0.0.1", 0, default_scene())
    browser = None
    out = {}
    try:
        # our process alone: the view's thread and viser's, no page to send to
        (out["paced_view_nobrowser"], out["paced_base_nobrowser"],
         out["diffs_nobrowser"]) = _alternate(seconds, view.sink(), 4)
        try:
            browser = HeadlessBrowser(width=800, height=600)
            browser.open(view.url)
            deadline = time.monotonic() + 60
            while not view.server.get_clients() and time.monotonic() < deadline:
                time.sleep(0.1)
            time.sleep(3.0)  # the page's first frames
        except BrowserMissing as exc:
            print(f"(view benchmark without a browser: {exc})")
        out["clients"] = len(view.server.get_clients())
        u0, w0 = view.updates, time.monotonic()
        out["paced_view"], out["paced_base"], out["diffs"] = _alternate(seconds, view.sink(), 4)
        out["updates_per_s"] = (view.updates - u0) / ((time.monotonic() - w0) / 2)
        base, with_view = [], []
        for _ in range(reps):
            base.append(per_tick_us(1, unpaced_s, cues=True))
            with_view.append(per_tick_us(1, unpaced_s, cues=True, sink=view.sink()))
        out["unpaced"] = (sorted(base)[reps // 2], sorted(with_view)[reps // 2])
    finally:
        if browser is not None:
            browser.close()
        view.close()
    return out


def parse_us_per_cue(seconds=60.0):
    parser = CueParser(default_scene())
    t0 = time.perf_counter()
    n = sum(1 for _ in tiled_cues(parser, seconds))
    return (time.perf_counter() - t0) / n * 1e6, n / seconds


def twin_shift_us(reps=500):
    """One shift for one character: the twin's retarget_np (the scalar single-row path) and
    the controller sampling 1 s of ticks into its buffer; baselines: the vectorised
    retarget path (a 2-row batch, per call) and the general evaluator segment_state_np."""
    from gazeshare.model import paper_params
    from gazeshare.model._transition_np import (TransitionSegment, retarget_np,
                                                segment_state_np, transition_segment_np)

    p = paper_params()
    seg = transition_segment_np(np.zeros(1), np.zeros(1), p)
    seg2 = TransitionSegment(*(np.concatenate([f, f]) for f in seg))
    at, yaw, pitch, imp = np.array([0.1]), np.array([30.0]), np.array([5.0]), np.ones(1)

    def per_call(fn):
        fn()
        t0 = time.perf_counter()
        for _ in range(reps):
            fn()
        return (time.perf_counter() - t0) / reps * 1e6

    r_us = per_call(lambda: retarget_np(seg, at, yaw, pitch, p, importance=imp))
    r_vec = per_call(lambda: retarget_np(seg2, np.r_[at, at], np.r_[yaw, yaw],
                                         np.r_[pitch, pitch], p, importance=np.r_[imp, imp]))
    ctl = Controller(n_characters=1)
    ctl._segment = retarget_np(seg, at, yaw, pitch, p, importance=imp)
    idx = np.zeros(1, dtype=np.int64)
    times = 0.1 + np.arange(60) / 60.0
    s_us = per_call(lambda: ctl._sample(idx, times))
    s_gen = per_call(lambda: segment_state_np(ctl._segment, times[:, None]))
    return r_us, s_us, r_vec, s_gen


def hour_replay(seconds, with_trace=True):
    scene = default_scene()
    ctl = Controller(scene=scene, seed=1)
    parser = CueParser(scene)
    checkpoints = []

    class Probe:
        def write(self, c):
            if c.k % 36000 == 0:  # every 10 min of session time
                checkpoints.append(rss_mib())

        def close(self, ok=True):
            pass

    with tempfile.TemporaryDirectory() as tmp:
        sinks = [Probe()]
        if with_trace:
            sinks.insert(0, TraceSink(Path(tmp) / "trace.csv"))
        rss0 = rss_mib()
        t0 = time.perf_counter()
        summary = run_session(ctl, tiled_cues(parser, seconds), parser=parser,
                              seconds=seconds, sinks=sinks)
        wall = time.perf_counter() - t0
        for s in sinks:
            s.close(True)
        size = (Path(tmp) / "trace.csv").stat().st_size if with_trace else 0
    return summary, wall, rss0, checkpoints, size


def reaction_ticks(trials=10):
    """Ticks between the tick that passes a loud speech onset cue and the tick at which every
    character is on S_u (0: that same tick, the first tick after the cue)."""
    scene = default_scene()
    worst = 0
    for seed in range(trials):
        ctl = Controller(scene=scene, n_characters=20, seed=seed, animate=False)
        onset = 1.0 + 0.37 * seed / trials  # off the tick grid
        cue = CueParser(scene).parse({"t": onset, "type": "speech_level", "dbfs": -20.0})
        while ctl.k * ctl.dt < onset:
            ctl.tick()
        ctl.tick([cue])
        lag = 0
        while not ctl.attention_state.all():
            ctl.tick()
            lag += 1
        worst = max(worst, lag)
    return worst


TICK_CASES = (("1 character, no cues", 1, 120.0, False),
              ("1 character, weapon-shop cues", 1, 120.0, True),
              ("100 characters, weapon-shop cues", 100, 30.0, True))


def tick_costs():
    """us per tick of :data:`TICK_CASES` in this process (whichever gazeshare it imports)."""
    return [per_tick_us(n, seconds, cues=cues) for _, n, seconds, cues in TICK_CASES]


def export_ref(ref, folder):
    """The package of git ``ref`` as an importable tree under ``folder`` (its pyproject's
    package-dir mapping laid out with symbolic links); returns the folder to put on
    PYTHONPATH."""
    import tomllib

    repo = Path(__file__).resolve().parents[1]
    src = Path(folder) / "src"
    src.mkdir()
    archive = subprocess.run(["git", "-C", str(repo), "archive", ref], check=True,
                             capture_output=True).stdout
    subprocess.run(["tar", "-x", "-C", str(src)], input=archive, check=True)
    dirs = tomllib.loads((src / "pyproject.toml").read_text())["tool"]["setuptools"][
        "package-dir"]
    pkg = Path(folder) / "pkg"
    for name, d in sorted(dirs.items()):
        target = pkg.joinpath(*name.split("."))
        target.parent.mkdir(parents=True, exist_ok=True)
        target.symlink_to(src / d, target_is_directory=True)
    return pkg


def side_by_side(ref, reps=3):
    """Per-tick costs of this checkout and of ``ref``, in separate processes run in turn
    (A B A B ...), ``reps`` pairs: [(label, this median, ref median, median of the pair
    ratios)]."""
    with tempfile.TemporaryDirectory() as tmp:
        pkg = export_ref(ref, tmp)
        code = ("import json, runpy; m = runpy.run_path(%r); print(json.dumps(m['tick_costs']()))"
                % str(Path(__file__).resolve()))
        env_base = dict(os.environ, PYTHONPATH=str(pkg))
        runs = {"this": [], "ref": []}
        for _ in range(reps):
            for who, env in (("this", None), ("ref", env_base)):
                out = subprocess.run([sys.executable, "-c", code], env=env, check=True,
                                     capture_output=True, text=True, cwd=tmp).stdout
                runs[who].append(json.loads(out.strip().splitlines()[-1]))
    a, b = np.array(runs["this"]), np.array(runs["ref"])
    return [(label, float(np.median(a[:, k])), float(np.median(b[:, k])),
             float(np.median(a[:, k] / b[:, k]))) for k, (label, *_r) in enumerate(TICK_CASES)]


def print_side_by_side(ref):
    load0 = os.getloadavg()
    rows = side_by_side(ref)
    targets = {"1 character, no cues": "<= 10", "1 character, weapon-shop cues": "<= 10",
               "100 characters, weapon-shop cues": "<= 500"}
    width = max(len(r[0]) for r in rows) + 10
    print(f"{'us per tick (median of 3 alternating runs)':<{width}}  {'this':>8}  "
          f"{ref:>8}  {'ratio':>6}  target")
    for label, this, base, ratio in rows:
        print(f"{label:<{width}}  {this:8.1f}  {base:8.1f}  {ratio:6.2f}  {targets[label]}")
    load = os.getloadavg()
    print(f"(load average at the start {load0[0]:.2f}, now {load[0]:.2f} on {os.cpu_count()} "
          "cores; ratios are per alternating pair)")


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="shorter runs (10 min instead of 1 h)")
    ap.add_argument("--baseline", default="main", metavar="REF",
                    help="git ref whose tick cost is measured side by side (default main)")
    ap.add_argument("--ticks-only", action="store_true",
                    help="only the per-tick costs, side by side with --baseline")
    args = ap.parse_args()
    if args.ticks_only:
        print_side_by_side(args.baseline)
        return
    hour = 600.0 if args.quick else 3600.0
    load0 = os.getloadavg()
    rows = []

    def repeat(n, seconds, cues):
        """Median and best of 3 runs (each the average over all its ticks; shared machine)."""
        got = sorted(per_tick_us(n, seconds, cues=cues) for _ in range(3))
        return got[1], got[0]

    us1_quiet, best1_quiet = repeat(1, 120.0, False)
    us1, best1 = repeat(1, 120.0, True)
    us100, best100 = repeat(100, 30.0, True)
    rows.append(("1 character, no cues (us/tick, median / best of 3)",
                 f"{us1_quiet:.1f} / {best1_quiet:.1f}", "<= 20"))
    rows.append(("1 character, weapon-shop cues 27/s (us/tick)", f"{us1:.1f} / {best1:.1f}",
                 "<= 20"))
    parse_us, rate = parse_us_per_cue()
    rows.append(("  + parsing those cues (us/tick at 60 Hz)", f"{parse_us * rate / 60:.1f}",
                 f"({parse_us:.1f} us per cue)"))
    r_us, s_us, r_vec, s_gen = twin_shift_us()
    rows.append(("  of which: one shift = retarget_np + sampling 1 s (us)",
                 f"{r_us:.0f} + {s_us:.0f}", "(~1 per s per character)"))
    rows.append(("    baseline: vectorised retarget + segment_state_np (us)",
                 f"{r_vec:.0f} + {s_gen:.0f}", f"({(r_vec + s_gen) / (r_us + s_us):.1f}x)"))
    rows.append(("100 characters vectorised, cues (us/tick)", f"{us100:.1f} / {best100:.1f}",
                 "<= 500"))
    rows.append(("  ratio 100 chars / 1 char", f"{us100 / us1:.1f}x", "(vs 100x serial)"))
    v = view_costs(10.0 if args.quick else 40.0)
    for label, key, dkey in (("live view, 1 browser connected", "paced_view", "diffs"),
                             ("live view, no browser", "paced_view_nobrowser",
                              "diffs_nobrowser")):
        base = "paced_base" if key == "paced_view" else "paced_base_nobrowser"
        (cv, lv, pv), (cb, lb, pb), d = v[key], v[base], v[dkey]
        rows.append((f"{label}, real-time ticks: us/tick wall / tick-thread CPU",
                     f"{cv.mean():.1f} / {pv.mean():.1f}",
                     f"without the view {cb.mean():.1f} / {pb.mean():.1f}"))
        rows.append(("  view's extra cost, us/tick wall; CPU (median of 4 pairs)",
                     f"{np.median(d[:, 0]):+.1f}; {np.median(d[:, 1]):+.1f}",
                     f"<= 10 (pairs' wall range {d[:, 0].min():+.0f}..{d[:, 0].max():+.0f})"))
        rows.append(("  tick start after its time, us mean (p99)",
                     f"{lv.mean():.0f} ({np.percentile(lv, 99):.0f})",
                     f"without the view {lb.mean():.0f} ({np.percentile(lb, 99):.0f})"))
    rows.append((f"  browsers connected; view updates per second",
                 f"{v['clients']}; {v['updates_per_s']:.1f}", "<= 30"))
    ub, uv = v["unpaced"]
    rows.append(("  unpaced replay with the view (us/tick, upper bound)",
                 f"{uv:.1f} vs {ub:.1f}", f"({uv - ub:+.1f}; run --view paces)"))
    summary, wall, rss0, checks, size = hour_replay(hour)
    growth = (checks[-1] - checks[0]) if len(checks) > 1 else 0.0
    rows.append((f"{hour / 60:.0f} min at 60 Hz replay + trace (s wall)", f"{wall:.1f}",
                 "seconds"))
    rows.append(("  ticks, cues", f"{summary.ticks}, {sum(summary.cues.values())}", ""))
    rows.append(("  RSS at 10-min marks (MiB)", " ".join(f"{c:.0f}" for c in checks),
                 "flat"))
    rows.append(("  RSS growth first->last mark (MiB)", f"{growth:+.1f}", "~0"))
    rows.append(("  trace size (MB)", f"{size / 1e6:.0f}", ""))
    worst = reaction_ticks()
    rows.append(("speech onset -> S_u (ticks after the cue's tick)", str(worst), "0"))
    width = max(len(r[0]) for r in rows)
    print(f"{'measure':<{width}}  {'measured':>22}  target")
    for name, got, target in rows:
        print(f"{name:<{width}}  {got:>22}  {target}")
    load = os.getloadavg()
    print(f"(load average at the start {load0[0]:.2f}, now {load[0]:.2f} on {os.cpu_count()} "
          "cores; numbers from a shared machine)")
    print()
    print_side_by_side(args.baseline)


if __name__ == "__main__":
    main()
