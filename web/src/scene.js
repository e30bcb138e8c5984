// Scene configuration (docs/runtime.md): where things are, and how sensor pixels map into
// the character frame (origin at the character's eyes at rest, +x to the character's left,
// +y up, +z toward the user, metres). The reader and its messages follow
// gazeshare/runtime/_scene.py.

import { IMPORTANCE_SCALE } from "./params.js";
import { pyG } from "./pyfmt.js";
import { Checker, Range, describe, isInt, join, keyText, oneLine, parseJson } from "./strict.js";
import { WEAPON_SHOP_SCENE } from "./weapon_shop_scene.js";

export const SCENE_FORMAT = "gazeshare.scene";
export const SCENE_SCHEMA_VERSION = 1;
export const SCENE_MAX_BYTES = 1 << 20;

export const SCREEN_DEFAULTS = Object.freeze({
  width_m: 1.6, height_m: 0.9, window_px: [1920, 1080], top_height_m: 1.9,
  user_distance_m: 1.5, user_eye_height_m: 1.6, user_offset_m: 0.0,
});
export const WEBCAM_DEFAULTS = Object.freeze({ position_m: [0.0, 1.95, 0.0], image_px: [640, 480], hfov_deg: 60.0, mirrored: false });
export const CONTROLLER_DEFAULTS = Object.freeze({
  speech_threshold_dbfs: -45.0, speech_onset_threshold_dbfs: -35.0, speech_onset_window_s: 0.3,
  speech_offset_hold_s: 0.4, speaking_start_s: 1.0, speaking_end_s: 1.0, motion_threshold: 0.05,
  motion_high_factor: 2.0, motion_hold_s: null, speech_onset_hold_s: null,
  mutual_gaze_aversion_probability: 0.8, gaze_dwell_radius_m: 0.3, importance_high_dwell_s: 4.0,
  cue_timeout_s: 0.5, retarget_threshold_deg: 2.0,
});

const unit = (v) => {
  const n = Math.sqrt(v[0] * v[0] + v[1] * v[1] + v[2] * v[2]);
  return [v[0] / n, v[1] / n, v[2] / n];
};
export const dist = (a, b) => {
  let s = 0;
  for (let i = 0; i < a.length; i++) s += (a[i] - b[i]) ** 2;
  return Math.sqrt(s);
};

function raySphere(origin, d, centre, radius) {
  const oc = origin.map((o, i) => o - centre[i]);
  let b = 0;
  for (let i = 0; i < 3; i++) b += d[i] * oc[i];
  let c = 0;
  for (const v of oc) c += v * v;
  c -= radius * radius;
  const disc = b * b - c;
  if (disc < 0) return null;
  let s = -b - Math.sqrt(disc);
  if (s < 0) s = -b + Math.sqrt(disc);
  return s >= 0 ? s : null;
}

/** A scene: the fields of the scene file, with its pixel-to-scene mappings. */
export class Scene {
  constructor(fields = {}) {
    Object.assign(this, {
      name: "scene", character_position_m: [0, 0, 0], character_yaw_deg: 0.0,
      character_eye_height_m: 1.55, face_radius_m: 0.15, virtual_camera_m: [0.0, 0.0, 1.6],
      backdrop_z_m: -2.0, screen: { ...SCREEN_DEFAULTS }, webcam: { ...WEBCAM_DEFAULTS },
      points_of_interest: new Map(), idle_targets: [], controller: { ...CONTROLLER_DEFAULTS },
      dialogue: { rules: [], reply_delay_s: 0.4 }, source: "<scene>",
    }, fields);
    Object.freeze(this);
  }

  /** Origin and unit direction of the user's line of sight through window pixel (x, y). */
  screenRay(x, y) {
    const s = this.screen;
    const [w, h] = s.window_px;
    const right = (x / w - 0.5) * s.width_m - s.user_offset_m;
    const up = (s.top_height_m - (y / h) * s.height_m) - s.user_eye_height_m;
    return [this.virtual_camera_m, unit([right, up, -s.user_distance_m])];
  }

  /** The scene point the user looks at through window pixel (x, y). */
  resolveScreenPx(x, y) {
    const [origin, d] = this.screenRay(x, y);
    let best = null, bestS = Infinity;
    const spheres = [[[0, 0, 0], this.face_radius_m]];
    for (const p of this.points_of_interest.values()) spheres.push([p.position_m, p.radius_m]);
    for (const [centre, radius] of spheres) {
      const s = raySphere(origin, d, centre, radius);
      if (s !== null && s < bestS) {
        best = centre;
        bestS = s;
      }
    }
    if (best !== null) return best.slice();
    if (d[2] < -1e-9) {
      const s = (this.backdrop_z_m - origin[2]) / d[2];
      if (s > 0) return origin.map((o, i) => o + s * d[i]);
    }
    return origin.map((o, i) => o + 3.0 * d[i]);
  }

