// The tick cost of the JavaScript runtime (web/) in Node: ``node benchmarks/bench_web_tick.mjs
// SECONDS N [N ...]`` prints one JSON line per character count: microseconds per tick
// (median and best of 3 runs) over the weapon-shop cue log tiled to SECONDS at 60 Hz, with the
// cues parsed beforehand (as bench_runtime.py times the Python tick), and without cues.
// bench_web.py runs it beside the Python runtime.

import fs from "node:fs";
import path from "node:path";
import { fileURLToPath } from "node:url";
import { Controller, CueParser, defaultScene } from "../web/src/index.js";

const ROOT = path.resolve(path.dirname(fileURLToPath(import.meta.url)), "..");
const LOG = path.join(ROOT, "tests/data/runtime/weapon_shop_cues.jsonl");
const PERIOD_S = 20.0;
const [seconds, ...counts] = process.argv.slice(2).map(Number);

function tiledCues(parser, seconds) {
  const base = fs.readFileSync(LOG, "utf-8").trim().split("\n").map((l) => JSON.parse(l));
  const out = [];
  for (let offset = 0; offset < seconds; offset += PERIOD_S) {
    for (const c of base) {
      const t = c.t + offset;
      if (t >= seconds) return out;
      const cue = parser.parse({ ...c, t });
      if (cue !== null) out.push(cue);
    }
  }
  return out;
}

function perTickUs(n, withCues, rate = 60.0) {
  const scene = defaultScene();
  const ctl = new Controller({ scene, characters: n, rateHz: rate, seed: 0 });
  const cues = withCues ? tiledCues(new CueParser(scene), seconds) : [];
  const ticks = Math.floor(seconds * rate);
  let j = 0;
  const batch = [];
  const t0 = process.hrtime.bigint();
  for (let k = 0; k < ticks; k++) {
    const t = k / rate;
    batch.length = 0;
    while (j < cues.length && cues[j].t <= t) batch.push(cues[j++]);
    ctl.tick(batch);
  }
  return Number(process.hrtime.bigint() - t0) / 1e3 / ticks;
}

for (const n of counts) {
  for (const withCues of [false, true]) {
    perTickUs(n, withCues); // warm the JIT
    const runs = [0, 1, 2].map(() => perTickUs(n, withCues)).sort((a, b) => a - b);
    process.stdout.write(JSON.stringify({ characters: n, cues: withCues, median_us: runs[1], best_us: runs[0] }) + "\n");
  }
}
