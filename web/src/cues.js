// Cue parsing (docs/runtime.md): cue objects -> compact records; bad cues are counted by
// kind and reported once per kind, with the Python runtime's messages
// (gazeshare/runtime/_cues.py).

import { pyG } from "./pyfmt.js";
import { InputError, NonFinite, describe, firstBadUtf8, isNum, numValue, oneLine, parseJson } from "./strict.js";
import { MAX_DURATION_S } from "./scene.js";

export const USER_FACE = 0, USER_GAZE = 1, MOTION = 2, SPEECH_LEVEL = 3, CHARACTER_SPEECH = 4, ASR = 5;
export const CUE_TYPES = Object.freeze(["user_face", "user_gaze", "motion", "speech_level", "character_speech", "asr"]);
export const BAD_CUE_KINDS = Object.freeze(["malformed_json", "not_an_object", "missing_field", "bad_value", "unknown_type",
  "time_backwards", "time_jump"]);
export const MAX_CUE_GAP_S = 3600.0;
/** Latest cue time (seconds from the session's start) a replay accepts. */
export const MAX_SESSION_S = 3600.0;
export const MAX_LINE_BYTES = 1 << 16;
export const MAX_CUE_DEPTH = 8;
/** Largest coordinate of a scene_m point (m), of a screen_px or camera_px point (px). */
export const MAX_SCENE_M = 1e4, MAX_PX = 1e6;
/** Largest motion amount (the image's share that moved, per second). */
export const MAX_MOTION_AMOUNT = 1e3;
/** Loudest speech_level (dB re full scale). */
export const MAX_DBFS = 6.0;

const LOCATION_KEYS = { [USER_FACE]: ["scene_m", "camera_px"], [USER_GAZE]: ["scene_m", "screen_px"], [MOTION]: ["scene_m", "camera_px"] };

/** A parsed cue: point in the character frame (spatial cues), value (NaN if none), text. */
export class Cue {
  constructor(t, code, point, value, text) {
    this.t = t;
    this.code = code;
    this.point = point;
    this.value = value;
    this.text = text;
  }
}

export class BadCue extends Error {
  constructor(kind, message) {
    super(message);
    this.kind = kind;
  }
}

const finite = (x) => isNum(x) && Number.isFinite(numValue(x));

/** Accept plain JS objects (the live API) as well as parsed Maps. */
const asMap = (obj) => (obj instanceof Map ? obj : obj && typeof obj === "object" && !Array.isArray(obj) ? new Map(Object.entries(obj)) : obj);

function point(obj, key, n) {
  const v = obj.get(key);
  if (!Array.isArray(v) || v.length !== n) throw new BadCue("bad_value", `'${key}' must be a list of ${n} numbers, got ${describe(v)}`);
  const bound = key === "scene_m" ? MAX_SCENE_M : MAX_PX;
  for (const x of v) {
    if (!finite(x)) throw new BadCue("bad_value", `'${key}' must hold finite numbers, got ${describe(x)}`);
    if (Math.abs(numValue(x)) > bound) throw new BadCue("bad_value", `'${key}' must hold numbers within +-${pyG(bound)}, got ${describe(x)}`);
  }
  return v.map(numValue);
}

