// Parameter files (gazeshare.params, schema_version 2): the paper's values and the reader,
// with the same checks and one-line messages as the Python loader (docs/parameter-file.md).
// A version-1 file reads as the paper's share model, as in Python.

import { pyRepr } from "./pyfmt.js";
import {
  Checker, InputError, Range, closeMatches, describe, isInt, join, keyText, numText, oneLine,
  parseJson, pyJsonString, short,
} from "./strict.js";

export const FORMAT = "gazeshare.params";
export const SCHEMA_VERSION = 2;
/** Share models: ``paper`` is eq. 3-8 as printed; ``eye_range`` adds the start position, a
 * head gain and the eye's motor range (docs/share-model.md) and contains ``paper``. */
export const SHARE_MODELS = Object.freeze(["paper", "eye_range"]);
/** The eye-range model's fields of ``share``, in the file's order. */
export const EYE_RANGE_FIELDS = Object.freeze(["eye_start_gain", "head_gain", "eye_range_deg", "head_start_gain"]);
export const MAX_FILE_BYTES = 1 << 20;
export const IMPORTANCE_SCALE = Object.freeze({ low: 1.0, medium: 0.75, high: 0.5 });
export const CONVERSATION_STATES = Object.freeze(["idle", "speaking_start", "speaking", "speaking_end", "listening"]);

const state = (R, L_s) => ({ R, L_s });

/** The paper's values (sec. 3.1-3.2, Table 1, sec. 6) with the literature timing defaults. */
export function paperParams() {
  return deepFreeze({
    // eq. 3-8; the eye-range fields at the point where that model is eq. 3-8 exactly
    share: {
      yaw_breakpoints_deg: [15.0, 30.0, 50.0, 130.0], pitch_breakpoints_deg: [10.0, 20.0], alpha: 1.0, beta: 1.0,
      model: "paper", eye_start_gain: 0.0, head_gain: 1.0, eye_range_deg: 180.0, head_start_gain: 0.0,
    },
    transition: {
      eye_peak_velocity_deg_s: 500.0, eye_velocity_scale_deg: 14.0, eye_max_deg: 45.0,
      eye_max_pitch_deg: 40.0, head_latency_s: 0.04, head_duration_base_s: 0.2,
      head_duration_per_deg_s: 0.004, torso_latency_s: 0.1, torso_duration_base_s: 0.3,
      torso_duration_per_deg_s: 0.005, root_latency_s: 0.15, root_duration_base_s: 0.5,
      root_duration_per_deg_s: 0.01, retarget_scale_deg: 5.0, t0_s: 0.25, t0_motion_scale: 0.4,
      t0_speech_ref_dbfs: -30.0, t0_speech_db_per_halving: 10.0, t0_min_s: 0.05, t0_max_s: 1.0,
    },
    attention: {
      // Table 1, in the order of the Python defaults (the field tree's order)
      states: {
        idle: state(0.5, 1.0), speaking: state(0.5, 1.0), speaking_start: state(0.75, 1.0),
        speaking_end: state(0.75, 1.0), listening: state(0.75, 1.5),
      },
      mutual_gaze_aversion_after_s: 1.0,
      joint_attention_dwell_s: 2.0,
      motion: state(0.1, 1.0),
      speech_onset: state(1.0, 1.5),
    },
    // blinks, saccades while the gaze is held, the two eyes (docs/eyes.md)
    eyes: {
      interpupillary_distance_m: 0.063,
      blink_rate_per_min: { idle: 17.0, speaking_start: 26.0, speaking: 26.0, speaking_end: 26.0, listening: 26.0 },
      blink_interval_cv: 0.8, blink_close_s: 0.08, blink_closed_s: 0.03, blink_open_s: 0.17,
      gaze_blink_max: 0.9, gaze_blink_half_deg: 30.0, gaze_blink_width_deg: 6.0, lid_per_deg_down: 0.01,
      face_talking: { interval_mean_s: 0.8, mouth_probability: 0.1 },
      face_listening: { interval_mean_s: 1.2, mouth_probability: 0.3 },
      face_interval_cv: 0.5, mouth_below_eyes_m: 0.07, saccade_base_s: 0.025, saccade_per_deg_s: 0.0024,
      microsaccade_rate_hz: 1.5, microsaccade_interval_cv: 0.5, microsaccade_mean_deg: 0.35, microsaccade_cv: 0.5,
      microsaccade_max_deg: 1.0,
    },
  });
}

