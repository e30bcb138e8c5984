"""The JavaScript runtime's tick cost in Node beside the Python runtime's (issue 29).

``python benchmarks/bench_web.py [--seconds S]``: for 1 and 100 characters, microseconds per
tick (median / best of 3) over the weapon-shop cue log tiled to S seconds at 60 Hz (cues
parsed beforehand) and with no cues, in Node (benchmarks/bench_web_tick.mjs) and in Python
(bench_runtime.per_tick_us, the same loop). Target: <= 20 us per tick for one character in
Node. Needs ``node`` on the PATH.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))

from bench_runtime import per_tick_us  # noqa: E402


def node_us(seconds, counts):
    node = shutil.which("node")
    if node is None:
        raise SystemExit("bench_web.py: node is not on the PATH")
    out = subprocess.run([node, str(HERE / "bench_web_tick.mjs"), str(seconds), *map(str, counts)],
                         check=True, capture_output=True, text=True).stdout
    return {(r["characters"], r["cues"]): (r["median_us"], r["best_us"])
            for r in map(json.loads, out.splitlines())}


def python_us(seconds, n, cues):
    runs = sorted(per_tick_us(n, seconds, cues=cues) for _ in range(3))
    return runs[1], runs[0]


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=120.0, help="session length per run (default 120)")
    args = ap.parse_args()
    print(f"load average before {', '.join(f'{x:.2f}' for x in os.getloadavg())} on {os.cpu_count()} cores")
    counts = (1, 100)
    js = node_us(args.seconds, counts)
    print(f"{'us/tick, median / best of 3':44} {'Node':>15} {'Python':>15} {'Python/Node':>11}  target")
    for n in counts:
        for cues in (False, True):
            py = python_us(args.seconds, n, cues)
            j = js[(n, cues)]
            label = f"{n} character{'s' if n > 1 else ''}, {'weapon-shop cues 27/s' if cues else 'no cues'}"
            target = "<= 20 (Node)" if n == 1 else ""
            print(f"{label:44} {j[0]:7.1f} / {j[1]:5.1f} {py[0]:7.1f} / {py[1]:5.1f} {py[0] / j[0]:10.1f}x  {target}")
    print(f"load average after {', '.join(f'{x:.2f}' for x in os.getloadavg())}; shared machine")


if __name__ == "__main__":
    main()
