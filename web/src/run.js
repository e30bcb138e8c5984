// ``gazeshare run`` in Node (the twin of the Python command) for cue-log replay: the same arguments give the same
// trace CSV as the Python command, so the two runtimes can be checked on anyone's inputs.
//
//   node web/bin/gazeshare-run.js --cues LOG.jsonl [--params P] [--scene S] [--seed N]
//        [--characters N] [--rate HZ] [--seconds S] [--no-reactive] [--no-dialogue]
//        --trace OUT.csv [--force]

import crypto from "node:crypto";
import fs from "node:fs";
import path from "node:path";
import { parseArgs } from "node:util";
import { Controller, CueParser, InputError, defaultScene, paperParams, runSession, summaryLine, traceHeader, traceRows } from "./index.js";
import { iterCueBytes } from "./cues.js";
import { loadParams, loadScene, readInput } from "./node.js";
import { oneLine } from "./strict.js";

const PROG = "gazeshare run";
const USAGE = "usage: gazeshare-run.js --cues LOG.jsonl [--params P] [--scene S] [--seed N] [--characters N] "
  + "[--rate HZ] [--seconds S] [--no-reactive] [--no-dialogue] [--trace OUT.csv] [--force]";

/** A bad command line (exit code 2). */
export class UsageError extends Error {}

function usageError(message) {
  throw new UsageError(message);
}

function positive(name, text, integer) {
  const v = Number(text);
  if (text === undefined || text.trim() === "" || Number.isNaN(v) || (integer && !/^\s*[-+]?\d+\s*$/.test(text)))
    usageError(`argument --${name}: expected a number, got '${text}'`);
  if (!(v > 0 && Number.isFinite(v))) usageError(`argument --${name}: must be positive, got '${text}'`);
  return v;
}

/** The options of a command line (throws UsageError). */
export function parseRunArgs(argv) {
  let a;
  try {
    a = parseArgs({
      args: argv,
      options: {
        cues: { type: "string" }, params: { type: "string" }, scene: { type: "string" }, trace: { type: "string" },
        seed: { type: "string" }, characters: { type: "string" }, rate: { type: "string" }, seconds: { type: "string" },
        "no-reactive": { type: "boolean" }, "no-dialogue": { type: "boolean" }, force: { type: "boolean" },
        help: { type: "boolean", short: "h" },
      },
    }).values;
  } catch (e) {
    usageError(e.message);
  }
  if (a.help) return { help: true };
  if (a.seed !== undefined && !/^\s*[-+]?\d+\s*$/.test(a.seed)) usageError(`argument --seed: invalid int value: '${a.seed}'`);
  return {
    cues: a.cues ?? null, params: a.params ?? null, scene: a.scene ?? null, trace: a.trace ?? null,
    seed: a.seed !== undefined ? Number(a.seed) : 0,
    characters: a.characters !== undefined ? positive("characters", a.characters, true) : 1,
    rate: a.rate !== undefined ? positive("rate", a.rate, false) : 60.0,
    seconds: a.seconds !== undefined ? positive("seconds", a.seconds, false) : null,
    reactive: !a["no-reactive"], dialogue: !a["no-dialogue"], force: !!a.force,
  };
}

/**
 * ``gazeshare run`` on ``argv``: replays the cue log and writes the trace; returns the
 * summary line. ``random`` replaces the seeded streams (tests replay recorded draws);
 * ``onTick(controller)`` sees every tick.
 */
