"""``gazeshare import``: raw recordings (BVH, Pupil Labs, Salient360, XDF, or any
layout through ``--columns MAP.json``) to the measurement tables
(docs/conventions.md), one trial per detected gaze shift (``--no-segment``: the
continuous recording).

``-o TABLE.csv`` (or ``.parquet``) writes the recording table there, the endpoint
table beside it as ``TABLE.endpoints.csv`` and a sidecar ``TABLE.import.json``
(sources, head reference, clock alignment, segmentation thresholds, notes).
``--endpoints`` writes only the endpoint table, to ``TABLE`` itself.
"""

from __future__ import annotations

import argparse
import math
import sys

FORMATS = ("auto", "bvh", "neon", "pupil-core", "salient360", "xdf")


def _float(text):
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
    if not math.isfinite(value):
        raise argparse.ArgumentTypeError(f"expected a finite number, got {text!r}")
    return value


def _positive(text):
    value = _float(text)
    if value <= 0:
        raise argparse.ArgumentTypeError(f"must be positive, got {text!r}")
    return value


def _subject_id(text):
    # an id goes into every row of the tables and into file names of the calibration
    if not text.strip():
        raise argparse.ArgumentTypeError("must not be empty")
    if any(not c.isprintable() for c in text):
        raise argparse.ArgumentTypeError(f"must be printable text (no line breaks or control "
                                         f"characters), got {text!r}")
    return text


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "files",
        nargs="+",
        metavar="FILES",
        help="recordings: .bvh, Neon/Invisible gaze.csv (+ imu.csv) or its folder, "
        "Pupil Core gaze_positions.csv (+ head_pose_tracker_poses.csv), Salient360 "
        "raw CSV, .xdf",
    )
    parser.add_argument(
        "-o",
        "--out",
        required=True,
        metavar="TABLE",
        help="output table, .csv or .parquet (the endpoint table goes beside it "
        "as TABLE.endpoints.csv unless --endpoints)",
    )
    parser.add_argument(
        "--format",
        choices=FORMATS,
        default="auto",
        help="input format (default: detected from names and headers)",
    )
    parser.add_argument(
        "--skeleton",
        metavar="MAP",
        help="BVH skeleton: a shipped mapping (hips-spine-chest, cmu, mixamo, "
        'spine-only) or a JSON file {"pelvis": ..., "chest": ..., "head": ...}',
    )
    parser.add_argument(
        "--offset-s",
        type=_float,
        metavar="X",
        help="seconds added to the timestamps of the second stream (head / body) "
        "to align it with the first (eye)",
    )
    parser.add_argument(
        "--rate",
        type=_positive,
        metavar="HZ",
        help="common time base (default: the fastest stream's rate)",
    )
    parser.add_argument(
        "--subject", metavar="ID", type=_subject_id, help="subject id for all files (default: file or folder name)"
    )
    parser.add_argument(
        "--endpoints",
        action="store_true",
        help="write only the endpoint table (settled pose per trial) to TABLE",
    )
    parser.add_argument(
        "--onsets",
        metavar="CSV",
        help="known target onsets (onset_s or onset_timestamp_ns, optional trial, "
        "target_yaw_deg, target_pitch_deg): one trial per onset, time from the onset",
    )
    parser.add_argument(
        "--no-trials-file",
        action="store_true",
        help="ignore a trials.csv beside gaze.csv + .bvh (detect shifts instead)",
    )
    parser.add_argument("--eye-stream", metavar="NAME", help="XDF: eye stream name or type")
    parser.add_argument("--head-stream", metavar="NAME", help="XDF: head stream name or type")
    parser.add_argument(
        "--onset-speed",
        type=_positive,
        metavar="DEG_S",
        help="gaze speed that starts a shift (default 40 deg/s)",
    )
    parser.add_argument(
        "--offset-speed",
        type=_positive,
        metavar="DEG_S",
        help="gaze speed that ends a shift (default 15 deg/s)",
    )
    parser.add_argument(
        "--min-amplitude",
        type=_positive,
        metavar="DEG",
        help="smallest gaze shift kept as a trial (default 5 deg)",
    )
    parser.add_argument(
        "--no-units-check",
        action="store_true",
        help="accept angle columns whose whole range fits in +-pi (degrees that barely move)",
    )
    parser.add_argument(
        "--columns",
        metavar="MAP.json",
        help="read files in no known layout (CSV/TSV with any delimiter, Parquet, MATLAB "
        ".mat v5/v7.3, HDF5) through a column map (docs/importers.md)",
    )
    parser.add_argument(
        "--no-segment",
        action="store_true",
        help="write the continuous recording (aligned streams, one row per sample, "
        "time_s from the common start) instead of cutting it into trials",
    )
    parser.add_argument("--quiet", action="store_true", help="no summary on stderr")
    from ._overwrite import add_force

    add_force(parser, "tables")