  /** A webcam image point on the user, in the character frame. */
  resolveCameraPx(x, y) {
    const cam = this.webcam, s = this.screen;
    const [w, h] = cam.image_px;
    const f = (0.5 * w) / Math.tan((cam.hfov_deg * Math.PI) / 180 / 2.0);
    const imgX = (x - 0.5 * w) / f;
    const imgY = (y - 0.5 * h) / f;
    const depth = s.user_distance_m - cam.position_m[2];
    const userRight = (cam.mirrored ? imgX : -imgX) * depth;
    const roomRight = cam.position_m[0] + userRight;
    const roomUp = cam.position_m[1] - imgY * depth;
    const right = roomRight - s.user_offset_m;
    const up = roomUp - s.user_eye_height_m;
    const vc = this.virtual_camera_m;
    return [vc[0] + right, vc[1] + up, vc[2]];
  }

  /** The point of interest whose sphere contains ``p``, or null. */
  poiAt(p) {
    for (const poi of this.points_of_interest.values()) if (dist(p, poi.position_m) <= poi.radius_m) return poi;
    return null;
  }
}

// Bounds of every scene number: no physical size or time of a scene is below a micro-unit
// (a subnormal window size divides to infinity) or beyond a million.
const SCENE_ANY = new Range({ low: -1e6, high: 1e6 });
const SCENE_POSITIVE = new Range({ low: 1e-6, high: 1e6 });
const SCENE_NON_NEGATIVE = new Range({ low: 0.0, high: 1e6 });
const PIXELS = new Range({ low: 1.0, high: 1e5 });
/** The longest duration, delay or hold a scene (or a cue) may give, seconds. */
export const MAX_DURATION_S = 3600.0;

class SceneReader extends Checker {
  constructor(source) {
    super(source, (path) => `field '${path}'`);
  }
  sobj(value, path, allowed) {
    if (!(value instanceof Map)) this.fail(path, `must be an object, got ${describe(value)}`);
    const unknown = [...value.keys()].filter((k) => !allowed.includes(k)).sort(pyCompare);
    if (unknown.length)
      this.fail(join(path, keyText(unknown[0])), `unknown key (allowed: ${[...allowed].sort(pyCompare).join(", ")})`);
    return value;
  }
  num(value, path, { positive = false, nonneg = false, lo = null, hi = null } = {}) {
    let rule = positive ? SCENE_POSITIVE : nonneg ? SCENE_NON_NEGATIVE : lo !== null || hi !== null ? new Range({ low: lo, high: hi }) : SCENE_ANY;
    // a duration, delay or hold
    if (rule !== SCENE_ANY && path.endsWith("_s")) rule = new Range({ low: rule.low, high: MAX_DURATION_S, lowOpen: rule.lowOpen });
    return this.number(value, path, rule);
  }
  vec(value, path, n, { positive = false, rule = null } = {}) {
    return this.numbers(value, path, n, rule ?? (positive ? SCENE_POSITIVE : SCENE_ANY));
  }
  text(value, path) {
    return this.string(value, path, null, null, { nonempty: true });
  }
}

// Python sorts strings by code point; JS's default sort compares UTF-16 units
const pyCompare = (a, b) => {
  const x = [...a].map((c) => c.codePointAt(0)), y = [...b].map((c) => c.codePointAt(0));
  for (let i = 0; i < Math.min(x.length, y.length); i++) if (x[i] !== y[i]) return x[i] - y[i];
  return x.length - y.length;
};

const TOP = ["format", "schema_version", "name", "character", "virtual_camera", "backdrop_z_m", "screen", "webcam",
  "points_of_interest", "idle_targets", "controller", "dialogue"];

