"""``gazeshare demo``: the paper's weapon-shop scene, with and without reactive attention."""

from __future__ import annotations

import argparse
import sys

from ._run import _positive, open_view, view_address

_positive_float = _positive(float)


def configure(p: argparse.ArgumentParser) -> None:
    p.add_argument("-o", "--out", default="gazeshare-demo", metavar="DIR",
                   help="output folder (default ./gazeshare-demo)")
    p.add_argument("--speed", type=_positive_float, default=2.0, metavar="X",
                   help="session clock speed over wall time (default 2; 1 = real time)")
    p.add_argument("--seed", type=int, default=None,
                   help="random seed (default: the demo's, with which the character looks "
                   "away at both utterance onsets, so the reflex has a movement to show)")
    p.add_argument("--rate", type=_positive_float, default=60.0, metavar="HZ",
                   help="tick rate (default 60)")
    p.add_argument("--params", metavar="P", help="parameter file (default: the paper's values)")
    p.add_argument("--view", metavar="HOST:PORT", nargs="?", const="127.0.0.1:8080",
                   type=view_address, help="watch both runs in the browser as they play, "
                   "side by side (default 127.0.0.1:8080)")
    p.add_argument("--no-espeak", action="store_true",
                   help="use the shipped recordings even when espeak-ng is installed")
    from ._overwrite import add_force

    add_force(p, "output folders")


def _renamed(obj, old: str, new: str):
    if isinstance(obj, str):
        return new + obj[len(old):] if obj.startswith(old) else obj.replace(f" {old}", f" {new}")
    if isinstance(obj, dict):
        return {_renamed(k, old, new): _renamed(v, old, new) for k, v in obj.items()}
    if isinstance(obj, list):
        return [_renamed(v, old, new) for v in obj]
    return obj


def _name_output(tmp, out, summary):
    """The summary as the output folder's: the live sources are named after the media
    files they read (``camera DIR/media/user.avi``), which lay in the temporary folder."""
    import json
    import os

    from gazeshare._io import atomic_write_text

    old, new = os.fspath(tmp), os.fspath(out)
    path = os.path.join(old, "summary.json")
    with open(path, encoding="utf-8") as fh:
        doc = json.load(fh)
    atomic_write_text(path, json.dumps(_renamed(doc, old, new), indent=1) + "\n")
    return _renamed(summary, old, new)


def run(args) -> int:
    from gazeshare.sensors import DEMO_SEED, run_demo

    from ._overwrite import check_folder, record_folder

    params = None
    if args.params:
        from gazeshare.model._paramfile import load_params

        params = load_params(args.params).params
    check_folder(args.out, force=args.force)

    def say(message):
        print(f"gazeshare demo: {message}", file=sys.stderr)

    from gazeshare.runtime import default_scene

    import shutil

    from gazeshare._io import new_temp_dir, swap_in_dir

    view = open_view(args, default_scene(), "demo",
                     titles=("reactive attention", "recognition only"))
    # written into a temporary folder beside the output, which then replaces the output
    # as a whole (one atomic exchange): nothing of an earlier folder stays, and an
    # interrupted run leaves the earlier output as it was
    tmp = new_temp_dir(args.out)
    try:
        seed = DEMO_SEED if args.seed is None else args.seed
        summary = run_demo(tmp, speed=args.speed, seed=seed, rate_hz=args.rate,
                           params=params, use_espeak=False if args.no_espeak else None,
                           progress=say, view=view)
        summary = _name_output(tmp, args.out, summary)
        swap_in_dir(tmp, args.out)
    except OSError as exc:  # a device or tool missing on this machine (espeak-ng, OpenCV ...)
        if isinstance(exc, (FileNotFoundError, IsADirectoryError, PermissionError)):
            raise
        print(f"gazeshare demo: error: {exc}", file=sys.stderr)
        return 1
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
        if view is not None:
            view.close()
    record_folder(args.out)
    for name, run in summary["runs"].items():
        for fault in run["faults"]:
            if "end of file" not in fault:
                say(f"{name}: {fault}")
    by = {}
    for row in summary["latency"]:
        by.setdefault(row["utterance"], {})[row["run"]] = row
    def secs(v):
        return f"{v:.3f} s" if v is not None and v == v else None

    for utt, rows in by.items():
        moves, states = [], []
        for name, row in rows.items():
            label = name.replace("_", " ")
            moves.append(f"{label} " + (secs(row["movement_latency_s"]) or "already looking"))
            states.append(f"{label} {secs(row['response_latency_s']) or 'none'}")
        asr = next(iter(rows.values()))
        rec = f"recogniser {secs(asr['asr_latency_s'])}" if secs(asr["asr_latency_s"]) \
            else "not recognised"
        print(f"{utt!r}: gaze starts toward the user after onset: {', '.join(moves)} "
              f"(attention turns: {', '.join(states)}); {rec}")
    for name, run in summary["runs"].items():
        fired = [r for r in run.get("reflexes", [])
                 if r["fired_s"] is not None and r["fired_s"] == r["fired_s"]]  # not NaN
        if not fired:
            print(f"{name.replace('_', ' ')}: no reflex fired")
        for r in fired:
            print(f"{name.replace('_', ' ')} {r['paper']} {r['reflex']}: {r['cue']} at "
                  f"{r['cue_s']:.3f} s, fired at {r['fired_s']:.3f} s (target_kind "
                  f"{r['target_kind']})")
    print(f"gazeshare demo: wrote {args.out}/latency.md, latency.csv, summary.json and, per run, "
          "trace.csv, motion.bvh, cues.jsonl, timeline.png")
    return 0