function deepFreeze(o) {
  for (const v of Object.values(o)) if (v && typeof v === "object") deepFreeze(v);
  return Object.freeze(o);
}

// -- the field tree ----------------------------------------------------------------------

const UNIT = new Range({ low: 0, high: 1, meaning: "a weight or rate" });
const PER_MIN = new Range({ low: 0, high: 120 });
const r = (low, high, lowOpen = false) => new Range({ low, high, lowOpen });
const PATH_RULES = {
  "share.yaw_breakpoints_deg": new Range({ low: 0, high: 180, lowOpen: true }),
  "share.pitch_breakpoints_deg": new Range({ low: 0, high: 90, lowOpen: true }),
  "share.alpha": new Range({ low: 0, high: 1 }),
  "share.beta": new Range({ low: 0, high: 1 }),
  "share.eye_start_gain": r(-2, 2),
  "share.head_gain": r(0, 1),
  "share.eye_range_deg": r(0, 180, true),
  "share.head_start_gain": r(-2, 2),
  "transition.eye_max_deg": new Range({ low: 0, high: 90, lowOpen: true }),
  "transition.eye_max_pitch_deg": new Range({ low: 0, high: 90, lowOpen: true }),
  "eyes.interpupillary_distance_m": r(0, 0.2, true),
  "eyes.blink_interval_cv": r(0, 5, true),
  "eyes.blink_close_s": r(0, 1, true),
  "eyes.blink_closed_s": r(0, 1),
  "eyes.blink_open_s": r(0, 2, true),
  "eyes.gaze_blink_max": r(0, 1),
  "eyes.gaze_blink_half_deg": r(0, 180),
  "eyes.gaze_blink_width_deg": r(0, 90, true),
  "eyes.lid_per_deg_down": r(0, 1),
  "eyes.face_interval_cv": r(0, 5, true),
  "eyes.mouth_below_eyes_m": r(0, 0.2),
  "eyes.saccade_base_s": r(0, 0.2),
  "eyes.saccade_per_deg_s": r(0, 0.05),
  "eyes.microsaccade_rate_hz": r(0, 10),
  "eyes.microsaccade_interval_cv": r(0, 5, true),
  "eyes.microsaccade_mean_deg": r(0, 2, true),
  "eyes.microsaccade_cv": r(0, 5, true),
  "eyes.microsaccade_max_deg": r(0, 2, true),
};
const NAME_RULES = {
  R: UNIT,
  L_s: new Range({ low: 0, high: 3600, lowOpen: true }),
  t0_motion_scale: new Range({ low: 0, high: 1, lowOpen: true }),
  t0_speech_db_per_halving: r(0.01, 200),
  eye_velocity_scale_deg: r(0.01, 360),
  interval_mean_s: r(0.05, 60),
  mouth_probability: r(0, 1),
};
const SUFFIX_RULES = [
  ["_per_deg_s", r(0, 1)],
  ["_per_min", PER_MIN],
  ["_deg_s", r(0, 5000, true)],
  ["_s", r(0, 3600)],
  ["_dbfs", r(-200, 0)],
  ["_scale", new Range({ low: 0, lowOpen: true })],
  ["_scale_deg", r(0.01, 360)],
  ["_deg", new Range()],
];

function ruleFor(path) {
  if (path in PATH_RULES) return PATH_RULES[path];
  const parts = path.split(".");
  const name = parts[parts.length - 1];
  if (name in NAME_RULES) return NAME_RULES[name];
  // a rate per conversation state
  if (parts.length >= 3 && parts[parts.length - 2].endsWith("_per_min")) return PER_MIN;
  for (const [suffix, rule] of SUFFIX_RULES) if (name.endsWith(suffix)) return rule;
  return new Range();
}