/** Validate one cue object and resolve its location; throws BadCue. */
export function cueFromObject(raw, scene) {
  const obj = asMap(raw);
  if (!(obj instanceof Map)) {
    const kind = obj === null ? "NoneType" : Array.isArray(obj) ? "list" : typeof obj === "string" ? "str"
      : typeof obj === "boolean" ? "bool" : obj instanceof NonFinite || typeof obj === "number" ? "float" : "int";
    throw new BadCue("not_an_object", `a cue must be a JSON object, got ${kind}`);
  }
  if (!obj.has("t")) throw new BadCue("missing_field", "missing 't'");
  if (!obj.has("type")) throw new BadCue("missing_field", "missing 'type'");
  let t = obj.get("t");
  if (!finite(t)) throw new BadCue("bad_value", `'t' must be a finite number of seconds, got ${describe(t)}`);
  const type = obj.get("type");
  const code = typeof type === "string" ? CUE_TYPES.indexOf(type) : -1;
  if (code < 0) throw new BadCue("unknown_type", `unknown cue type ${describe(type)} (known: ${CUE_TYPES.join(", ")})`);
  t = numValue(t);
  if (t < 0) throw new BadCue("bad_value", `'t' must be >= 0 (seconds from the session's start), got ${describe(obj.get("t"))}`);
  let pt = null, value = NaN, text = null;
  const keys = LOCATION_KEYS[code];
  if (keys) {
    const present = keys.filter((k) => obj.has(k));
    if (!present.length) throw new BadCue("missing_field", `${type} cue needs one of ${keys.join(" or ")}`);
    const key = present[0];
    if (key === "scene_m") pt = point(obj, key, 3);
    else if (key === "screen_px") pt = scene.resolveScreenPx(...point(obj, key, 2));
    else pt = scene.resolveCameraPx(...point(obj, key, 2));
  }
  if (code === MOTION) {
    if (!obj.has("amount")) throw new BadCue("missing_field", "motion cue needs 'amount'");
    value = obj.get("amount");
    if (!finite(value) || !(0 <= numValue(value) && numValue(value) <= MAX_MOTION_AMOUNT))
      throw new BadCue("bad_value", `'amount' must be a finite number from 0 to ${pyG(MAX_MOTION_AMOUNT)}, got ${describe(value)}`);
  } else if (code === SPEECH_LEVEL) {
    if (!obj.has("dbfs")) throw new BadCue("missing_field", "speech_level cue needs 'dbfs'");
    value = obj.get("dbfs");
    if ((value instanceof NonFinite && value.text === "-Infinity") || value === -Infinity) value = -200.0;
    if (!finite(value) || numValue(value) > MAX_DBFS) throw new BadCue("bad_value", `'dbfs' must be a number up to ${pyG(MAX_DBFS)} dBFS, got ${describe(value)}`);
    const event = obj.get("event");
    if (event === "onset" || event === "offset") text = event;
  } else if (code === CHARACTER_SPEECH) {
    text = obj.get("state") ?? null;
    if (text === null) throw new BadCue("missing_field", "character_speech cue needs 'state'");
    if (text !== "start" && text !== "end") throw new BadCue("bad_value", `'state' must be 'start' or 'end', got ${describe(text)}`);
    if (obj.has("duration_s")) {
      value = obj.get("duration_s");
      if (!finite(value) || !(0 < numValue(value) && numValue(value) <= MAX_DURATION_S))
        throw new BadCue("bad_value", `'duration_s' must be > 0 and <= ${pyG(MAX_DURATION_S)} s, got ${describe(value)}`);
    }
  } else if (code === ASR) {
    text = obj.get("text") ?? null;
    if (text === null) throw new BadCue("missing_field", "asr cue needs 'text'");
    if (typeof text !== "string") throw new BadCue("bad_value", `'text' must be a string, got ${describe(text)}`);
  }
  return new Cue(t, code, pt, typeof value === "number" ? value : numValue(value), text);
}

// Python's str.strip() whitespace
const PY_SPACE = /^[\t\n\x0b\x0c\r\x1c-\x1f \x85\xa0\u1680\u2000-\u200a\u2028\u2029\u202f\u205f\u3000]+|[\t\n\x0b\x0c\r\x1c-\x1f \x85\xa0\u1680\u2000-\u200a\u2028\u2029\u202f\u205f\u3000]+$/g;

/** Cue objects or JSON lines -> Cue records, with the bad ones counted by kind. */
export class CueParser {
  constructor(scene, { warn = null, source = "cues" } = {}) {
    this.scene = scene;
    this.source = oneLine(source);
    this.warn = warn;
    this.bad = Object.fromEntries(BAD_CUE_KINDS.map((k) => [k, 0]));
    this.counts = Object.fromEntries(CUE_TYPES.map((k) => [k, 0]));
    this.lastT = -Infinity;
    this.firstBad = null;
  }

