// The example page in headless Chromium with the test avatar and a WAV file as its
// microphone (known speech onsets): at each onset the head and the eyes turn toward the
// camera within 250 ms (the page's pose and the rendered pupils), and the avatar blinks.
// Run by tests/test_web.py (and ``node --test web/test-browser/``).

import assert from "node:assert/strict";
import fs from "node:fs";
import os from "node:os";
import path from "node:path";
import { test } from "node:test";
import { chromium } from "playwright-core";
import { serve } from "../examples/serve.js";

const CHROMIUM = process.env.GAZESHARE_CHROMIUM || "/usr/bin/chromium";
const RATE = 48000;
const ONSETS_S = [1.5, 5.0, 8.5];
const LENGTH_S = 11.5;
const LATENCY_S = 0.25;

/** 16-bit mono WAV: quiet noise, and a voiced buzz (140 Hz, 4 Hz syllables) from each onset for 1.4 s. */
function speechWav() {
  const n = Math.round(LENGTH_S * RATE);
  const data = Buffer.alloc(44 + 2 * n);
  let seed = 12345;
  const noise = () => ((seed = (seed * 1103515245 + 12345) >>> 0) / 2 ** 32 - 0.5) * 2e-4;
  for (let i = 0; i < n; i++) {
    const t = i / RATE;
    let x = noise();
    for (const on of ONSETS_S) {
      const s = t - on;
      if (s >= 0 && s < 1.4) {
        const env = Math.min(1, s / 0.005) * (0.55 + 0.45 * Math.cos(2 * Math.PI * 4 * s)) * Math.min(1, (1.4 - s) / 0.02);
        let v = 0;
        for (let h = 1; h <= 12; h++) v += Math.sin(2 * Math.PI * 140 * h * s) / h;
        x += 0.28 * env * v;
      }
    }
    data.writeInt16LE(Math.max(-32768, Math.min(32767, Math.round(x * 32767))), 44 + 2 * i);
  }
  data.write("RIFF", 0); data.writeUInt32LE(36 + 2 * n, 4); data.write("WAVE", 8); data.write("fmt ", 12);
  data.writeUInt32LE(16, 16); data.writeUInt16LE(1, 20); data.writeUInt16LE(1, 22); data.writeUInt32LE(RATE, 24);
  data.writeUInt32LE(2 * RATE, 28); data.writeUInt16LE(2, 32); data.writeUInt16LE(16, 34); data.write("data", 36);
  data.writeUInt32LE(2 * n, 40);
  return data;
}

/** The paper's parameters with idle R = 0: between utterances the avatar looks away. */
function lookAwayParams() {
  const root = path.resolve(path.dirname(new URL(import.meta.url).pathname), "../..");
  const doc = JSON.parse(fs.readFileSync(path.join(root, "tests/data/params/paper.json"), "utf-8"));
  doc.attention.states.idle.R = 0.0;
  return JSON.stringify(doc);
}

const gazeError = (p) => Math.hypot(p.eye_yaw_deg + p.head_yaw_deg + p.torso_yaw_deg + p.root_yaw_deg,
  p.eye_pitch_deg + p.head_pitch_deg + p.torso_pitch_deg);