/** Validate a decoded scene document (a Map from parseJson) and build a Scene. */
export function parseScene(doc, source = "<scene>") {
  const r = new SceneReader(source);
  r.sobj(doc, "", TOP);
  if (doc.get("format") !== SCENE_FORMAT) r.fail("format", `must be '${SCENE_FORMAT}', got ${describe(doc.get("format"))}`);
  const version = doc.get("schema_version");
  if (!(isInt(version) && version.value === SCENE_SCHEMA_VERSION) && !(typeof version === "number" && version === SCENE_SCHEMA_VERSION))
    r.fail("schema_version", `must be ${SCENE_SCHEMA_VERSION}, got ${describe(version)}`);
  const kw = { source };
  if (doc.has("name")) kw.name = r.text(doc.get("name"), "name");
  if (doc.has("character")) {
    const c = r.sobj(doc.get("character"), "character", ["position_m", "yaw_deg", "eye_height_m", "face_radius_m"]);
    if (c.has("position_m")) kw.character_position_m = r.vec(c.get("position_m"), "character.position_m", 3);
    if (c.has("yaw_deg")) kw.character_yaw_deg = r.num(c.get("yaw_deg"), "character.yaw_deg", { lo: -360, hi: 360 });
    if (c.has("eye_height_m")) kw.character_eye_height_m = r.num(c.get("eye_height_m"), "character.eye_height_m", { positive: true });
    if (c.has("face_radius_m")) kw.face_radius_m = r.num(c.get("face_radius_m"), "character.face_radius_m", { positive: true });
  }
  if (doc.has("virtual_camera")) {
    const v = r.sobj(doc.get("virtual_camera"), "virtual_camera", ["position_m"]);
    if (v.has("position_m")) {
      kw.virtual_camera_m = r.vec(v.get("position_m"), "virtual_camera.position_m", 3);
      if (kw.virtual_camera_m[2] <= 0)
        r.fail("virtual_camera.position_m[2]", `the user must be in front of the character (z > 0), got ${pyG(kw.virtual_camera_m[2])}`);
    }
  }
  if (doc.has("backdrop_z_m")) kw.backdrop_z_m = r.num(doc.get("backdrop_z_m"), "backdrop_z_m");
  if (doc.has("screen")) {
    const s = r.sobj(doc.get("screen"), "screen", Object.keys(SCREEN_DEFAULTS));
    const sk = { ...SCREEN_DEFAULTS };
    for (const key of ["width_m", "height_m", "top_height_m", "user_distance_m", "user_eye_height_m"])
      if (s.has(key)) sk[key] = r.num(s.get(key), `screen.${key}`, { positive: true });
    if (s.has("user_offset_m")) sk.user_offset_m = r.num(s.get("user_offset_m"), "screen.user_offset_m");
    if (s.has("window_px")) {
      sk.window_px = r.vec(s.get("window_px"), "screen.window_px", 2, { rule: PIXELS });
      sk.window_px.forEach((v, k) => {
        if (v !== Math.round(v)) r.fail(`screen.window_px[${k}]`, `must be whole pixels, got ${pyG(v)}`);
      });
    }
    kw.screen = sk;
    if (sk.height_m > sk.top_height_m)
      r.fail("screen.height_m", "the screen cannot be taller than its top edge's height above the floor (screen.top_height_m)");
  }
  if (doc.has("webcam")) {
    const w = r.sobj(doc.get("webcam"), "webcam", Object.keys(WEBCAM_DEFAULTS));
    const wk = { ...WEBCAM_DEFAULTS };
    if (w.has("position_m")) wk.position_m = r.vec(w.get("position_m"), "webcam.position_m", 3);
    if (w.has("image_px")) wk.image_px = r.vec(w.get("image_px"), "webcam.image_px", 2, { rule: PIXELS });
    if (w.has("hfov_deg")) wk.hfov_deg = r.num(w.get("hfov_deg"), "webcam.hfov_deg", { lo: 1.0, hi: 179.0 });
    if (w.has("mirrored")) wk.mirrored = r.boolean(w.get("mirrored"), "webcam.mirrored");
    kw.webcam = wk;
  }
  const pois = new Map();
  if (doc.has("points_of_interest")) {
    const p = doc.get("points_of_interest");
    if (!(p instanceof Map)) r.fail("points_of_interest", `must be an object of named points, got ${describe(p)}`);
    for (const [name, spec] of p) {
      const path = join("points_of_interest", keyText(name));
      r.sobj(spec, path, ["position_m", "radius_m", "importance"]);
      if (!spec.has("position_m")) r.fail(`${path}.position_m`, "missing");
      const imp = spec.has("importance") ? spec.get("importance") : "low";
      if (typeof imp !== "string" || !(imp in IMPORTANCE_SCALE))
        r.fail(`${path}.importance`, `must be one of ['high', 'low', 'medium'], got ${describe(imp)}`);
      pois.set(name, Object.freeze({
        name,
        position_m: r.vec(spec.get("position_m"), `${path}.position_m`, 3),
        radius_m: r.num(spec.has("radius_m") ? spec.get("radius_m") : 0.25, `${path}.radius_m`, { positive: true }),
        importance: imp,
      }));
    }
    kw.points_of_interest = pois;
  }
  if (doc.has("idle_targets")) {
    const t = doc.get("idle_targets");
    if (!Array.isArray(t)) r.fail("idle_targets", `must be a list of point-of-interest names, got ${describe(t)}`);
    t.forEach((name, i) => {
      if (typeof name !== "string" || !pois.has(name)) r.fail(`idle_targets[${i}]`, `${describe(name)} is not a point of interest`);
      if (t.slice(0, i).includes(name)) r.fail(`idle_targets[${i}]`, `'${name}' is named twice (also idle_targets[${t.indexOf(name)}])`);
    });
    kw.idle_targets = t.slice();
  }
  if (doc.has("controller")) {
    const c = r.sobj(doc.get("controller"), "controller", Object.keys(CONTROLLER_DEFAULTS));
    const ck = { ...CONTROLLER_DEFAULTS };
    for (const [key, value] of c) {
      const path = `controller.${key}`;
      if (key.endsWith("_dbfs")) ck[key] = r.num(value, path, { lo: -200.0, hi: 20.0 });
      else if (key === "mutual_gaze_aversion_probability") ck[key] = r.num(value, path, { lo: 0.0, hi: 1.0 });
      else if (value === null && (key === "motion_hold_s" || key === "speech_onset_hold_s")) ck[key] = null;
      else ck[key] = r.num(value, path, { nonneg: true });
    }
    kw.controller = ck;
  }
  if (doc.has("dialogue")) kw.dialogue = parseDialogue(r, doc.get("dialogue"));
  return new Scene(kw);
}

