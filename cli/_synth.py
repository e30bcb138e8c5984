"""``gazeshare synth``: write a synthetic cohort with known truth ."""

from __future__ import annotations

import argparse
import math

FORMAT_CHOICES = {"csv": ("csv",), "parquet": ("parquet",), "both": ("csv", "parquet")}


class _Bad(ValueError):
    pass


def _int(text, minimum):
    try:
        value = int(text)
    except ValueError:
        raise _Bad(f"expected a whole number, got {text!r}") from None
    if value < minimum:
        raise _Bad(f"must be >= {minimum}, got {value}")
    return value


def _float(text, *, positive, most=None):
    try:
        value = float(text)
    except ValueError:
        raise _Bad(f"expected a number, got {text!r}") from None
    if not math.isfinite(value) or value < 0 or (positive and value == 0):
        raise _Bad(f"must be a {'positive' if positive else 'non-negative'} number, got {text!r}")
    if most is not None and value > most:
        raise _Bad(f"must be at most {most:g}, got {text!r}")
    return value


MAX_NOISE_SCALE = 100.0
"""The largest --noise-scale: a hundred times a lab's noise is no recording (1e6 wrote head
pitches of millions of degrees)."""


def _range(text, limit):
    parts = str(text).split(",")
    try:
        lo, hi = (float(p) for p in parts)
    except ValueError:
        raise _Bad(f"expected LOW,HIGH in degrees, got {text!r}") from None
    if not (math.isfinite(lo) and math.isfinite(hi) and -limit <= lo <= hi <= limit):
        raise _Bad(f"expected LOW,HIGH with -{limit} <= LOW <= HIGH <= {limit}, got {text!r}")
    return lo, hi


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("-o", "--out", required=True, metavar="DIR",
                        help="output folder: new, empty, or a cohort gazeshare wrote (else "
                        "--force)")
    parser.add_argument("--subjects", default="20", metavar="N",
                        help="number of subjects (default 20)")
    parser.add_argument("--trials", default="200", metavar="M",
                        help="gaze shifts per subject (default 200)")
    parser.add_argument("--rate", default="120", metavar="HZ",
                        help="sample rate of the recordings table (default 120)")
    parser.add_argument("--duration", default="2", metavar="S",
                        help="length of each trial's recording, baseline included (default 2)")
    parser.add_argument("--seed", default="0", metavar="S",
                        help="random seed (default 0); the same seed gives the same files")
    parser.add_argument("--endpoints", action="store_true",
                        help="endpoint table only (settled pose per trial, no time series)")
    parser.add_argument("--format", choices=sorted(FORMAT_CHOICES), default="both",
                        help="table format (default both)")
    parser.add_argument("--no-lab-formats", action="store_true",
                        help="do not write BVH / gaze.csv lab files")
    parser.add_argument("--lab-subjects", default="2", metavar="K",
                        help="how many subjects also get lab files (default 2)")
    parser.add_argument("--noise-scale", default="1", metavar="F",
                        help="multiply every noise level and event rate (0: noiseless)")
    parser.add_argument("--yaw-range", default="-180,180", metavar="LO,HI",
                        help="target yaw range, degrees (default -180,180; write --yaw-range=-90,90)")
    parser.add_argument("--pitch-range", default="-40,40", metavar="LO,HI",
                        help="target pitch range, degrees (default -40,40)")
    parser.add_argument("--age-effects", choices=("default", "none"), default="default",
                        help="default: the age groups differ (docs/synthetic-data.md); none: "
                        "one share-ratio population for every group (a cohort without an "
                        "age effect, e.g. to check a group comparison's false positives)")
    parser.add_argument("--force", "--overwrite", dest="force", action="store_true",
                        help="write into an existing folder even if it holds files gazeshare "
                        "did not write (or changed since)")
    parser.add_argument("--quiet", action="store_true", help="no progress bar")


def _values(args):
    """Validated option values; a bad one is an InputError naming the flag."""
    from gazeshare.errors import InputError

    checks = {
        "subjects": lambda v: _int(v, 1), "trials": lambda v: _int(v, 1),
        "rate": lambda v: _float(v, positive=True),
        "duration": lambda v: _float(v, positive=True), "seed": lambda v: _int(v, 0),
        "lab_subjects": lambda v: _int(v, 0),
        "noise_scale": lambda v: _float(v, positive=False, most=MAX_NOISE_SCALE),
        "yaw_range": lambda v: _range(v, 180), "pitch_range": lambda v: _range(v, 89),
    }
    out = {}
    for name, check in checks.items():
        try:
            out[name] = check(getattr(args, name))
        except _Bad as exc:
            raise InputError(f"--{name.replace('_', '-')}: {exc}") from None
    return out


def run(args) -> int:
    import os
    import sys

    from tqdm import tqdm

    from gazeshare.data_synthetic import (LabFormats, NoiseModel, sample_cohort,
                                          without_group_effects, write_cohort)
    from gazeshare.data_synthetic._write import check_out_dir
    from gazeshare.errors import InputError

    from ._overwrite import check_folder, record_folder

    v = _values(args)
    check_folder(args.out, force=args.force)  # before sampling: fail at once
    replace = os.path.isdir(args.out)  # the rule above allowed it
    check_out_dir(args.out, overwrite=replace)
    n_samples = round(v["duration"] * v["rate"])
    if not args.endpoints and n_samples < 2:
        raise InputError(f"--duration x --rate gives {n_samples} samples per trial; need >= 2")
    if not args.endpoints and v["subjects"] * v["trials"] * n_samples > 200_000_000:
        raise InputError("--subjects x --trials x samples per trial exceeds 200 million rows; "
                         "use --endpoints or a smaller cohort")
    noise = NoiseModel().scaled(v["noise_scale"])
    lab = LabFormats(subjects=0 if args.no_lab_formats else v["lab_subjects"])
    bar = tqdm(total=v["subjects"], unit="subject", disable=args.quiet, file=sys.stderr,
               desc="synth")
    try:
        cohort = sample_cohort(v["seed"], v["subjects"], v["trials"], rate_hz=v["rate"],
                               duration_s=v["duration"], endpoints_only=args.endpoints,
                               noise=noise, yaw_range_deg=v["yaw_range"],
                               pitch_range_deg=v["pitch_range"], lab=lab, progress=bar.update,
                               age_groups=(without_group_effects()
                                           if args.age_effects == "none" else None))
    finally:
        bar.close()
    if not args.quiet:
        print(f"synth: writing {args.out}", file=sys.stderr)
    files = write_cohort(cohort, args.out, formats=FORMAT_CHOICES[args.format],
                         lab_formats=not args.no_lab_formats, overwrite=replace)
    record_folder(args.out)
    rows = 0 if cohort.recordings is None else len(cohort.recordings)
    print(f"wrote {len(files)} files to {args.out}: {v['subjects']} subjects, "
          f"{len(cohort.endpoints)} trials" + (f", {rows} samples" if rows else ""))
    return 0