export function runCommand(argv, { random = null, out = (s) => process.stdout.write(s), onTick = null } = {}) {
  const args = parseRunArgs(argv);
  if (args.help) {
    out(`${USAGE}\n`);
    return null;
  }
  const pending = [];
  let parser = null;
  const say = (m) => process.stderr.write(`${PROG}: warning: ${oneLine(m)}\n`);
  const warn = (m) => {
    // a cue log's warnings wait for its first valid cue (as the Python command's do)
    if (args.cues && !Object.values(parser.counts).some((v) => v)) {
      pending.push(m);
      return;
    }
    while (pending.length) say(pending.shift());
    say(m);
  };
  // the order of the Python command: the cue log opens, the outputs are checked, then the
  // parameters and the scene are read
  const cueBytes = args.cues ? readInput(args.cues, "a cue log") : null;
  if (args.trace && fs.existsSync(args.trace)) {
    if (fs.statSync(args.trace).isDirectory()) throw new InputError(`${args.trace}: is a folder; give a file name`);
    if (!args.force && !writtenByUs(args.trace))
      throw new InputError(`${args.trace}: exists and was not written by gazeshare (or was changed since); give --force to replace it`);
  }
  const params = args.params ? loadParams(args.params).params : paperParams();
  const scene = args.scene ? loadScene(args.scene) : defaultScene();
  const ctl = new Controller({ params, scene, characters: args.characters, rateHz: args.rate, seed: args.seed,
    reactive: args.reactive, dialogue: args.dialogue, random });
  parser = new CueParser(scene, { warn, source: args.cues ?? "live" });
  const chunks = [];
  if (args.trace) chunks.push(traceHeader(args.characters));
  let cues = null;
  if (args.cues) {
    const raw = iterCueBytes(cueBytes, parser, args.cues);
    cues = (function* () {
      for (const cue of raw) {
        while (pending.length) say(pending.shift());
        yield cue;
      }
    })();
  }
  const seconds = args.seconds ?? (cues === null ? 10.0 : null);
  const summary = runSession(ctl, cues, {
    seconds,
    onTick: (c) => {
      if (args.trace) chunks.push(traceRows(c));
      if (onTick) onTick(c);
    },
  });
  if (cues !== null && parser.badTotal && !Object.values(parser.counts).some((v) => v)) {
    const [where, kind, what] = parser.firstBad;
    const w = where.replace(/^:/, "");
    const line = /^\d+$/.test(w) ? `, the first on line ${w}` : "";
    throw new InputError(`${parser.source}: no valid cue in it (${parser.badTotal} bad line(s)${line}: ${kind}: ${what}); nothing was written`);
  }
  while (pending.length) say(pending.shift());
  if (args.trace) writeAtomic(args.trace, chunks.join(""));
  const line = summaryLine(summary, parser);
  out(`${PROG}: ${line}\n`);
  if (cues === null)
    out(`${PROG}: no input given: the character idled for ${seconds} s with nobody there (give --cues LOG.jsonl)\n`);
  if (!args.trace) out(`${PROG}: no output asked for: nothing was written (give --trace OUT.csv)\n`);
  return line;
}

// the Python command's record of what it wrote (docs/conventions.md): a file listed there
// with the same size and sha256 may be replaced without --force
const RECORD = ".gazeshare-written.json";
function readRecord(dir) {
  try {
    const doc = JSON.parse(fs.readFileSync(path.join(dir, RECORD), "utf-8"));
    return doc.format === "gazeshare.written" && doc.files && typeof doc.files === "object" ? doc.files : {};
  } catch {
    return {};
  }
}
const digest = (file) => {
  const data = fs.readFileSync(file);
  return { size: data.length, sha256: crypto.createHash("sha256").update(data).digest("hex") };
};
function writtenByUs(file) {
  const entry = readRecord(path.dirname(path.resolve(file)))[path.basename(file)];
  if (!entry || typeof entry !== "object") return false;
  const d = digest(file);
  return entry.size === d.size && entry.sha256 === d.sha256;
}
function writeAtomic(file, text) {
  const dir = path.dirname(path.resolve(file));
  const tmp = path.join(dir, `.${path.basename(file)}.${process.pid}.gz-tmp`);
  fs.writeFileSync(tmp, text, "utf-8");
  fs.renameSync(tmp, file);
  const files = readRecord(dir);
  files[path.basename(file)] = digest(file);
  const rtmp = path.join(dir, `.${RECORD}.${process.pid}.gz-tmp`);
  const sorted = Object.fromEntries(Object.keys(files).sort().map((k) => [k, files[k]]));
  const doc = { format: "gazeshare.written", schema_version: 1, note: "files gazeshare wrote here, to replace them without --force", files: sorted };
  fs.writeFileSync(rtmp, JSON.stringify(doc, null, 1) + "\n");
  fs.renameSync(rtmp, path.join(dir, RECORD));
}

export { PROG, USAGE };
