"""``gazeshare view``: the character in the browser, replayed from files, or the share-model
explorer (no file)."""

from __future__ import annotations

import argparse
import math
import sys
import time

from ._run import _positive, view_address


def configure(p: argparse.ArgumentParser) -> None:
    p.add_argument("files", nargs="*", metavar="FILE",
                   help="a trace CSV, a BVH recording, a cue log (.jsonl) or a demo folder "
                   "(several: side by side); none: the share-model explorer")
    p.add_argument("--params", metavar="P.json",
                   help="parameter file: the explorer's start values, bands and verdict, or "
                   "the parameters a cue log is replayed with (default: the paper's values)")
    p.add_argument("--scene", metavar="S", help="scene JSON (default: the packaged weapon shop)")
    p.add_argument("--serve", metavar="HOST:PORT", type=view_address,
                   default=("127.0.0.1", 8080),
                   help="where the view listens (default 127.0.0.1:8080; port 0: any free port)")
    p.add_argument("--seconds", type=_positive(float), metavar="S",
                   help="stop the view after S seconds (default: until Ctrl-C)")
    p.add_argument("--open", action="store_true", help="open the page in the system's browser")
    p.add_argument("--at", type=float, default=0.0, metavar="T",
                   help="replay: start at T seconds")
    p.add_argument("--paused", action="store_true",
                   help="replay: do not start playing when the first browser connects")
    p.add_argument("--no-reactive", action="store_true",
                   help="replay a cue log without reactive attention (the paper's baseline)")
    p.add_argument("--seed", type=int, default=0, help="cue log replay: random seed (default 0)")


def run(args) -> int:
    from gazeshare.errors import InputError
    from gazeshare.runtime import default_scene, load_scene

    browser = _find_browser() if args.open else None  # before anything starts
    scene = load_scene(args.scene) if args.scene else default_scene()
    pfile = None
    if args.params:
        from gazeshare.model import load_params

        pfile = load_params(args.params)
    if args.files:
        from gazeshare.view._recordings import read_any
        from gazeshare.view._replay import ReplayView

        def warn(message):
            print(f"gazeshare view: warning: {message}", file=sys.stderr)

        recordings = []
        for f in args.files:
            recordings += read_any(f, params=pfile.params if pfile else None, scene=scene,
                                   seed=args.seed, reactive=not args.no_reactive, warn=warn)
        if not args.at >= 0 or not math.isfinite(args.at):
            raise InputError(f"--at must be a finite number of seconds >= 0, got {args.at:g}")
        view = ReplayView(recordings, scene, host=args.serve[0], port=args.serve[1],
                          autoplay=not args.paused, start_s=args.at)
        what = ", ".join(r.name for r in recordings)
    else:
        from gazeshare.view._explorer import ExplorerView

        view = ExplorerView(pfile, host=args.serve[0], port=args.serve[1])
        what = f"share-model explorer ({args.params or 'the paper values'})"
    try:
        print(f"gazeshare view: {what} at {view.url} "
              f"({'for %g s' % args.seconds if args.seconds else 'Ctrl-C to stop'})",
              file=sys.stderr, flush=True)
        if browser is not None and not browser.open(view.url):
            print(f"gazeshare view: warning: the browser did not open; open {view.url} by "
                  "hand", file=sys.stderr)
        try:
            if args.seconds:
                time.sleep(args.seconds)
            else:
                while True:
                    time.sleep(3600)
        except KeyboardInterrupt:
            pass
    finally:
        view.close()
    return 0


def _find_browser():
    import webbrowser

    from gazeshare.errors import InputError

    try:
        return webbrowser.get()
    except webbrowser.Error:
        raise InputError("--open: no web browser found on this machine; leave --open out and "
                         "open the printed address by hand (or set BROWSER)") from None