function parseDialogue(r, d) {
  r.sobj(d, "dialogue", ["rules", "reply_delay_s"]);
  const rules = [];
  const seen = new Map(); // phrase -> the first rule that has it
  const raw = d.has("rules") ? d.get("rules") : [];
  if (!Array.isArray(raw)) r.fail("dialogue.rules", `must be a list, got ${describe(raw)}`);
  raw.forEach((rule, i) => {
    const path = `dialogue.rules[${i}]`;
    r.sobj(rule, path, ["match", "reply", "duration_s"]);
    for (const key of ["match", "reply", "duration_s"]) if (!rule.has(key)) r.fail(`${path}.${key}`, "missing");
    let match = rule.get("match");
    match = typeof match === "string" ? [match] : match;
    if (!Array.isArray(match) || !match.length) r.fail(`${path}.match`, "must be a phrase or a non-empty list of phrases");
    const phrases = match.map((m, j) => normaliseText(r.text(m, `${path}.match[${j}]`)));
    phrases.forEach((phrase, j) => {
      if (!phrase) r.fail(`${path}.match[${j}]`, "holds no word (letters or digits)");
      if (seen.has(phrase)) r.fail(`${path}.match[${j}]`, `'${phrase}' is also a phrase of dialogue.rules[${seen.get(phrase)}], which answers it first`);
      seen.set(phrase, i);
    });
    rules.push(Object.freeze({
      match: phrases,
      reply: r.text(rule.get("reply"), `${path}.reply`),
      duration_s: r.num(rule.get("duration_s"), `${path}.duration_s`, { positive: true }),
    }));
  });
  const delay = r.num(d.has("reply_delay_s") ? d.get("reply_delay_s") : 0.4, "dialogue.reply_delay_s", { nonneg: true });
  return Object.freeze({ rules, reply_delay_s: delay });
}

/** Lower case, letters, digits and apostrophes only, single spaces (dialogue matching). */
export function normaliseText(text) {
  const kept = [...text.toLowerCase()].map((ch) => (/[\p{L}\p{N}]/u.test(ch) || ch === "'" ? ch : " ")).join("");
  return kept.split(/\s+/).filter(Boolean).join(" ");
}

/** Parse a scene file's text (``source`` names it in messages). */
export function parseSceneText(text, source) {
  return parseScene(parseJson(text, oneLine(source)), oneLine(source));
}

let DEFAULT = null;
/** The packaged weapon-shop scene (paper sec. 7.1). */
export function defaultScene() {
  const source = "<packaged weapon_shop_scene.json>";
  return (DEFAULT ??= parseScene(parseJson(WEAPON_SHOP_SCENE, source), source));
}