// One session in a fresh browser: the page, one pass of the WAV, the checks (they throw).
async function session() {
  const tmp = fs.mkdtempSync(path.join(os.tmpdir(), "gazeshare-browser-"));
  const wav = path.join(tmp, "speech.wav");
  fs.writeFileSync(wav, speechWav());
  const server = await serve(0, "127.0.0.1", { "/test-params.json": lookAwayParams() });
  const browser = await chromium.launch({
    executablePath: CHROMIUM, headless: true,
    args: ["--no-sandbox", "--disable-gpu", "--enable-unsafe-swiftshader", "--use-angle=swiftshader", "--disable-quic",
      "--no-first-run", "--disable-background-networking", "--disable-component-update", "--disable-sync",
      "--autoplay-policy=no-user-gesture-required", "--use-fake-ui-for-media-stream", "--use-fake-device-for-media-stream",
      `--use-file-for-fake-audio-capture=${wav}`],
  });
  try {
    const page = await browser.newPage({ viewport: { width: 480, height: 360 } });
    const errors = [];
    page.on("pageerror", (e) => errors.push(String(e)));
    const port = server.address().port;
    await page.goto(`http://127.0.0.1:${port}/examples/?autostart=1&probe=1&seed=3&rate=120&params=/test-params.json`);
    await page.waitForFunction(() => window.__gazeshare?.ready, null, { timeout: 30000 });
    // one pass of the file (it loops): every onset and the following second
    try {
      await page.waitForFunction((n) => window.__gazeshare.events.filter((e) => e.type === "onset").length >= n,
        ONSETS_S.length, { timeout: 40000 });
    } catch (e) {
      const seen = await page.evaluate(() => ({ events: window.__gazeshare.events.slice(0, 20), frames: window.__gazeshare.log.length }));
      throw new Error(`${e.message}; the page saw ${JSON.stringify(seen)}`);
    }
    await page.waitForTimeout(1200);
    const { log, events } = await page.evaluate(() => ({ log: window.__gazeshare.log, events: window.__gazeshare.events }));
    await page.screenshot({ path: path.join(process.env.GAZESHARE_SHOTS ?? tmp, "page.png") });
    assert.deepEqual(errors, []);
    const onsets = events.filter((e) => e.type === "onset").slice(0, ONSETS_S.length);
    // the detected onsets are the file's, spaced as in it
    for (let i = 1; i < onsets.length; i++)
      assert.ok(Math.abs(onsets[i].time - onsets[0].time - (ONSETS_S[i] - ONSETS_S[0])) < 0.03, `onset spacing ${onsets[i].time - onsets[0].time}`);
    const timed = log.filter((r) => r.audioTime !== null);
    const drawn = timed.filter((r) => r.pupil_offset_px !== undefined); // the frames (with pixels)
    const span = timed.at(-1).audioTime - timed[0].audioTime;
    assert.ok(drawn.length / span > 10, `the page drew ${(drawn.length / span).toFixed(1)} frames a second; too few to see a 250 ms turn`);
    const at = (t) => timed.reduce((best, r) => (Math.abs(r.audioTime - t) < Math.abs(best.audioTime - t) ? r : best));
    let checked = 0;
    const report = [];
    const headError = (p) => Math.hypot(p.head_yaw_deg + p.torso_yaw_deg + p.root_yaw_deg, p.head_pitch_deg + p.torso_pitch_deg);
    for (const onset of onsets) {
      const before = at(onset.time);
      const after = timed.filter((r) => r.audioTime <= onset.time + LATENCY_S).pop();
      assert.ok(gazeError(before) > 10, `at the onset (${onset.time.toFixed(3)} s) the avatar already looked at the camera`);
      assert.equal(after.attention_state, "user");
      // the turn toward the camera: the first tick after the onset at which the eyes' gaze
      // error, and the head's, has dropped (by 0.01 deg: the pose is exact, and the avatar
      // was still at the onset); the head starts head_latency_s after the eyes
      const since = timed.filter((r) => r.audioTime > onset.time && r.audioTime < onset.time + 1.0);
      const g0 = gazeError(before), h0 = headError(before);
      const still = timed.filter((r) => r.audioTime > onset.time - 0.3 && r.audioTime <= onset.time);
      assert.ok(still.every((r) => Math.abs(gazeError(r) - g0) < 1e-6), "the avatar was still moving at the onset");
      const eyeStart = since.find((r) => gazeError(r) < g0 - 0.01);
      const headStart = since.find((r) => headError(r) < h0 - 0.01);
      const lat = (r) => (r ? (r.audioTime - onset.time).toFixed(3) : "none");
      report.push(`onset at ${onset.time.toFixed(3)} s (${onset.dbfs.toFixed(1)} dBFS): the eyes turn at +${lat(eyeStart)} s, the head at +${lat(headStart)} s; `
        + `gaze error ${g0.toFixed(1)} -> ${gazeError(after).toFixed(1)} deg at +${lat(after)} s (${(drawn.length / span).toFixed(0)} frames/s)`);
      process.stdout.write(`# ${report.at(-1)}\n`);
      assert.ok(eyeStart && eyeStart.audioTime - onset.time <= LATENCY_S, "the eyes did not turn within 250 ms");
      assert.ok(headStart && headStart.audioTime - onset.time <= LATENCY_S, "the head did not turn within 250 ms");
      assert.ok(gazeError(after) < g0 - 0.01 && headError(after) < h0 - 0.01);
      // in the pixels: the pupils have moved toward the middle of the eye whites in the first
      // frame drawn from +250 ms on with the lids open (a gaze-evoked blink can hide them then;
      // the timing itself is the pose's, above)
      const off = (r) => r.pupil_offset_px.reduce((a, b) => a + Math.abs(b ?? 99), 0);
      const frame0 = drawn.filter((r) => r.audioTime <= onset.time).pop();
      const seen = drawn.find((r) => r.audioTime >= onset.time + LATENCY_S && r.audioTime < onset.time + 0.8 && r.lid_closed < 0.3);
      assert.ok(seen, "the lids stayed shut after the onset");
      process.stdout.write(`#   pupils ${seen.pupil_offset_px.map((x) => x?.toFixed(1))} px at +${(seen.audioTime - onset.time).toFixed(3)} s (lids ${seen.lid_closed.toFixed(2)})\n`);
      assert.ok(off(frame0) > 2 && off(seen) < 0.75 * off(frame0), `pupil offsets ${frame0.pupil_offset_px} -> ${seen.pupil_offset_px} px`);
      checked += 1;
    }
    assert.equal(checked, ONSETS_S.length);
    // a blink: the lids shut (the pose) and the eye whites disappear from the picture
    const shut = log.filter((r) => r.lid_closed !== undefined && r.lid_closed > 0.95);
    process.stdout.write(`# ${shut.length} frames with the lids shut, of ${log.length}\n`);
    assert.ok(shut.length > 0, "the avatar never blinked");
    const open = log.filter((r) => r.lid_closed !== undefined && r.lid_closed < 0.05);
    const med = (xs) => xs.sort((a, b) => a - b)[xs.length >> 1];
    const shutDrawn = shut.filter((r) => r.white_px !== undefined), openDrawn = open.filter((r) => r.white_px !== undefined);
    assert.ok(shutDrawn.length && openDrawn.length, "no drawn frame with the lids shut");
    const whiteShut = med(shutDrawn.map((r) => r.white_px)), whiteOpen = med(openDrawn.map((r) => r.white_px));
    process.stdout.write(`# eye-white pixels: ${whiteOpen} with the lids open, ${whiteShut} shut (medians of ${openDrawn.length} and ${shutDrawn.length} frames)\n`);
    assert.ok(whiteShut < 0.2 * whiteOpen, "shut lids still show the eye whites");
  } finally {
    await browser.close();
    server.close();
    fs.rmSync(tmp, { recursive: true, force: true });
  }
}

// The 250 ms include the browser's scheduling (the audio worklet's message waits for the page's
// main thread, which renders in software here): on a machine loaded far past its cores a
// session can miss it, so a second session may run; the test fails if both miss.
test("the avatar turns to the speaker within 250 ms of each onset, and blinks", { timeout: 240000 }, async () => {
  try {
    await session();
  } catch (first) {
    process.stdout.write(`# first session failed (${first.message.split("\n")[0]}; load average ${os.loadavg()[0].toFixed(1)}): a second one\n`);
    await session();
  }
});