function build(value, path) {
  if (Array.isArray(value)) {
    const name = path.split(".").pop();
    return { leaf: true, kind: "number", path, shape: [value.length], rule: ruleFor(path), increasing: name.includes("breakpoints") };
  }
  if (typeof value === "number") return { leaf: true, kind: "number", path, shape: [], rule: ruleFor(path), increasing: false };
  if (typeof value === "string") return { leaf: true, kind: "string", path, shape: [], rule: null, increasing: false };
  const children = {};
  for (const [k, v] of Object.entries(value)) children[k] = build(v, join(path, k));
  return { leaf: false, path, children };
}

let TREE = null;
/** The tree of fields of the parameters, from the paper's values. */
export function fieldTree() {
  return (TREE ??= build(paperParams(), ""));
}

function* leaves(node = fieldTree()) {
  if (node.leaf) {
    yield node;
    return;
  }
  for (const child of Object.values(node.children)) yield* leaves(child);
}

/** Dotted path -> leaf of every numeric field (the keys ``uncertainty`` may use). */
export function numericFields() {
  return new Map([...leaves()].filter((l) => l.kind === "number").map((l) => [l.path, l]));
}

function* boundPairs(node) {
  for (const [name, child] of Object.entries(node.children)) {
    if (child.leaf && child.kind === "number" && !child.shape.length && name.includes("_min")) {
      const other = name.replace("_min", "_max");
      const partner = node.children[other];
      if (partner && partner.leaf && partner.kind === "number" && !partner.shape.length) yield [name, other];
    }
  }
}

// -- the checks --------------------------------------------------------------------------

const UNCERTAINTY_KEYS = ["std", "ci95_low", "ci95_high", "identified"];
const TOP_LEVEL_KEYS = ["format", "schema_version", "share", "transition", "attention", "uncertainty", "provenance"];
// sections a file may leave out: they load with their defaults
const OPTIONAL_TOP_LEVEL_KEYS = ["eyes"];
const PROVENANCE_REQUIRED = ["tool_version", "created_utc"];
const PROVENANCE_OPTIONAL = ["inputs", "counts", "residual_rms_deg", "solver", "goodness_of_fit", "model_selection", "notes",
  "extra"];
const GOODNESS_VERDICTS = ["adequate", "inadequate"];
const COUNT_KEYS = ["subjects", "trials", "samples"];
const UTC_RE = /^[0-9]{4}-[0-9]{2}-[0-9]{2}T[0-9]{2}:[0-9]{2}:[0-9]{2}(\.[0-9]+)?(Z|\+00:00)$/;
const SHA256_RE = /^[0-9a-f]{64}$/;

// Functions lifting a document (a Map) from version v to v + 1, as the Python loader's.
const MIGRATIONS = {
  // Version 2 adds the share model's name and the eye-range model's parameters: a version-1
  // file is the paper's model (eq. 3-8), whose file has none of them.
  1: (doc) => {
    const share = doc.get("share");
    // not an object, or with keys twice: the field walk names what is wrong
    if (!(share instanceof Map) || share.duplicates) return doc;
    const paper = paperParams().share;
    const added = ["model", ...EYE_RANGE_FIELDS];
    // a version-1 file has none of these: the walk refuses the mix
    if (added.some((k) => share.has(k))) return doc;
    const lifted = new Map(share);
    for (const k of added) lifted.set(k, paper[k]);
    const out = new Map(doc);
    out.set("schema_version", 2);
    out.set("share", lifted);
    return out;
  },
};

class ParamChecker extends Checker {
  obj(value, path, opts = {}) {
    return super.obj(value, path, { hint: "the fields are listed in docs/parameter-file.md", ...opts });
  }

  node(node, value) {
    if (node.leaf) return this.leaf(node, value);
    this.obj(value, node.path, { required: Object.keys(node.children) });
    const built = {};
    for (const [name, child] of Object.entries(node.children)) built[name] = this.node(child, value.get(name));
    for (const [low, high] of boundPairs(node)) {
      if (built[low] > built[high])
        this.fail(join(node.path, low), `must be <= ${join(node.path, high)} (${pyRepr(built[high])}), got ${pyRepr(built[low])}`);
    }
    return built;
  }

