"""``gazeshare calibrate``: fit share ratios (and timing) to measured angles .

A thin shell over :func:`gazeshare.fitting.calibrate` and
:func:`gazeshare.fitting.write_calibration`; with no DATA it calibrates the
embedded default cohort (synthetic, deterministic).
"""

from __future__ import annotations

import argparse
import sys


def _refits(text):
    from gazeshare.fitting import MAX_BOOTSTRAP

    value = _count(text)
    if value > MAX_BOOTSTRAP:
        raise argparse.ArgumentTypeError(f"must be <= {MAX_BOOTSTRAP:,}, got {value:,}")
    if value == 1:  # one refit has no spread: no interval to read
        raise argparse.ArgumentTypeError("must be 0 (off) or at least 2 refits, got 1")
    return value


def _count(text):
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a whole number, got {text!r}") from None
    if value < 0:
        raise argparse.ArgumentTypeError(f"must be >= 0, got {value}")
    return value


def _degrees(text):
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number of degrees, got {text!r}") from None
    if not (0 < value < 180):
        raise argparse.ArgumentTypeError(f"must be more than 0 and less than 180 degrees, got "
                                         f"{text!r}")
    return value


def _states(text):
    from gazeshare.model import CONVERSATION_STATES

    if text == "all":
        return CONVERSATION_STATES
    states = tuple(s.strip() for s in text.split(",") if s.strip())
    if "all" in states:
        raise argparse.ArgumentTypeError(f"'all' stands alone (it is every state), got {text!r}")
    bad = [s for s in states if s not in CONVERSATION_STATES]
    if bad or not states:
        raise argparse.ArgumentTypeError(
            f"unknown conversation state {bad[0] if bad else text!r} (expected "
            f"{', '.join(CONVERSATION_STATES)} or all)")
    return states


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("data", nargs="*", metavar="DATA",
                        help="measurement tables (.csv/.parquet; docs/conventions.md), folders "
                        "written by 'gazeshare synth', or raw lab recordings (BVH, Pupil Labs, "
                        "Salient360, XDF); none: the embedded default cohort")
    parser.add_argument("--by", choices=("pooled", "subject", "group"), default="subject",
                        help="one parameter set for everyone, per subject, or per group "
                        "(the group column, else age bands from age_years); default subject")
    parser.add_argument("--pooling", choices=("partial", "none"), default=None,
                        help="per-subject fits: shrink toward the group (partial, default) or "
                        "not (none)")
    parser.add_argument("-o", "--out", default="calibration", metavar="DIR",
                        help="output folder (default ./calibration); replaced if it is new, "
                        "empty or an unchanged earlier output of gazeshare, else only with "
                        "--force")
    timing = parser.add_mutually_exclusive_group()
    timing.add_argument("--timing", action="store_true",
                        help="require the timing fit: an input without time courses is "
                        "refused, and a 'gazeshare synth' folder is fitted from its recordings "
                        "(default: timing is fitted whenever the input has time courses)")
    timing.add_argument("--no-timing", action="store_true",
                        help="skip the timing fit")
    parser.add_argument("--bootstrap", type=_refits, default=0, metavar="N",
                        help="parametric bootstrap with N refits for the intervals (default: "
                        "profile-likelihood intervals, widened by what the held parameters "
                        "leave uncertain)")
    parser.add_argument("--seed", type=_count, default=0, metavar="S",
                        help="seed of the bootstrap (default 0)")
    parser.add_argument("--format", default="auto",
                        choices=("auto", "table", "bvh", "neon", "pupil-core", "salient360",
                                 "xdf"), help="input format (default: detect)")
    parser.add_argument("--exclude-flags", default="lost_samples,blink,locomotion,non_upright",
                        metavar="FLAGS",
                        help="importer quality flags that leave a trial out (comma list, or "
                        "'none'; default lost_samples,blink,locomotion,non_upright); the "
                        "others are kept and counted in the report")
    starts = parser.add_mutually_exclusive_group()
    starts.add_argument("--rest-starts-only", action="store_true",
                        help="fit only the trials that start near rest (eye centred, head on "
                        "the torso, not moving), for protocols from rest; by default every "
                        "trial is fitted and its start (eye_start_*, head_start_yaw_deg) is "
                        "an input of the eye-range model")
    starts.add_argument("--all-starts", action="store_true",
                        help="fit every trial whatever its start (the default)")
    parser.add_argument("--max-start-deg", type=_degrees, default=10.0, metavar="DEG",
                        help="near rest: eye within DEG of centre and head within DEG of the "
                        "torso at the shift's start (default 10; counted in the report, "
                        "and the threshold of --rest-starts-only)")
    parser.add_argument("--share-model", choices=("auto", "paper", "eye_range"),
                        default="auto",
                        help="auto (default): fit each unit with the paper's model and the "
                        "eye-range model (start position, head gain, eye motor range) and "
                        "write the one its held-out trials choose; paper: eq. 3-8 only; "
                        "eye_range: write the eye-range model")
    parser.add_argument("--loss", choices=("huber", "cauchy", "linear"), default="huber",
                        help="robust loss (default huber)")
    parser.add_argument("--blink-states", type=_states, default="all", metavar="STATES",
                        help="conversation states whose spontaneous blink rate the recordings' "
                        "blink events give (comma list of idle, speaking_start, speaking, "
                        "speaking_end, listening, or 'all'; default all)")
    parser.add_argument("--no-figures", action="store_true", help="skip the PNG figures")
    parser.add_argument("--quiet", action="store_true", help="no progress bar or summary")
    from ._overwrite import add_force

    add_force(parser, "output folders")