def run(args) -> int:
    from gazeshare.importers import SegmentOptions, read_recordings, write_tables
    from gazeshare.errors import InputError

    seg = {}
    for flag, field in (
        ("onset_speed", "onset_speed_deg_s"),
        ("offset_speed", "offset_speed_deg_s"),
        ("min_amplitude", "min_amplitude_deg"),
    ):
        if getattr(args, flag) is not None:
            seg[field] = getattr(args, flag)
    try:
        options = SegmentOptions(**seg)
    except ValueError as exc:
        raise InputError(f"segmentation options: {exc}") from None
    if not str(args.out).lower().endswith((".csv", ".parquet")):
        raise InputError(f"{args.out}: output must end in .csv or .parquet")
    from gazeshare.importers._read import table_paths

    from gazeshare._io import output_set

    from ._overwrite import check_files, record_files

    check_files(table_paths(args.out).values(), force=args.force,
                inputs={"input": list(args.files), "--skeleton": args.skeleton,
                        "--columns": args.columns, "--onsets": args.onsets})
    reader = {}
    if args.eye_stream:
        reader["eye_stream"] = args.eye_stream
    if args.head_stream:
        reader["head_stream"] = args.head_stream
    if args.no_segment and (args.endpoints or args.onsets):
        raise InputError("--no-segment writes the continuous recording: it takes neither "
                         "--endpoints nor --onsets")
    rec, end, info = read_recordings(
        args.files,
        format=args.format,
        skeleton=args.skeleton,
        offset_s=args.offset_s,
        rate_hz=args.rate,
        subject=args.subject,
        segment=False if args.no_segment else options,
        onsets=args.onsets,
        use_trials_file=not args.no_trials_file,
        columns=args.columns,
        check_units=not args.no_units_check,
        **reader,
    )
    if args.no_segment:
        with output_set():  # the files replace the old ones as one set
            written = write_tables(rec, end, info, args.out)
        record_files(written)
        if not args.quiet:
            for s in info["sources"]:
                span = ("one row per trial" if s["duration_s"] is None
                        else f"{s['duration_s']:.1f} s")
                print(f"{s['path']}: {s['format']}, {span}, continuous "
                      f"({', '.join(s['channels'])})", file=sys.stderr)
            print("wrote " + ", ".join(str(p) for p in written), file=sys.stderr)
        return 0
    if len(end) == 0:
        raise InputError(
            f"{', '.join(map(str, args.files))}: no gaze shifts found ("
            + "; ".join(_found(s, end) for s in info["sources"])
            + "); lower --onset-speed/--offset-speed/--min-amplitude, or --no-segment "
            "for the continuous table"
        )
    per_trial = len(rec) == 0  # a column map without time_s: one row per trial, no recording
    if per_trial:
        from gazeshare.fitting import check_table

        # what calibrate will check, before anything is written
        check_table(end, f"{', '.join(map(str, args.files))} (through {args.columns})",
                    csv=False)
    with output_set():  # the table, endpoints and sidecar replace the old ones as one set
        written = write_tables(rec, end, info, args.out,
                               endpoints_only=args.endpoints or per_trial)
    record_files(written)
    if not args.quiet:
        for s in info["sources"]:
            span = ("one row per trial" if s["duration_s"] is None
                    else f"{s['duration_s']:.1f} s")  # an endpoint column map: no time
            print(
                f"{s['path']}: {s['format']}, {span}, {_found(s, end)}, "
                f"head {'on torso' if s['head_reference'] == 'torso' else 'in world'}, "
                f"{_clock(s)}",
                file=sys.stderr,
            )
            lat = (s["segmentation_used"] or {}).get("head_latency_s") or {}
            if lat.get("n"):
                ms = lat["median"] * 1000
                print(
                    f"  head movement onset {abs(ms):.0f} ms {'after' if ms >= 0 else 'before'} "
                    f"the eye's (median of {lat['n']} shifts): the person's eye-head latency, "
                    "not a clock error",
                    file=sys.stderr,
                )
            lag = (s["alignment"] or {}).get("residual_lag_s")
            if _two_clocks(s) and lag is not None and abs(lag) > 0.01 and args.offset_s is None:
                print(
                    f"  the head clock looks {abs(lag) * 1000:.0f} ms "
                    f"{'early' if lag > 0 else 'late'} against the eye clock (VOR during "
                    f"fixations): rerun with --offset-s {lag:.3f} to align it",
                    file=sys.stderr,
                )
        print("wrote " + ", ".join(str(p) for p in written), file=sys.stderr)
    return 0