  leaf(leaf, value) {
    if (leaf.kind === "string") {
      const text = this.string(value, leaf.path);
      return leaf.path === "share.model" ? this.oneOf(text, leaf.path, SHARE_MODELS) : text;
    }
    if (!leaf.shape.length) return this.number(value, leaf.path, leaf.rule);
    const n = leaf.shape[0];
    if (!Array.isArray(value)) this.fail(leaf.path, `must be a list of ${n} numbers, got ${describe(value)}`);
    if (value.length !== n) this.fail(leaf.path, `must have ${n} elements, got ${value.length}`);
    const out = [];
    value.forEach((item, i) => {
      const x = this.number(item, `${leaf.path}[${i}]`, leaf.rule);
      if (leaf.increasing && i && !(x > out[out.length - 1]))
        this.fail(`${leaf.path}[${i}]`, `must be greater than ${leaf.path}[${i - 1}] (${pyRepr(out[out.length - 1])}), got ${numText(item)}`);
      out.push(x);
    });
    return out;
  }

  uncertainty(value) {
    this.obj(value, "uncertainty", { closed: false });
    const fields = numericFields();
    const out = {};
    for (const [key, entry] of value) {
      const path = /^[A-Za-z_][A-Za-z0-9_.[\]]*$/.test(key) ? "uncertainty." + key : `uncertainty[${pyJsonString(key)}]`;
      const leaf = fields.get(key);
      if (!leaf) {
        const hint = closeMatches(key, [...fields.keys()], 1);
        this.fail(path, "not a numeric parameter field" + (hint.length ? ` (did you mean ${hint[0]}?)` : ""));
      }
      out[key] = this.uncertaintyEntry(leaf, entry, path);
    }
    return out;
  }

  uncertaintyEntry(leaf, entry, path) {
    this.obj(entry, path, { required: UNCERTAINTY_KEYS.slice(0, 3), optional: UNCERTAINTY_KEYS.slice(3) });
    const n = leaf.shape.length ? leaf.shape[0] : null;
    const ident = entry.has("identified") ? entry.get("identified") : true;
    const ipath = `${path}.identified`;
    let flags;
    if (Array.isArray(ident) && n !== null) {
      if (ident.length !== n) this.fail(ipath, `must have ${n} elements like ${leaf.path}, got ${ident.length}`);
      flags = ident.map((v, i) => this.boolean(v, `${ipath}[${i}]`));
    } else {
      if (typeof ident !== "boolean") {
        const want = n !== null ? "true/false or a list of them" : "true or false";
        this.fail(ipath, `must be ${want}, got ${describe(ident)}`);
      }
      flags = Array(n ?? 1).fill(ident);
    }
    const parts = {};
    for (const name of UNCERTAINTY_KEYS.slice(0, 3)) {
      const raw = entry.get(name);
      const p = `${path}.${name}`;
      let items, paths;
      if (n === null) {
        items = [raw];
        paths = [p];
      } else {
        if (!Array.isArray(raw)) this.fail(p, `must be a list of ${n} numbers like ${leaf.path}, got ${describe(raw)}`);
        if (raw.length !== n) this.fail(p, `must have ${n} elements like ${leaf.path}, got ${raw.length}`);
        items = raw;
        paths = raw.map((_, i) => `${p}[${i}]`);
      }
      parts[name] = items.map((item, i) => {
        if (item === null) {
          if (flags[i]) this.fail(paths[i], "null is only allowed where identified is false");
          return null;
        }
        return this.number(item, paths[i], name === "std" ? new Range({ low: 0 }) : new Range());
      });
    }
    parts.ci95_low.forEach((lo, i) => {
      const hi = parts.ci95_high[i];
      if (lo !== null && hi !== null && lo > hi)
        this.fail(`${path}.ci95_low` + (n !== null ? `[${i}]` : ""), `must be <= ci95_high (${pyRepr(hi)}), got ${pyRepr(lo)}`);
    });
    const out = {};
    for (const [name, vals] of Object.entries(parts)) out[name] = n !== null ? vals : vals[0];
    if (entry.has("identified")) out.identified = Array.isArray(ident) ? flags : ident;
    return out;
  }

