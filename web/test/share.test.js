// The share models: the eye-range model's exact reduction to eq. 3-8, which one the
// parameters pick, and the runtime's planning from the pose a shift starts from. (Its
// agreement with Python: golden.test.js.)
import assert from "node:assert/strict";
import fs from "node:fs";
import path from "node:path";
import { test } from "node:test";
import { fileURLToPath } from "node:url";
import {
  Controller, CueParser, Segment, exactShareModel, exactSplit, eyeRangeShareModel, eyeRangeSplit, paperParams,
  parseParamsText, retarget, samplePose, shareAngles, shareModelFor,
} from "../src/index.js";

const ROOT = path.resolve(path.dirname(fileURLToPath(import.meta.url)), "../..");
const EYE_RANGE_FILE = path.join(ROOT, "web/test/golden/eye_range_params.json");

// a small seeded generator for the inputs (not the runtime's stream)
function lcg(seed) {
  let s = seed >>> 0;
  return () => ((s = (Math.imul(s, 1664525) + 1013904223) >>> 0) / 2 ** 32);
}

const eyeRangeShare = (changes = {}) => ({
  ...paperParams().share, yaw_breakpoints_deg: [8.0, 30.0, 60.0, 150.0], model: "eye_range",
  eye_start_gain: 0.5, head_gain: 0.7, eye_range_deg: 40.0, head_start_gain: 0.3, ...changes,
});

test("at its paper point the eye-range split is eq. 3-8 whatever the start", () => {
  const u = lcg(3);
  const share = { ...paperParams().share, yaw_breakpoints_deg: [12.0, 33.0, 55.0, 140.0], alpha: 0.9, beta: 0.8, model: "eye_range" };
  for (let i = 0; i < 2000; i++) {
    const yaw = 400 * u() - 200, pitch = 80 * u() - 40, scale = [1.0, 0.75, 0.5][i % 3];
    const got = eyeRangeSplit(yaw, pitch, 120 * u() - 60, 60 * u() - 30, 120 * u() - 60, share, scale);
    const want = exactSplit(yaw, pitch, share, scale);
    got.forEach((x, k) => assert.ok(Math.abs(x - want[k]) <= 1e-9, `${k} at ${yaw}, ${pitch}: ${x} vs ${want[k]}`));
  }
});

test("the eye keeps part of a large shift, within its motor range; the parts sum to the shift", () => {
  const share = eyeRangeShare();
  const [eye, , head, , torso, , root] = eyeRangeSplit(100.0, 0.0, 0.0, 0.0, 0.0, share);
  assert.ok(eye > 20.0 && eye <= 40.0, `eye ${eye}`);
  assert.equal(exactSplit(100.0, 0.0, share)[0], 0.0);
  assert.ok(Math.abs(eye + head + torso + root - 100.0) < 1e-12);
  // started at the edge of its range toward the target, the eye has nothing left to give
  assert.ok(Math.abs(eyeRangeSplit(60.0, 0.0, 40.0, 0.0, 0.0, share)[0]) < 1e-12);
  const a = shareAngles(100.0, 0.0, { share }, "low", { eyeYaw: -10.0 });
  assert.equal(a.eye_yaw_deg, eyeRangeSplit(100.0, 0.0, -10.0, 0.0, 0.0, share)[0]);
});

test("share.model picks the model", () => {
  assert.equal(shareModelFor(paperParams().share), exactShareModel);
  assert.equal(shareModelFor(eyeRangeShare()), eyeRangeShareModel);
  assert.equal(shareModelFor({ ...paperParams().share, model: undefined }), exactShareModel);
  assert.throws(() => shareModelFor({ ...paperParams().share, model: "stahl" }), /must be one of paper, eye_range, got 'stahl'/);
  const file = parseParamsText(fs.readFileSync(EYE_RANGE_FILE, "utf-8"), "eye_range_params.json");
  assert.equal(file.params.share.model, "eye_range");
  assert.equal(file.provenance.model_selection.selected, "eye_range");
});

test("a version-1 file reads as the paper's model", () => {
  const text = fs.readFileSync(path.join(ROOT, "tests/data/params/fitted_subject.json"), "utf-8");
  const v2 = parseParamsText(text, "fitted.json");
  const doc = JSON.parse(text);
  doc.schema_version = 1;
  for (const k of ["model", "eye_start_gain", "head_gain", "eye_range_deg", "head_start_gain"]) delete doc.share[k];
  const v1 = parseParamsText(JSON.stringify(doc), "fitted_v1.json");
  assert.deepEqual(v1.params, v2.params);
  assert.equal(v1.params.share.model, "paper");
});

test("a shift is planned from the pose it starts from; the same target again changes nothing", () => {
  const share = eyeRangeShare();
  const tp = paperParams().transition;
  const split = (y, p, start) => eyeRangeShareModel.split(y, p, share, 1.0, start);
  const rest = retarget(new Segment(), null, 0.0, 0.0, 0.0, tp, split);
  const first = retarget(new Segment(), rest, 0.5, 70.0, 0.0, tp, split);
  const d1 = eyeRangeSplit(70.0, 0.0, 0.0, 0.0, 0.0, share);
  assert.ok(Math.abs(first.goal[2] - d1[2]) < 1e-9 && Math.abs(first.goal[4] - d1[4]) < 1e-9);
  const again = retarget(new Segment(), first, 0.6, 70.0, 0.0, tp, split);
  assert.deepEqual(Array.from(again.goal), Array.from(first.goal));
  // back toward the centre, from the eccentric eye and turned head the first shift left
  const second = retarget(new Segment(), first, 2.0, -10.0, 0.0, tp, split);
  const d2 = eyeRangeSplit(-80.0, 0.0, d1[0], 0.0, d1[2], share);
  assert.ok(Math.abs(second.goal[2] - (d1[2] + d2[2])) < 1e-9, `${second.goal[2]} vs ${d1[2] + d2[2]}`);
  const pose = samplePose(second, 5.0, new Float64Array(7));
  assert.ok(Math.abs(pose[0] - (d1[0] + d2[0])) < 1e-9, `eye ${pose[0]}`);
});

test("the controller applies the file's model: after a large shift the eye stays eccentric", () => {
  const params = { ...paperParams(), share: eyeRangeShare() };
  const run = (p) => {
    const c = new Controller({ params: p, seed: 0 });
    const cues = [new CueParser(c.scene).parse({ t: 0.5, type: "motion", scene_m: [1.2, 0.0, 1.0], amount: 1.0 })];
    for (let k = 0; k < 90; k++) c.tick(k === 30 ? cues : []);
    return c.pose;
  };
  assert.ok(run(params)[0] > 5.0);
  assert.ok(Math.abs(run(paperParams())[0]) < 1e-9); // eq. 3-8: no eye beyond b2
});
