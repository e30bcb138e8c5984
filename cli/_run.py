"""``gazeshare run``: drive a character from a cue log or live sensors (docs/runtime.md)."""

from __future__ import annotations

import argparse
import math
import sys


def _positive(kind):
    def parse(text):
        try:
            value = kind(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
        if not (value > 0 and math.isfinite(value)):
            raise argparse.ArgumentTypeError(f"must be positive, got {text!r}")
        return value

    return parse


def _host_port(text):
    from gazeshare.runtime import parse_host_port

    try:
        return parse_host_port(text)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


def _paced(args, view) -> bool:
    """Whether a replay runs at wall-clock speed: always with the browser view (it shows
    the session as it happens), by default when the pose goes to a VMC receiver (3 s of
    motion sent in 0.06 s is not an animation), otherwise only with --realtime."""
    if view is not None:
        return True
    if args.realtime is None:
        return args.vmc is not None
    return bool(args.realtime)


def view_address(text):
    """``--view [HOST:PORT]``: loopback unless another host is named; port 0 picks a free one."""
    from gazeshare.view import parse_address

    try:
        return parse_address(text)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


def open_view(args, scene, verb, titles=("run",), characters=None):
    """The live browser view of ``--view`` (or None), its address printed on stderr."""
    if args.view is None:
        return None
    from gazeshare.view import LiveView

    view = LiveView(*args.view, scene, titles=titles, characters=characters)
    print(f"gazeshare {verb}: view at {view.url} (open it in a browser)", file=sys.stderr,
          flush=True)
    return view


def _all_files(args) -> bool:
    """Whether every live input named is a file (so the session clock may run faster)."""
    import os
    from pathlib import Path

    for value in (args.head_tracker, args.camera, args.mic):
        if value is None:
            continue
        path = value[7:] if value.startswith("file://") else value
        path = path.split("?", 1)[0] if value is args.head_tracker else path
        if "://" not in path and (os.path.lexists(path) or Path(path).suffix):
            # meant as a file: a FIFO, a device, a loop or a missing file is one line
            # naming it (not "a device runs in real time")
            from gazeshare._io import check_input

            check_input(path, what="an input file")
        if not Path(path).is_file():
            return False
    return True


def configure(p: argparse.ArgumentParser) -> None:
    p.add_argument("--params", metavar="P", help="parameter file (default: the paper's values)")
    p.add_argument("--scene", metavar="S", help="scene JSON (default: the packaged weapon shop)")
    p.add_argument("--cues", metavar="LOG.jsonl", help="replay this cue log (JSON Lines)")
    p.add_argument("--trace", metavar="OUT.csv", help="write the per-tick trace CSV")
    p.add_argument("--bvh", metavar="OUT.bvh", help="write a BVH recording of the motion")
    p.add_argument("--vmc", metavar="HOST:PORT", nargs="?", const="127.0.0.1:39539",
                   type=_host_port, help="send the pose over VMC/OSC (default "
                   "127.0.0.1:39539; a --cues replay then runs in real time, as a receiver "
                   "expects; --no-realtime sends it as fast as it is computed)")
    p.add_argument("--view", metavar="HOST:PORT", nargs="?", const="127.0.0.1:8080",
                   type=view_address, help="show the session in the browser as it runs "
                   "(default 127.0.0.1:8080; a --cues replay then runs in real time)")
    p.add_argument("--timeline", metavar="OUT.png", help="draw a timeline figure (paper fig. 12)")
    p.add_argument("--seconds", type=_positive(float), metavar="S",
                   help="session length (default: replay to 2 s after the last cue; "
                   "live: until every file input has ended plus 2 s, or Ctrl-C; "
                   "no cues: 10 s)")
    p.add_argument("--rate", type=_positive(float), default=60.0, metavar="HZ",
                   help="tick rate (default 60)")
    p.add_argument("--seed", type=int, default=0, help="random seed (default 0)")
    p.add_argument("--realtime", action=argparse.BooleanOptionalAction, default=None,
                   help="replay at wall-clock speed (default: with --vmc or --view; --view "
                   "always does)")
    p.add_argument("--no-reactive", action="store_true",
                   help="no reflexive attention (paper's video 1): only recognised words count")
    p.add_argument("--no-dialogue", action="store_true",
                   help="do not answer asr cues from the scene's dialogue script")
    p.add_argument("--characters", type=_positive(int), default=1, metavar="N",
                   help="run N characters vectorised: the trace gets a character column "
                   "(one row per character per tick), --bvh writes OUT_0.bvh ... OUT_<N-1>.bvh, "
                   "--vmc sends character i to PORT+i; the timeline shows character 0")
    live = p.add_argument_group("live sensors (instead of --cues)")
    live.add_argument("--head-tracker", metavar="URL",
                      help="opentrack://HOST:PORT (default 127.0.0.1:4242), lsl://NAME, "
                      "lsl://?type=TYPE, hatire://PORT (serial, e.g. hatire:///dev/ttyUSB0), "
                      "or a head-track CSV file; options as a query string: "
                      "?yaw_sign=-1&pitch_sign=-1 (flip the tracker's signs), &model=eq9 "
                      "(the paper's linear eq. 9 instead of the exact ray), &rate=60, "
                      "&silence_s=2, e.g. opentrack://127.0.0.1:4242?yaw_sign=-1&model=eq9")
    live.add_argument("--camera", metavar="0|FILE", help="webcam index or a video file")
    live.add_argument("--mic", metavar="default|FILE.wav", help="microphone or a WAV file")
    live.add_argument("--record-cues", metavar="LOG.jsonl", help="record the live cues")
    live.add_argument("--speed", type=_positive(float), default=1.0, metavar="X",
                      help="file inputs only: replay them X times faster than real time "
                      "(the session clock's speed; default 1)")
    from ._overwrite import add_force

    add_force(p, "output files (--trace, --bvh, --timeline, --record-cues)")


def _flush_first(cues, pending, say):
    """The cues of a log; the warnings held back until its first valid cue go out then."""
    for cue in cues:
        while pending:
            say(pending.pop(0))
        yield cue


def _no_valid_cue(parser) -> str:
    """One line for a cue log without a single valid cue: the count and the first problem."""
    if not parser.bad_total:
        return f"{parser.source}: no cue in it (an empty log); nothing was written"
    where, kind, what = parser.first_bad or ("", "", "see above")
    line = f", the first on line {where.lstrip(':')}" if where.lstrip(":").isdigit() else ""
    return (f"{parser.source}: no valid cue in it ({parser.bad_total} bad line(s){line}: "
            f"{kind}: {what}); nothing was written")


def _input_files(args) -> dict:
    """The files a run reads (an output may not be one of them)."""
    live = [v[7:] if v.startswith("file://") else v
            for v in (args.head_tracker, args.camera, args.mic) if v is not None]
    live = [v.split("?", 1)[0] for v in live if "://" not in v]
    return {"--params": args.params, "--scene": args.scene, "--cues": args.cues,
            "live input": live}


def _output_files(args) -> list:
    from gazeshare.runtime import character_paths

    files = [args.trace, args.timeline, args.record_cues]
    files += character_paths(args.bvh, args.characters) if args.bvh else []
    return [f for f in files if f]


def run(args) -> int:
    from gazeshare.errors import InputError
    from gazeshare.runtime import (
        BvhSink, Controller, CueParser, TimelineRecorder, TraceSink, VmcSink, character_paths,
        default_scene, iter_cue_file, load_scene, run_session, timeline_figure,
    )

    live_wanted = any(v is not None for v in (args.head_tracker, args.camera, args.mic))
    outputs_wanted = any(v is not None for v in (args.trace, args.bvh, args.vmc, args.timeline,
                                                 args.view, args.record_cues))
    if live_wanted and args.cues:
        raise InputError("--cues replays a log; it cannot be combined with live sensors "
                         "(--head-tracker/--camera/--mic)")
    if args.record_cues and not live_wanted:
        raise InputError("--record-cues needs a live sensor (--head-tracker, --camera or --mic)")
    if args.speed != 1.0:
        if not live_wanted:
            raise InputError("--speed paces file inputs (--mic/--camera/--head-tracker "
                             "FILE); a --cues replay already runs as fast as it can")
        if not _all_files(args):
            raise InputError("--speed needs every live input to be a file (a device runs "
                             "in real time)")

    if args.cues:
        from gazeshare._io import check_input

        check_input(args.cues, what="a cue log")
    from ._overwrite import check_files, record_files

    check_files(_output_files(args), force=args.force, inputs=_input_files(args))  # before anything runs
    if args.params:
        from gazeshare.model import load_params

        params = load_params(args.params).params
    else:
        from gazeshare.model import paper_params

        params = paper_params()
    scene = load_scene(args.scene) if args.scene else default_scene()

    from gazeshare._io import one_line

    pending = []  # a cue log's warnings wait for its first valid cue (see below)

    def say(message):
        print(f"gazeshare run: warning: {one_line(message)}", file=sys.stderr)

    def warn(message):
        if args.cues and not any(parser.counts.values()):
            pending.append(message)
            return
        while pending:
            say(pending.pop(0))
        say(message)

    ctl = Controller(params, scene, n_characters=args.characters, rate_hz=args.rate,
                     seed=args.seed, reactive=not args.no_reactive,
                     dialogue=not args.no_dialogue, record_events=bool(args.timeline or args.view))
    parser = CueParser(scene, warn=warn, source=args.cues or "live")

    shown = min(args.characters, 4)  # the view shows up to 4 characters side by side
    view = open_view(args, scene, "run", characters=tuple(range(shown)),
                     titles=("run",) if shown == 1 else
                     tuple(f"character {i}" for i in range(shown)))
    # (a busy port refuses before anything opens)
    live = None
    if live_wanted:
        try:
            from gazeshare.sensors import open_live_source
        except ImportError:
            print("gazeshare run: error: live sensors are not available "
                  "(gazeshare.sensors.open_live_source is missing)", file=sys.stderr)
            if view is not None:
                view.close()
            return 1
        try:
            live = open_live_source(head_tracker=args.head_tracker, camera=args.camera,
                                    mic=args.mic, scene=scene, record_cues=args.record_cues,
                                    speed=args.speed)
        except BaseException:
            if view is not None:
                view.close()
            raise

    sinks = []
    recorder = None
    ok = False
    if view is not None:
        sinks += view.sinks
    try:
        n = args.characters
        if args.trace:
            sinks.append(TraceSink(args.trace, n_characters=n))
        if args.bvh:
            for i, path in enumerate(character_paths(args.bvh, n)):
                sinks.append(BvhSink(path, args.rate, scene.character_eye_height_m,
                                     character=i))
        if args.vmc:
            host, port = args.vmc
            if port + n - 1 > 65535:
                raise InputError(f"--vmc {host}:{port}: {n} characters need the ports "
                                 f"{port}-{port + n - 1}, beyond 65535")
            for i in range(n):  # one VMC stream (one avatar) per port
                try:
                    sinks.append(VmcSink(host, port + i, scene=scene,
                                         eye_height_m=scene.character_eye_height_m,
                                         character=i))
                except OSError as exc:  # an unknown host, no route: name the flag
                    from gazeshare._optional import MissingDependency

                    if isinstance(exc, MissingDependency):
                        raise
                    raise InputError(f"--vmc {host}:{port + i}: cannot send there "
                                     f"({one_line(exc.strerror or exc)})") from None
        if args.timeline:
            recorder = TimelineRecorder()
            sinks.append(recorder)
        cues = _flush_first(iter_cue_file(args.cues, parser), pending, say) if args.cues \
            else None
        seconds = args.seconds
        if seconds is None and cues is None and live is None:
            seconds = 10.0
        try:
            summary = run_session(ctl, cues, parser=parser, live=live, seconds=seconds,
                                  realtime=_paced(args, view), sinks=sinks)
            if cues is not None and not any(parser.counts.values()):
                # a file of nothing but bad lines (or of nothing) is not a cue log: refused,
                # nothing written
                pending.clear()
                raise InputError(_no_valid_cue(parser))
            while pending:  # a log with valid cues: its early warnings, in order
                say(pending.pop(0))
        except KeyboardInterrupt:
            if live is None:
                raise
            from gazeshare.runtime import SessionSummary

            summary = SessionSummary(ticks=ctl.k, seconds=ctl.k * ctl.dt, rate_hz=ctl.rate_hz,
                                     cues=dict(parser.counts), bad=dict(parser.bad),
                                     characters=ctl.n)
        ok = True
    finally:
        if live is not None:
            live.close()
            for fault in getattr(live, "faults", ()) or ():
                warn(str(fault))
        from gazeshare._io import output_set

        with output_set():  # the trace and the BVH files replace the old ones as one set
            for sink in sinks:
                sink.close(ok)
        if view is not None:
            view.close()
    if recorder is not None:
        timeline_figure(args.timeline, recorder, ctl.events,
                        title=f"{scene.name}: {'reactive' if ctl.reactive else 'no reactive'} "
                        f"attention (seed {args.seed})")
    record_files(_output_files(args))
    print(f"gazeshare run: {summary.line()}")
    # say what a run without input or output did, and what to give it (stdout: it is the
    # result, not a diagnostic)
    if cues is None and live is None:
        print(f"gazeshare run: no input given: the character idled for {seconds:g} s with "
              "nobody there (give --cues LOG.jsonl, or a live --mic, --camera or "
              "--head-tracker)")
    if not outputs_wanted:
        print("gazeshare run: no output asked for: nothing was written (give --trace OUT.csv, "
              "--bvh OUT.bvh, --vmc, --timeline OUT.png or --view)")
    return 0