  provenance(value) {
    const p = "provenance";
    this.obj(value, p, { required: PROVENANCE_REQUIRED, optional: PROVENANCE_OPTIONAL });
    const out = {
      tool_version: this.string(value.get("tool_version"), `${p}.tool_version`),
      created_utc: this.utc(value.get("created_utc"), `${p}.created_utc`),
    };
    if (value.has("inputs")) {
      const inputs = value.get("inputs");
      if (!Array.isArray(inputs)) this.fail(`${p}.inputs`, `must be a list of objects, got ${describe(inputs)}`);
      out.inputs = inputs.map((item, i) => {
        const ip = `${p}.inputs[${i}]`;
        this.obj(item, ip, { required: ["path", "sha256"], optional: ["bytes"] });
        const rec = {
          path: this.string(item.get("path"), `${ip}.path`),
          sha256: this.string(item.get("sha256"), `${ip}.sha256`, SHA256_RE, "64 lowercase hex digits"),
        };
        if (item.has("bytes")) rec.bytes = this.integer(item.get("bytes"), `${ip}.bytes`);
        return rec;
      });
    }
    if (value.has("counts")) {
      const counts = this.obj(value.get("counts"), `${p}.counts`, { optional: COUNT_KEYS });
      out.counts = {};
      for (const [k, v] of counts) out.counts[k] = this.integer(v, `${p}.counts.${k}`);
    }
    if (value.has("residual_rms_deg")) {
      const v = value.get("residual_rms_deg");
      out.residual_rms_deg = v === null ? null : this.number(v, `${p}.residual_rms_deg`, new Range({ low: 0 }));
    }
    if (value.has("solver")) {
      const sp = `${p}.solver`;
      const solver = this.obj(value.get("solver"), sp, { required: ["name"], optional: ["options", "iterations", "converged"] });
      const rec = { name: this.string(solver.get("name"), `${sp}.name`) };
      if (solver.has("options")) {
        this.obj(solver.get("options"), `${sp}.options`, { closed: false });
        rec.options = this.freeJson(solver.get("options"), `${sp}.options`);
      }
      for (const [key, check] of [["iterations", (v, q) => this.integer(v, q)], ["converged", (v, q) => this.boolean(v, q)]]) {
        if (solver.has(key)) {
          const v = solver.get(key);
          rec[key] = v === null ? null : check(v, `${sp}.${key}`);
        }
      }
      out.solver = rec;
    }
    if (value.has("goodness_of_fit")) {
      const gp = `${p}.goodness_of_fit`;
      const gof = this.obj(value.get("goodness_of_fit"), gp, { required: ["verdict", "residual_scale_deg", "noise_deg"], closed: false });
      const rec = this.freeJson(gof, gp);
      this.oneOf(gof.get("verdict"), `${gp}.verdict`, GOODNESS_VERDICTS);
      for (const key of ["residual_scale_deg", "noise_deg"]) {
        const v = gof.get(key);
        rec[key] = v === null ? null : this.number(v, `${gp}.${key}`, new Range({ low: 0 }));
      }
      out.goodness_of_fit = rec;
    }
    if (value.has("model_selection")) {
      const mp = `${p}.model_selection`;
      const sel = this.obj(value.get("model_selection"), mp, { required: ["selected", "rule", "candidates"], closed: false });
      const rec = this.freeJson(sel, mp);
      this.oneOf(sel.get("selected"), `${mp}.selected`, SHARE_MODELS);
      this.obj(sel.get("candidates"), `${mp}.candidates`, { closed: false });
      out.model_selection = rec;
    }
    if (value.has("notes")) out.notes = this.string(value.get("notes"), `${p}.notes`);
    if (value.has("extra")) {
      this.obj(value.get("extra"), `${p}.extra`, { closed: false });
      out.extra = this.freeJson(value.get("extra"), `${p}.extra`);
    }
    return out;
  }