def run(args) -> int:
    from ._overwrite import check_folder

    check_folder(args.out, force=args.force, inputs={"input": list(args.data)})
    worker = None
    if not args.no_figures:
        # before JAX is imported: a second process imports matplotlib and draws the
        # figures while this one fits (cli/_figure_worker.py; the same files)
        from ._figure_worker import start

        worker = start()
    try:
        return _run(args, worker)
    finally:
        if worker is not None:
            worker.close()


def _run(args, worker) -> int:
    from gazeshare.fitting import SolverOptions, calibrate, validate_against_paper
    from gazeshare.fitting import write_calibration

    from gazeshare.fitting._api import enable_compile_cache

    enable_compile_cache()  # compiled solvers reused across runs (GAZESHARE_CACHE_DIR=off)
    timing = False if args.no_timing else (True if args.timing else None)
    steps = ["loaded", "shares"] + (["timing"] if timing is not False else []) + [
        "parameter files", "tables", "figures", "report"]
    from ._overwrite import record_folder

    bar = None  # drawn once the input is loaded and checked (the first step)
    render = worker.render if worker is not None else None  # else drawn in-process

    def progress(name):
        nonlocal bar
        if args.quiet:  # no bar: tqdm is not even imported
            return
        if bar is None:
            from tqdm import tqdm

            bar = tqdm(total=len(steps), desc="calibrate", unit="step",
                       file=sys.stderr, leave=False)
        bar.set_postfix_str(name)
        bar.update(1)

    try:
        result = calibrate(args.data or None, by=args.by, pooling=args.pooling, timing=timing,
                           bootstrap=args.bootstrap, seed=args.seed, format=args.format,
                           options=SolverOptions(loss=args.loss), progress=progress,
                           exclude_flags=args.exclude_flags,
                           all_starts=not args.rest_starts_only,
                           max_start_deg=args.max_start_deg, share_model=args.share_model,
                           render=render)
        # the blink events are read (and refused) before anything is written
        blinks = _blink_estimates(args)
        out = write_calibration(result, args.out, figures=not args.no_figures,
                                progress=progress, replace=True, render=render)
        blink_lines = _write_blinks(args, out, blinks)
    finally:
        if bar is not None:
            bar.close()
    record_folder(out)
    if not args.quiet:
        for line in blink_lines:
            print(line)
    from gazeshare.fitting._output import inadequate_units
    from gazeshare.fitting._report import missing_joint_columns

    from gazeshare.fitting import EMPTY_COLUMNS_NOTE

    empty = ""
    for note in (result.info.notes if result.info is not None else ()):
        if note.startswith(EMPTY_COLUMNS_NOTE):  # columns there, but without one value
            empty = note
            print(f"gazeshare calibrate: warning: {result.info.source}: {note}",
                  file=sys.stderr)
    missing = missing_joint_columns(result.info) if result.info is not None else []
    missing = [c for c in missing if c not in empty]
    if missing:
        axes = result.info.axes if isinstance(result.info.axes, dict) else {}
        measured = [f"{j}_{a}_deg" for j in result.info.joints for a in axes.get(j, ())]
        print(f"gazeshare calibrate: warning: {result.info.source}: no "
              f"{', '.join(missing)} column{'s' if len(missing) > 1 else ''}; fitted with the "
              f"channels measured ({', '.join(measured)})", file=sys.stderr)

    failed = [str(u) for u, f in zip(result.ids, result.failed) if f] \
        if result.failed is not None else []
    for u in failed:
        print(f"gazeshare calibrate: {u}: the fit failed (did not converge); no parameter "
              "file written", file=sys.stderr)
    from gazeshare.fitting._eye_range_fit import goodness, selected

    for u in inadequate_units(result):
        i = result.ids.index(u)
        which = "the eye-range model" if selected(result, i) else "the paper's model"
        print(f"gazeshare calibrate: {u}: {which} does not describe these data "
              f"(inadequate: {goodness(result, i)['reason']})", file=sys.stderr)
    if not args.quiet:
        v = validate_against_paper(result)

        def counts(rows):
            c = rows["verdict"].value_counts().to_dict()
            return ", ".join(f"{c.get(k, 0)} {k}" for k in
                             ("consistent", "differs", "not identified"))

        what = "params.json" if result.level == "pooled" else f"params/ ({len(result.ids)} files)"
        sels = getattr(result, "selection", None)
        if sels:
            n_ext = sum(s.selected == "eye_range" for s in sels)
            print(f"share model chosen on held-out trials: eye_range for {n_ext}, paper for "
                  f"{len(sels) - n_ext} of {len(sels)} unit(s)")
        share = v[v["reference_source"] == "paper"]
        print(f"calibrated {len(result.ids)} unit(s) ({result.level}"
              f"{', timing' if result.timing is not None else ''}) -> {out}/{what}, "
              f"report.md, validation.csv; shares against the paper: {counts(share)}")
        if result.timing is not None:
            print(f"timing against literature defaults (the paper gives none): "
                  f"{counts(v[v['reference_source'] != 'paper'])}")
        elif result.info is not None and result.info.timing_note:
            print(f"timing not fitted: {result.info.timing_note}")
        if result.level == "subject":
            from gazeshare.fitting._truth import truth_table

            t = truth_table(result, v)
            c = t["covered"].dropna() if t is not None else []
            if len(c):
                print(f"against the truth: {int(c.sum())} of {len(c)} 95% intervals cover it "
                      f"({c.mean():.0%}); truth.csv")
        from gazeshare.fitting._report import synthetic_source

        if synthetic_source(result) is not None:
            print("(synthetic subjects, drawn around the paper's values: 'differs' compares "
                  "them with the paper; the truth is the test; see report.md)")
        if result.info is not None and result.info.dropped_rows:
            print(f"left out {result.info.dropped_rows} rows without finite target angles "
                  "and at least one finite measured angle")
        for note in (result.info.notes if result.info is not None else ()):
            if "infinite" in note:
                print(note)
        q = result.info.quality if result.info is not None else {}
        if q:
            print(f"importer trials: {q['trials']}, used {q['used']}, left out {q['excluded']} "
                  f"({', '.join(q['exclude_flags']) or 'no excluding flags'})")
        gs = getattr(result, "group_stats", None)
        if gs is not None and len(gs.differences):
            d = gs.differences
            n_groups = len(gs.groups["group"].unique())
            print(f"groups: {n_groups}, population means in groups.csv; "
                  f"{int((d['verdict'] == 'differs').sum())} of {len(d)} group differences at "
                  f"p < 0.05 ({int((d['verdict_holm'] == 'differs').sum())} after Holm)")
        st = result.info.starts if result.info is not None else {}
        if st and not st["all_starts"]:
            print(f"start position: {st['left_out']} of {st['trials']} trials left out (not "
                  f"starting near rest, {st['max_start_deg']:g} deg; --rest-starts-only)")
        for e in (result.info.empty if result.info is not None else ()):
            print(f"left out {e['source']}" + (f" block {e['block']}" if e["block"] else "")
                  + f": all {e['trials']} trials ({e['reason']})")
    return 0


def _blink_estimates(args) -> list:
    """The recordings' blink events as estimates (fitting/_blinks.py), if any."""
    if not args.data:
        return []
    from gazeshare.fitting._blinks import estimate_blinks

    return estimate_blinks(args.data, format=args.format)


def _write_blinks(args, out, estimates) -> list:
    """The eyes section of the written parameter files from ``estimates``."""
    from gazeshare.fitting._blinks import write_blink_estimates

    return [f"eyes: {line}" for line in write_blink_estimates(out, estimates,
                                                              states=args.blink_states)]
