"""Write the golden traces of the JavaScript runtime's tests with the Python CLI.

``python web/test/golden/make_golden.py [OUT_DIR]`` (default: web/test/golden/cases):
for each case, ``gazeshare run`` on its cue log, parameters, scene, seed and character
count, writing ``trace.csv.gz`` (the CLI's trace), ``full.csv.gz`` (the same columns at full
precision), ``draws.json`` (the random draws it made) and ``args.json`` (the arguments,
paths relative to the repository root). tests/test_web.py regenerates them in a temporary
folder and has the JavaScript tests replay them, so a change to either runtime that breaks
the other fails the suite.
"""

from __future__ import annotations

import gzip
import json
import math
import random
import shutil
import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent
ROOT = HERE.parents[2]
sys.path.insert(0, str(HERE))

import record  # noqa: E402

SHOP = "tests/data/runtime/weapon_shop_cues.jsonl"
MIXED = "web/test/golden/mixed_cues.jsonl"
SCENE = "web/test/golden/plain_scene.json"
FITTED = "tests/data/params/fitted_subject.json"

CASES = {
    "shop_seed0": ["--cues", SHOP],
    "shop_seed7_x3": ["--cues", SHOP, "--seed", "7", "--characters", "3"],
    "shop_fitted": ["--cues", SHOP, "--params", FITTED, "--seed", "3"],
    "shop_no_reactive": ["--cues", SHOP, "--no-reactive", "--seed", "1"],
    "mixed_50hz": ["--cues", MIXED, "--seed", "11", "--rate", "50"],
    "mixed_scene_x10": ["--cues", MIXED, "--scene", SCENE, "--seed", "5", "--characters", "10",
                        "--seconds", "15",
                        "--params", FITTED],
}


def mixed_cues(seed: int = 4) -> list:
    """A cue log that exercises every rule: sensor-marked utterances with louder blocks,
    plain loud speech, motion (medium and high), gaze on the face (mutual gaze), dwells on
    points of interest (joint attention), lost gaze, the user's face moving, the
    character's own speech with and without a known duration, and asr replies."""
    rng = random.Random(seed)
    out = []
    t = 0.0

    def add(**cue):
        out.append({"t": round(cue.pop("t"), 3), **cue})

    while t < 40.0:
        kind = rng.choice(["utter", "loud", "motion", "gaze_face", "dwell", "face", "speak", "asr"])
        if kind == "utter":
            add(t=t, type="speech_level", dbfs=-40.0 + rng.random() * 5, event="onset")
            for j in range(1, rng.randint(3, 12)):
                add(t=t + 0.05 * j, type="speech_level", dbfs=-45.0 + rng.random() * 25)
            t += 0.05 * 12
            add(t=t, type="speech_level", dbfs=-60.0, event="offset")
        elif kind == "loud":
            for j in range(rng.randint(2, 10)):
                add(t=t + 0.1 * j, type="speech_level", dbfs=-38.0 + rng.random() * 20)
            t += 1.0
        elif kind == "motion":
            add(t=t, type="motion", amount=rng.choice([0.04, 0.07, 0.3]),
                camera_px=[rng.uniform(0, 640), rng.uniform(0, 480)])
        elif kind == "gaze_face":
            for j in range(rng.randint(5, 30)):
                add(t=t + 0.1 * j, type="user_gaze", scene_m=[0.02, -0.01, 0.0])
            t += 3.0
        elif kind == "dwell":
            target = rng.choice([[1.0, 0.3, -0.6], [-0.8, 0.1, 0.6], [0.1, 0.2, -1.5]])
            for j in range(rng.randint(10, 60)):
                jitter = [c + rng.uniform(-0.05, 0.05) for c in target]
                add(t=t + 0.1 * j, type="user_gaze", scene_m=jitter)
            t += 6.5
        elif kind == "face":
            add(t=t, type="user_face", camera_px=[320 + rng.uniform(-60, 60), 369 + rng.uniform(-30, 30)])
        elif kind == "speak":
            if rng.random() < 0.5:
                add(t=t, type="character_speech", state="start", duration_s=round(rng.uniform(0.5, 3), 2))
            else:
                add(t=t, type="character_speech", state="start")
                add(t=t + rng.uniform(0.5, 3), type="character_speech", state="end")
            t += 2.0
        else:
            add(t=t, type="asr", text=rng.choice(["Hello there!", "how much is the spear?", "nice day"]))
        t += rng.uniform(0.1, 1.5)
    out.sort(key=lambda c: c["t"])
    return out


def plain_scene() -> dict:
    """A scene without idle targets (the built-in idle points) and with its own settings."""
    return {
        "format": "gazeshare.scene", "schema_version": 1, "name": "plain",
        "virtual_camera": {"position_m": [0.1, 0.05, 1.4]},
        "points_of_interest": {"box": {"position_m": [0.5, -0.3, 0.4], "importance": "high"}},
        "controller": {"motion_hold_s": 0.6, "speech_onset_hold_s": 0.8, "cue_timeout_s": 0.3,
                       "retarget_threshold_deg": 1.0, "mutual_gaze_aversion_probability": 0.6},
        "dialogue": {"reply_delay_s": 0.2,
                     "rules": [{"match": "hello", "reply": "Hi.", "duration_s": 0.9}]},
    }


def write_inputs() -> None:
    """The committed inputs the cases use (deterministic: rewritten identically)."""
    lines = "".join(json.dumps(c) + "\n" for c in mixed_cues())
    (ROOT / MIXED).write_text(lines, encoding="utf-8")
    (ROOT / SCENE).write_text(json.dumps(plain_scene(), indent=1) + "\n", encoding="utf-8")


def make_case(name: str, args: list, out_dir: Path) -> None:
    case = out_dir / name
    case.mkdir(parents=True, exist_ok=True)
    trace = case / "trace.csv"
    full = case / "full.csv"
    full_args = [a if not a.endswith((".jsonl", ".json")) else str(ROOT / a) for a in args]
    code = record.main([str(case / "draws.json"), str(full), "--", *full_args,
                        "--trace", str(trace), "--force"])
    if code:
        raise SystemExit(f"gazeshare run failed for case {name} (exit {code})")
    for path in (trace, full):
        with open(path, "rb") as src, gzip.GzipFile(str(path) + ".gz", "wb", mtime=0) as dst:
            shutil.copyfileobj(src, dst)
        path.unlink()
    (case / ".gazeshare-written.json").unlink(missing_ok=True)
    (case / "args.json").write_text(json.dumps(args) + "\n", encoding="utf-8")


def main(argv) -> int:
    if argv:  # a fresh set from the committed inputs (tests/test_web.py)
        out_dir = Path(argv[0])
    else:  # the committed set, inputs included
        out_dir = HERE / "cases"
        write_inputs()
    for name, args in CASES.items():
        make_case(name, args, out_dir)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