  reject(kind, message, where) {
    this.bad[kind] += 1;
    if (this.firstBad === null) this.firstBad = [where, kind, message];
    if (this.bad[kind] === 1 && this.warn)
      this.warn(`${this.source}${where}: skipped bad cue (${kind}): ${message}; further '${kind}' cues are counted silently`);
  }

  /** One cue object -> Cue, or null (counted) when bad. */
  parse(obj, where = "") {
    let cue;
    try {
      cue = cueFromObject(obj, this.scene);
    } catch (e) {
      if (!(e instanceof BadCue)) throw e;
      this.reject(e.kind, e.message, where);
      return null;
    }
    if (cue.t < this.lastT) {
      this.reject("time_backwards", `t=${pyG(cue.t)} s is before the previous cue's t=${pyG(this.lastT)} s`, where);
      return null;
    }
    const ref = this.lastT > -Infinity ? this.lastT : 0.0;
    if (cue.t > MAX_SESSION_S) {
      this.reject("time_jump", `t=${pyG(cue.t)} s is later than ${pyG(MAX_SESSION_S)} s, the longest session a replay runs`, where);
      return null;
    }
    if (cue.t > ref + MAX_CUE_GAP_S) {
      this.reject("time_jump", `t=${pyG(cue.t)} s is more than ${pyG(MAX_CUE_GAP_S)} s after ${this.lastT > -Infinity ? "the previous cue" : "the start"} (t=${pyG(ref)} s)`, where);
      return null;
    }
    this.lastT = cue.t;
    this.counts[CUE_TYPES[cue.code]] += 1;
    return cue;
  }

  /** One line (a string or UTF-8 bytes) -> Cue, or null (counted). */
  parseLine(line, lineNo) {
    const where = `:${lineNo}`;
    if (line instanceof Uint8Array) {
      if (line.length > MAX_LINE_BYTES) {
        this.reject("malformed_json", `line longer than ${MAX_LINE_BYTES} bytes`, where);
        return null;
      }
      try {
        line = new TextDecoder("utf-8", { fatal: true, ignoreBOM: true }).decode(line);
      } catch {
        const at = firstBadUtf8(line);
        this.reject("malformed_json", `not UTF-8 (byte 0x${line[at].toString(16).padStart(2, "0")} at column ${at + 1})`, where);
        return null;
      }
    }
    line = line.replace(PY_SPACE, "");
    if (!line) return null;
    let obj;
    try {
      obj = parseJson(line, "line", { maxDepth: MAX_CUE_DEPTH });
    } catch (e) {
      if (!(e instanceof InputError)) throw e;
      this.reject("malformed_json", e.message.replace(/^line: /, ""), where);
      return null;
    }
    return this.parse(obj, where);
  }

  get badTotal() {
    return Object.values(this.bad).reduce((a, b) => a + b, 0);
  }
}

/**
 * Parsed cues of a JSON Lines text held as bytes (a file read whole), bad lines skipped.
 * A UTF-8 BOM on the first line is dropped; UTF-16 is refused as the Python reader does.
 */
export function* iterCueBytes(bytes, parser, source) {
  if ((bytes[0] === 0xff && bytes[1] === 0xfe) || (bytes[0] === 0xfe && bytes[1] === 0xff))
    throw new InputError(`${oneLine(source)}: a cue log is UTF-8 JSON Lines; this file looks like UTF-16 (save it as UTF-8)`);
  let start = 0, lineNo = 0;
  while (start < bytes.length) {
    let end = bytes.indexOf(10, start);
    end = end < 0 ? bytes.length : end + 1;
    let line = bytes.subarray(start, end);
    start = end;
    lineNo += 1;
    if (lineNo === 1 && line[0] === 0xef && line[1] === 0xbb && line[2] === 0xbf) line = line.subarray(3);
    const cue = parser.parseLine(line, lineNo);
    if (cue !== null) yield cue;
  }
}