def _two_clocks(s) -> bool:
    if not s["alignment"]:  # an endpoint table read through a column map: no clock at all
        return False
    return not str(s["alignment"]["residual_method"]).startswith("single clock")


def _usable(s, end):
    """How many of a source's shifts ``gazeshare calibrate`` fits by default: those without
    an excluding quality flag (fitting's EXCLUDE_FLAGS; the other flags only describe)."""
    from gazeshare.fitting import EXCLUDE_FLAGS

    if end is None or not len(end) or "quality" not in end.columns:
        return None
    rows = end[end["subject"].astype(str) == str(s.get("subject"))]
    flags = rows["quality"].fillna("").astype(str).str.split(";")
    return int(flags.map(lambda f: not set(f) & set(EXCLUDE_FLAGS)).sum())


def _found(s, end=None) -> str:
    """'N shifts (U usable by calibrate, M without a flag; thresholds ... used)' of one
    source of the sidecar."""
    u = s.get("segmentation_used") or {}
    usable = _usable(s, end)
    out = (f"{s['n_trials']} shifts ("
           + (f"{usable} usable by calibrate, " if usable is not None else "")
           + f"{s['n_ok']} without a quality flag")
    if u:
        def num(key, spec):  # None where the data gave no value (e.g. no finite samples)
            v = u.get(key)
            return "?" if v is None else format(v, spec)

        out += (f"; thresholds used {num('onset_speed_deg_s', '.0f')}/"
                f"{num('offset_speed_deg_s', '.0f')} deg/s, noise "
                f"{num('noise_speed_deg_s', '.1f')} deg/s")
        if u.get("stride_s"):
            out += f", walking {100 * u['walking_fraction']:.0f}% (smoothed over a {u['stride_s']:.2f} s stride)"
        gone = u.get("left_out") or {}
        if gone:
            out += ", left out: " + ", ".join(f"{v} {k.replace('_', ' ')}" for k, v in gone.items())
    return out + ")"


def _clock(s) -> str:
    a = s["alignment"]
    if not a:
        return "no clock (one row per trial)"
    if not _two_clocks(s):
        return "one clock (no clock offset to estimate)"
    # a clocks.json beside the recording gives the offset: the VOR check only confirms it
    known = next((n for n in s.get("notes") or () if "(clocks.json)" in str(n)), None)
    lag = a["residual_lag_s"]
    if known is not None:
        head = "clock offset from clocks.json"
        return head + (f", residual {lag * 1000:+.0f} ms (VOR)" if lag is not None else
                       " (the VOR check found too little to confirm it)")
    if lag is None:
        return "clock offset unknown (" + str(a["residual_method"]).removeprefix("unknown: ") + ")"
    return f"residual clock offset {lag * 1000:+.0f} ms (VOR)"