  oneOf(value, path, allowed) {
    if (!allowed.includes(value)) this.fail(path, `must be one of ${allowed.join(", ")}, got ${short(pyJsonDumps(value))}`);
    return value;
  }

  utc(value, path) {
    this.string(value, path, UTC_RE, "an ISO 8601 UTC time such as 2026-01-31T12:00:00Z");
    if (!validDateTime(value)) this.fail(path, `not a valid date and time, got ${short(pyJsonDumps(value))}`);
    return value;
  }

  document(doc) {
    if (!(doc instanceof Map)) this.fail("", `must be a JSON object (a gazeshare parameter file), got ${describe(doc)}`);
    if (doc.duplicates) this.fail(keyText(doc.duplicates[0]), "duplicate key");
    if (!doc.has("format")) this.fail("format", `missing; not a gazeshare parameter file (expected "format": "${FORMAT}")`);
    if (doc.get("format") !== FORMAT) this.fail("format", `must be "${FORMAT}", got ${describe(doc.get("format"))}`);
    if (!doc.has("schema_version")) this.fail("schema_version", "missing (required)");
    const version = doc.get("schema_version");
    if (!isInt(version)) this.fail("schema_version", `must be an integer, got ${describe(version)}`);
    if (version.big > BigInt(SCHEMA_VERSION))
      this.fail("schema_version", `${version.big} was written by a newer gazeshare (this one reads up to ${SCHEMA_VERSION}); upgrade gazeshare to read it`);
    if (version.big < 1n) this.fail("schema_version", `must be >= 1, got ${version.big}`);
    for (let v = Number(version.big); v < SCHEMA_VERSION; v++) doc = MIGRATIONS[v](doc);
    this.obj(doc, "", { required: TOP_LEVEL_KEYS, optional: OPTIONAL_TOP_LEVEL_KEYS });
    const tree = fieldTree();
    const params = {};
    const paper = paperParams();
    for (const [name, child] of Object.entries(tree.children))
      params[name] = doc.has(name) ? this.node(child, doc.get(name)) : paper[name];
    const uncertainty = this.uncertainty(doc.get("uncertainty"));
    const provenance = this.provenance(doc.get("provenance"));
    return { params: deepFreeze(params), uncertainty, provenance };
  }
}

/** json.dumps of a decoded value, for messages (strings, numbers, literals). */
function pyJsonDumps(v) {
  if (typeof v === "string") return pyJsonString(v);
  if (v === null) return "null";
  if (typeof v === "boolean") return String(v);
  if (v && v.text !== undefined) return v.text;
  if (isInt(v) || typeof v === "number") return numText(v);
  if (Array.isArray(v)) return "[" + v.map(pyJsonDumps).join(", ") + "]";
  return "{" + [...v].map(([k, x]) => `${pyJsonString(k)}: ${pyJsonDumps(x)}`).join(", ") + "}";
}

function validDateTime(text) {
  const [y, mo, d, h, mi, s] = text.match(/[0-9]+/g).slice(0, 6).map(Number);
  const leap = (y % 4 === 0 && y % 100 !== 0) || y % 400 === 0;
  const days = [31, leap ? 29 : 28, 31, 30, 31, 30, 31, 31, 30, 31, 30, 31];
  return y >= 1 && mo >= 1 && mo <= 12 && d >= 1 && d <= days[mo - 1] && h <= 23 && mi <= 59 && s <= 59;
}

/**
 * Validate a parsed gazeshare.params document (a Map from {@link parseJson}) and return
 * ``{params, uncertainty, provenance}``; throws InputError ``<source>: <field>: <problem>``.
 */
export function paramsFromDoc(doc, source = "params") {
  return new ParamChecker(oneLine(String(source))).document(doc);
}

/**
 * Read a parameter file from its text (``source`` names it in messages).
 * @param {string} text
 * @param {string} source
 * @returns {{params: object, uncertainty: object, provenance: object}}
 * @throws {InputError} one line: ``<source>: <field>: <what is wrong>``
 */
export function parseParamsText(text, source) {
  return paramsFromDoc(parseJson(text, oneLine(source), { duplicates: true }), source);
}

export { InputError };
