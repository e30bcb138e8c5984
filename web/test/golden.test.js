// The JavaScript runtime against the Python CLI's golden traces (test/golden/make_golden.py):
// every column at every tick, states exactly, numbers within 1e-6 (degrees, metres,
// seconds), and the trace CSV byte for byte; once with the seeded streams (as the twin
// command runs) and once replaying the draws the Python runtime recorded.
// GAZESHARE_GOLDEN_DIR points at another set (tests/test_web.py makes a fresh one).

import assert from "node:assert/strict";
import fs from "node:fs";
import os from "node:os";
import path from "node:path";
import { test } from "node:test";
import { fileURLToPath } from "node:url";
import zlib from "node:zlib";
import { ATTENTION_STATES, CONVERSATION_STATES, ReplayedStreams, TARGET_KINDS } from "../src/index.js";
import { parseRunArgs, runCommand } from "../src/run.js";

const HERE = path.dirname(fileURLToPath(import.meta.url));
const ROOT = path.resolve(HERE, "../..");
const DIR = process.env.GAZESHARE_GOLDEN_DIR || path.join(HERE, "golden", "cases");
const TOL = 1e-6;

const gunzip = (file) => zlib.gunzipSync(fs.readFileSync(file)).toString("utf-8");

function fullRows(c, rows) {
  for (let i = 0; i < c.n; i++) {
    const row = [c.t, CONVERSATION_STATES[c.conversationState], ATTENTION_STATES[c.attentionState[i]],
      TARGET_KINDS[c.targetKind[i]], c.targetM[3 * i], c.targetM[3 * i + 1], c.targetM[3 * i + 2],
      c.attentionYawDeg[i], c.attentionPitchDeg[i], ...c.pose.subarray(7 * i, 7 * i + 7), c.R, c.L_s,
      ...c.eyeAngles.subarray(4 * i, 4 * i + 4), c.lidClosed[i]];
    rows.push(c.n > 1 ? [i, ...row] : row);
  }
}

function compare(name, ours, golden, columns) {
  assert.equal(ours.length, golden.length, `${name}: ${ours.length} rows, the Python runtime wrote ${golden.length}`);
  let worst = 0;
  for (let r = 0; r < golden.length; r++) {
    const want = golden[r].split(",");
    const got = ours[r];
    assert.equal(got.length, want.length, `${name}: row ${r} has ${got.length} fields`);
    for (let j = 0; j < want.length; j++) {
      if (typeof got[j] === "string") {
        assert.equal(got[j], want[j], `${name}: row ${r} ${columns[j]}: ${got[j]}, the Python runtime ${want[j]}`);
      } else {
        const d = Math.abs(got[j] - Number(want[j]));
        worst = Math.max(worst, d);
        assert.ok(d <= TOL, `${name}: row ${r} ${columns[j]}: ${got[j]}, the Python runtime ${want[j]} (|diff| ${d})`);
      }
    }
  }
  return worst;
}

const cases = fs.existsSync(DIR) ? fs.readdirSync(DIR).filter((d) => fs.existsSync(path.join(DIR, d, "args.json"))).sort() : [];

test("golden cases are there", () => {
  assert.ok(cases.length >= 6, `expected the golden cases in ${DIR}, found ${cases.length}`);
});

for (const name of cases) {
  const dir = path.join(DIR, name);
  const args = JSON.parse(fs.readFileSync(path.join(dir, "args.json"), "utf-8"))
    .map((a) => (/\.jsonl?$/.test(a) ? path.join(ROOT, a) : a));
  const wantCsv = gunzip(path.join(dir, "trace.csv.gz"));
  const wantFull = gunzip(path.join(dir, "full.csv.gz")).trimEnd().split("\n");
  const columns = wantCsv.slice(0, wantCsv.indexOf("\n")).split(",");
  const draws = JSON.parse(fs.readFileSync(path.join(dir, "draws.json"), "utf-8"));

  for (const mode of ["seeded", "replayed draws"]) {
    test(`${name} (${mode})`, () => {
      const tmp = fs.mkdtempSync(path.join(os.tmpdir(), "gazeshare-golden-"));
      try {
        const trace = path.join(tmp, "trace.csv");
        const rows = [];
        const random = mode === "seeded" ? null : new ReplayedStreams(draws.decisions, draws.targets, parseRunArgs(args).seed);
        runCommand([...args, "--trace", trace], { random, out: () => {}, onTick: (c) => fullRows(c, rows) });
        compare(name, rows, wantFull, columns);
        const got = fs.readFileSync(trace, "utf-8");
        if (got !== wantCsv) {
          const a = got.split("\n"), b = wantCsv.split("\n");
          const i = a.findIndex((line, k) => line !== b[k]);
          assert.fail(`${name}: trace.csv differs first on line ${i + 1}:\n  ours   ${a[i]}\n  Python ${b[i]}`);
        }
      } finally {
        fs.rmSync(tmp, { recursive: true, force: true });
      }
    });
  }
}
