"""``gazeshare figures -o DIR [--params FILE]``: the paper's fig. 5, 6 (and 7) as PNG."""

from __future__ import annotations

import sys
from pathlib import Path


def configure(parser):
    parser.add_argument("-o", "--out", required=True, metavar="DIR",
                        help="folder for the PNGs (created if needed)")
    parser.add_argument(
        "--params", metavar="FILE", help="a gazeshare.params file (default: the paper's values)"
    )
    parser.add_argument(
        "--compare-paper", action="store_true", help="overlay the paper's curves (dashed)"
    )
    from ._overwrite import add_force

    add_force(parser, "PNG files")


def run(args) -> int:
    from gazeshare import model
    from gazeshare.model._figures import share_axis_figure, share_curves_figure
    from gazeshare.model._transition_figure import transition_figure

    from ._overwrite import check_files, record_files

    params = None
    if args.params:
        params = model.load_params(args.params).params
    out = Path(args.out)
    if out.exists() and not out.is_dir():
        raise model.InputError(f"{out}: exists and is not a folder")
    names = ("fig5_yaw_components.png", "fig6_pitch_components.png", "share_curves.png",
             "fig7_transition.png")
    check_files([out / n for n in names], force=args.force)
    out.mkdir(parents=True, exist_ok=True)
    cmp = args.compare_paper
    from gazeshare._io import output_set

    with output_set():  # the four figures of one parameter set replace the old ones together
        written = [
            share_axis_figure(out / names[0], params, axis="yaw", compare_paper=cmp),
            share_axis_figure(out / names[1], params, axis="pitch", compare_paper=cmp),
            share_curves_figure(out / names[2], params, compare_paper=cmp),
            transition_figure(out / names[3], params),
        ]
    record_files(written)
    for path in written:
        print(path, file=sys.stdout)
    return 0
