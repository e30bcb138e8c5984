// Strict JSON and typed field checks with the Python runtime's one-line messages
// (gazeshare/model/_strict.py): the parser keeps integers apart from floats, refuses
// duplicate keys, NaN/Infinity become NonFinite markers, and its errors read as Python's.

import { pyG, pyRepr } from "./pyfmt.js";

export const MAX_DEPTH = 64;
export const MAX_NUMBER_CHARS = 100;

/** A refused input: its message is the one line to print (exit code 1 in the CLI). */
export class InputError extends Error {
  constructor(message) {
    super(message);
    this.name = "InputError";
  }
}

/** Stand-in for NaN/Infinity (and over-long numbers) until a typed check refuses it. */
export class NonFinite {
  constructor(text) {
    this.text = text;
  }
  get value() {
    return this.text === "-Infinity" ? -Infinity : this.text === "Infinity" ? Infinity : NaN;
  }
}

/** An integer literal of the JSON text (a float literal parses to a plain number). */
export class JsonInt {
  constructor(text) {
    this.big = BigInt(text);
    this.value = Number(text);
  }
}

const LINE_BREAKS = "\n\r\x00\x0b\x0c\x1c\x1d\x1e\x85\u2028\u2029";

/** ``text`` with line breaks escaped as Python's unicode_escape does. */
export function oneLine(text) {
  text = String(text);
  if (![...LINE_BREAKS].some((c) => text.includes(c))) return text;
  let out = "";
  for (const ch of text) {
    const c = ch.codePointAt(0);
    if (ch === "\\") out += "\\\\";
    else if (ch === "\n") out += "\\n";
    else if (ch === "\r") out += "\\r";
    else if (ch === "\t") out += "\\t";
    else if (c < 0x20 || (c >= 0x7f && c < 0x100)) out += `\\x${c.toString(16).padStart(2, "0")}`;
    else if (c >= 0x100 && c < 0x10000) out += `\\u${c.toString(16).padStart(4, "0")}`;
    else if (c >= 0x10000) out += `\\U${c.toString(16).padStart(8, "0")}`;
    else out += ch;
  }
  return out;
}

export const join = (path, name) => (path ? `${path}.${name}` : name);
export const keyText = (key) => (/^[A-Za-z_][A-Za-z0-9_]*$/.test(key) ? key : pyJsonString(key));
export const short = (text, limit = 40) =>
  text.length <= limit ? text : text.slice(0, limit - 3) + "...";

/** Python's json.dumps of a string (ensure_ascii). */
export function pyJsonString(s) {
  let out = '"';
  for (let i = 0; i < s.length; i++) {
    const c = s.charCodeAt(i);
    const ch = s[i];
    if (ch === '"') out += '\\"';
    else if (ch === "\\") out += "\\\\";
    else if (ch === "\n") out += "\\n";
    else if (ch === "\r") out += "\\r";
    else if (ch === "\t") out += "\\t";
    else if (ch === "\b") out += "\\b";
    else if (ch === "\f") out += "\\f";
    else if (c < 0x20 || c > 0x7e) out += `\\u${c.toString(16).padStart(4, "0")}`;
    else out += ch;
  }
  return out + '"';
}

export const isInt = (v) => v instanceof JsonInt;
export const isNum = (v) => v instanceof JsonInt || typeof v === "number";
export const numValue = (v) => (v instanceof JsonInt ? v.value : v);

/** Python's num_text: repr of a float, str of an int. */
export const numText = (v) => (v instanceof JsonInt ? String(v.big) : pyRepr(v));

/** A short, one-line description of a JSON value (Python's ``describe``). */
export function describe(value) {
  if (value === null || value === undefined) return "null";
  if (typeof value === "boolean") return `${value} (a boolean)`;
  if (value instanceof NonFinite) return value.text;
  if (typeof value === "string") return `a string (${short(pyJsonString(value))})`;
  if (value instanceof JsonInt) {
    const digits = String(value.big < 0n ? -value.big : value.big);
    const bits = value.big === 0n ? 0 : (value.big < 0n ? -value.big : value.big).toString(2).length;
    return bits > 64 ? `an integer of ${digits.length} digits` : short(numText(value));
  }
  if (typeof value === "number") return short(pyRepr(value));
  if (Array.isArray(value)) return `a list of ${value.length}`;
  return "an object";
}

// -- JSON ------------------------------------------------------------------------------

class JsonDecodeError extends Error {
  constructor(msg, text, pos) {
    super(msg);
    const before = text.slice(0, pos);
    this.lineno = (before.match(/\n/g) || []).length + 1;
    this.colno = pos - before.lastIndexOf("\n");
    this.msg = msg;
  }
}

const WS = new Set([" ", "\t", "\n", "\r"]);
const NUMBER_RE = /-?(?:0|[1-9][0-9]*)(\.[0-9]+)?([eE][-+]?[0-9]+)?/y;

/** A JSON object's keys in order, with the keys seen more than once. */
function makeObject(pairs) {
  const obj = new Map();
  const dups = [];
  for (const [k, v] of pairs) {
    if (obj.has(k) && !dups.includes(k)) dups.push(k);
    obj.delete(k); // the last value wins, at its first position (as a Python dict): re-add
    obj.set(k, v);
  }
  if (dups.length) {
    // a Python dict keeps the first position of a repeated key
    const order = [];
    for (const [k] of pairs) if (!order.includes(k)) order.push(k);
    const ordered = new Map(order.map((k) => [k, obj.get(k)]));
    ordered.duplicates = dups;
    return ordered;
  }
  return obj;
}

function decode(text) {
  // the scanner of CPython's json module, with its messages and positions
  const n = text.length;
  const skip = (i) => {
    while (i < n && WS.has(text[i])) i++;
    return i;
  };
  const scanString = (start) => {
    // start: index after the opening quote
    let i = start;
    let out = "";
    for (;;) {
      let j = i;
      while (j < n && text[j] !== '"' && text[j] !== "\\" && text.charCodeAt(j) >= 0x20) j++;
      if (j >= n) throw new JsonDecodeError("Unterminated string starting at", text, start - 1);
      out += text.slice(i, j);
      const ch = text[j];
      if (ch === '"') return [out, j + 1];
      if (ch !== "\\") throw new JsonDecodeError("Invalid control character at", text, j);
      j++;
      if (j >= n) throw new JsonDecodeError("Unterminated string starting at", text, start - 1);
      const e = text[j];
      const simple = { '"': '"', "\\": "\\", "/": "/", b: "\b", f: "\f", n: "\n", r: "\r", t: "\t" };
      if (e in simple) {
        out += simple[e];
        i = j + 1;
        continue;
      }
      if (e !== "u") throw new JsonDecodeError("Invalid \\escape", text, j - 1);
      const hex = (k) => {
        const h = text.slice(k, k + 4);
        if (h.length < 4 || !/^[0-9a-fA-F]{4}$/.test(h))
          throw new JsonDecodeError("Invalid \\uXXXX escape", text, k - 1);
        return parseInt(h, 16);
      };
      let c = hex(j + 1);
      i = j + 5;
      if (c >= 0xd800 && c <= 0xdbff && text[i] === "\\" && text[i + 1] === "u") {
        const c2 = hex(i + 2);
        if (c2 >= 0xdc00 && c2 <= 0xdfff) {
          out += String.fromCharCode(c, c2);
          i += 6;
          continue;
        }
      }
      out += String.fromCharCode(c);
    }
  };
  const scanOnce = (i, depth) => {
    if (i >= n) throw new StopScan(i);
    const ch = text[i];
    if (ch === '"') return scanString(i + 1);
    if (ch === "{") return scanObject(i + 1, depth + 1);
    if (ch === "[") return scanArray(i + 1, depth + 1);
    if (ch === "n" && text.startsWith("null", i)) return [null, i + 4];
    if (ch === "t" && text.startsWith("true", i)) return [true, i + 4];
    if (ch === "f" && text.startsWith("false", i)) return [false, i + 5];
    if (ch === "N" && text.startsWith("NaN", i)) return [new NonFinite("NaN"), i + 3];
    if (ch === "I" && text.startsWith("Infinity", i)) return [new NonFinite("Infinity"), i + 8];
    if (ch === "-" && text.startsWith("-Infinity", i)) return [new NonFinite("-Infinity"), i + 9];
    NUMBER_RE.lastIndex = i;
    const m = NUMBER_RE.exec(text);
    if (m) {
      const lit = m[0];
      const end = i + lit.length;
      if (m[1] !== undefined || m[2] !== undefined) {
        if (lit.length > MAX_NUMBER_CHARS)
          return [new NonFinite(`a number too long (${lit.length} characters; the limit is ${MAX_NUMBER_CHARS})`), end];
        const v = Number(lit);
        return [Number.isFinite(v) ? v : new NonFinite(pyRepr(v)), end];
      }
      if (lit.length > MAX_NUMBER_CHARS)
        return [new NonFinite(`an integer too large (${lit.length} digits; the limit is ${MAX_NUMBER_CHARS})`), end];
      return [new JsonInt(lit), end];
    }
    throw new StopScan(i);
  };
  const value = (i, depth) => {
    try {
      return scanOnce(i, depth);
    } catch (e) {
      if (e instanceof StopScan) throw new JsonDecodeError("Expecting value", text, e.pos);
      throw e;
    }
  };
  const scanObject = (i, depth) => {
    if (depth > 900) throw new TooDeep();
    const pairs = [];
    i = skip(i);
    if (text[i] === "}") return [makeObject(pairs), i + 1];
    if (text[i] !== '"')
      throw new JsonDecodeError("Expecting property name enclosed in double quotes", text, i);
    i++;
    for (;;) {
      let key;
      [key, i] = scanString(i);
      i = skip(i);
      if (text[i] !== ":") throw new JsonDecodeError("Expecting ':' delimiter", text, i);
      i = skip(i + 1);
      let v;
      [v, i] = value(i, depth);
      pairs.push([key, v]);
      i = skip(i);
      const next = i < n ? text[i] : "";
      i++;
      if (next === "}") break;
      if (next !== ",") throw new JsonDecodeError("Expecting ',' delimiter", text, i - 1);
      i = skip(i);
      const q = text[i];
      i++;
      if (q !== '"')
        throw new JsonDecodeError("Expecting property name enclosed in double quotes", text, i - 1);
    }
    return [makeObject(pairs), i];
  };
  const scanArray = (i, depth) => {
    if (depth > 900) throw new TooDeep();
    const out = [];
    i = skip(i);
    if (text[i] === "]") return [out, i + 1];
    for (;;) {
      let v;
      [v, i] = value(i, depth);
      out.push(v);
      i = skip(i);
      const next = i < n ? text[i] : "";
      i++;
      if (next === "]") break;
      if (next !== ",") throw new JsonDecodeError("Expecting ',' delimiter", text, i - 1);
      i = skip(i);
    }
    return [out, i];
  };
  const start = skip(0);
  let [doc, end] = value(start, 0);
  end = skip(end);
  if (end !== n) throw new JsonDecodeError("Extra data", text, end);
  return doc;
}

class StopScan {
  constructor(pos) {
    this.pos = pos;
  }
}
class TooDeep {}

function walk(doc, maxDepth) {
  const stack = [[doc, "", 0]];
  while (stack.length) {
    const [value, path, depth] = stack.pop();
    if (value instanceof Map) {
      if (depth >= maxDepth)
        return [path, `invalid JSON: nested too deeply (the limit is ${maxDepth} levels)`];
      if (value.duplicates) return [join(path, keyText(value.duplicates[0])), "duplicate key"];
      const items = [...value.entries()].reverse();
      for (const [k, v] of items) stack.push([v, join(path, keyText(k)), depth + 1]);
    } else if (Array.isArray(value)) {
      if (depth >= maxDepth)
        return [path, `invalid JSON: nested too deeply (the limit is ${maxDepth} levels)`];
      for (let i = value.length - 1; i >= 0; i--) stack.push([value[i], `${path}[${i}]`, depth + 1]);
    }
  }
  return null;
}

// a high surrogate escape (and its low pair, if any), or a low one on its own; an even run
// of backslashes before it is escaped backslashes, not the escape's own
const SURROGATE = /(?<!\\)((?:\\\\)*)\\u([dD][89abAB][0-9a-fA-F]{2})(\\u[dD][c-fC-F][0-9a-fA-F]{2})?|(?<!\\)((?:\\\\)*)\\u([dD][c-fC-F][0-9a-fA-F]{2})/g;

// A \ud800 escape without its pair is no character: refused, as the Python reader does.
function refuseLoneSurrogates(text, source) {
  for (const m of text.matchAll(SURROGATE)) {
    const lone = m[2] && !m[3] ? m[2] : m[5];
    if (lone) {
      let line = 1;
      for (let i = 0; i < m.index; i++) if (text.charCodeAt(i) === 10) line++;
      throw new InputError(`${source}: invalid JSON at line ${line}: a lone surrogate escape \\u${lone} (half of a character pair, not a character)`);
    }
  }
}

/**
 * Decode JSON ``text`` as the Python runtime does: objects are Maps (``duplicates`` lists
 * repeated keys), integers JsonInt, floats numbers, NaN/Infinity NonFinite. Throws
 * InputError with Python's one line.
 */
export function parseJson(text, source, { maxDepth = MAX_DEPTH, duplicates = false } = {}) {
  if (text.includes("\\u")) refuseLoneSurrogates(text, source);
  let doc;
  try {
    doc = decode(text);
  } catch (e) {
    if (e instanceof JsonDecodeError)
      throw new InputError(`${source}: invalid JSON at line ${e.lineno} column ${e.colno}: ${e.msg}`);
    if (e instanceof TooDeep || e instanceof RangeError)
      throw new InputError(`${source}: invalid JSON: nested too deeply (the limit is ${maxDepth} levels)`);
    throw e;
  }
  const problem = walk(doc, maxDepth);
  if (problem !== null && (!duplicates || problem[1] !== "duplicate key")) {
    const [path, what] = problem;
    throw new InputError(path ? `${source}: ${path}: ${what}` : `${source}: ${what}`);
  }
  return doc;
}

/** UTF-8 text of bytes as the Python readers decode it (a BOM dropped). */
export function decodeUtf8(bytes, source) {
  try {
    const text = new TextDecoder("utf-8", { fatal: true, ignoreBOM: true }).decode(bytes);
    return text.startsWith("\ufeff") ? text.slice(1) : text;
  } catch {
    // find the first bad byte as Python reports it
    let pos = firstBadUtf8(bytes);
    let line = 1;
    for (let i = 0; i < pos; i++) if (bytes[i] === 10) line++;
    const hint = (bytes[0] === 0xff && bytes[1] === 0xfe) || (bytes[0] === 0xfe && bytes[1] === 0xff)
      ? " (it looks like UTF-16; save it as UTF-8)" : "";
    throw new InputError(`${source}: not UTF-8 text (byte 0x${bytes[pos].toString(16).padStart(2, "0")} at offset ${pos}, line ${line})${hint}`);
  }
}

/** The offset Python's UTF-8 decoder reports: the start of the first invalid sequence. */
export function firstBadUtf8(b) {
  for (let i = 0; i < b.length; ) {
    const c = b[i];
    let need = c < 0x80 ? 0 : c >= 0xc2 && c <= 0xdf ? 1 : c >= 0xe0 && c <= 0xef ? 2 : c >= 0xf0 && c <= 0xf4 ? 3 : -1;
    if (need < 0) return i;
    for (let k = 1; k <= need; k++) {
      const d = b[i + k];
      let lo = 0x80, hi = 0xbf;
      if (k === 1 && c === 0xe0) lo = 0xa0;
      if (k === 1 && c === 0xed) hi = 0x9f;
      if (k === 1 && c === 0xf0) lo = 0x90;
      if (k === 1 && c === 0xf4) hi = 0x8f;
      if (d === undefined || d < lo || d > hi) return i;
    }
    i += need + 1;
  }
  return 0;
}

// -- close matches (difflib.get_close_matches) -------------------------------------------

function matchingCount(a, b) {
  // SequenceMatcher(None, a, b): total size of the matching blocks (b has no autojunk < 200)
  const b2j = new Map();
  [...b].forEach((ch, j) => {
    if (!b2j.has(ch)) b2j.set(ch, []);
    b2j.get(ch).push(j);
  });
  const longest = (alo, ahi, blo, bhi) => {
    let besti = alo, bestj = blo, bestsize = 0;
    let j2len = new Map();
    for (let i = alo; i < ahi; i++) {
      const newj2len = new Map();
      for (const j of b2j.get(a[i]) || []) {
        if (j < blo) continue;
        if (j >= bhi) break;
        const k = (j2len.get(j - 1) || 0) + 1;
        newj2len.set(j, k);
        if (k > bestsize) {
          besti = i - k + 1;
          bestj = j - k + 1;
          bestsize = k;
        }
      }
      j2len = newj2len;
    }
    while (besti > alo && bestj > blo && a[besti - 1] === b[bestj - 1]) {
      besti--; bestj--; bestsize++;
    }
    while (besti + bestsize < ahi && bestj + bestsize < bhi && a[besti + bestsize] === b[bestj + bestsize])
      bestsize++;
    return [besti, bestj, bestsize];
  };
  let total = 0;
  const queue = [[0, a.length, 0, b.length]];
  while (queue.length) {
    const [alo, ahi, blo, bhi] = queue.pop();
    const [i, j, k] = longest(alo, ahi, blo, bhi);
    if (k) {
      total += k;
      if (alo < i && blo < j) queue.push([alo, i, blo, j]);
      if (i + k < ahi && j + k < bhi) queue.push([i + k, ahi, j + k, bhi]);
    }
  }
  return total;
}

/** difflib.get_close_matches(word, possibilities, n, cutoff). */
export function closeMatches(word, possibilities, n = 3, cutoff = 0.6) {
  const scored = [];
  for (const x of possibilities) {
    const total = x.length + word.length;
    if (!total) continue;
    const ratio = (2.0 * matchingCount([...x], [...word])) / total;
    if (ratio >= cutoff) scored.push([ratio, x]);
  }
  scored.sort((p, q) => q[0] - p[0] || (q[1] > p[1] ? 1 : q[1] < p[1] ? -1 : 0));
  return scored.slice(0, n).map((s) => s[1]);
}

// -- typed checks ----------------------------------------------------------------------

/** Allowed values of a number (Python's Range). */
export class Range {
  constructor({ low = null, high = null, lowOpen = false, highOpen = false, meaning = "a number" } = {}) {
    Object.assign(this, { low, high, lowOpen, highOpen, meaning });
    Object.freeze(this);
  }
  contains(x) {
    if (this.low !== null && (this.lowOpen ? x <= this.low : x < this.low)) return false;
    if (this.high !== null && (this.highOpen ? x >= this.high : x > this.high)) return false;
    return true;
  }
  describe() {
    const { low: lo, high: hi } = this;
    if (lo !== null && hi !== null)
      return `in ${this.lowOpen ? "(" : "["}${pyG(lo)}, ${pyG(hi)}${this.highOpen ? ")" : "]"}`;
    if (lo !== null) return `${this.lowOpen ? ">" : ">="} ${pyG(lo)}`;
    if (hi !== null) return `${this.highOpen ? "<" : "<="} ${pyG(hi)}`;
    return "finite";
  }
}

export const ANY = new Range();
export const POSITIVE = new Range({ low: 0, lowOpen: true, meaning: "a positive number" });
export const NON_NEGATIVE = new Range({ low: 0, meaning: "a number >= 0" });

/** Typed field checks; every failure is ``<source>: <dotted.field>: <what is wrong>``. */
export class Checker {
  constructor(source, label = null) {
    this.source = oneLine(source);
    this.label = label;
  }
  fail(path, what) {
    if (path && this.label) path = this.label(path);
    throw new InputError(path ? `${this.source}: ${path}: ${what}` : `${this.source}: ${what}`);
  }
  obj(value, path, { required = [], optional = [], closed = true, hint = null } = {}) {
    if (!(value instanceof Map)) this.fail(path, `must be an object, got ${describe(value)}`);
    if (value.duplicates) this.fail(join(path, keyText(value.duplicates[0])), "duplicate key");
    if (closed) {
      const allowed = [...required, ...optional];
      for (const key of value.keys()) {
        if (!allowed.includes(key)) {
          const close = closeMatches(key, allowed, 1);
          const tip = close.length ? ` (did you mean ${join(path, close[0])}?)`
            : allowed.length <= 8 ? `; expected ${allowed.join(", ")}` : hint ? ` (${hint})` : "";
          this.fail(join(path, keyText(key)), "unknown key" + tip);
        }
      }
    }
    for (const key of required) if (!value.has(key)) this.fail(join(path, key), "missing (required)");
    return value;
  }
  number(value, path, rule = ANY) {
    if (value instanceof NonFinite) this.fail(path, `must be a finite number, got ${value.text}`);
    if (!isNum(value)) this.fail(path, `must be a number, got ${describe(value)}`);
    const x = numValue(value);
    if (!Number.isFinite(x)) {
      if (isInt(value)) this.fail(path, "must be a finite number, got an integer too large for a float");
      this.fail(path, `must be a finite number, got ${pyRepr(x)}`);
    }
    if (!rule.contains(x)) this.fail(path, `must be ${rule.describe()}, got ${short(numText(value))}`);
    return x;
  }
  integer(value, path, minimum = 0, maximum = null) {
    if (!isInt(value)) this.fail(path, `must be an integer, got ${describe(value)}`);
    if (value.big < BigInt(minimum)) this.fail(path, `must be >= ${minimum}, got ${describe(value)}`);
    if (maximum !== null && value.big > BigInt(maximum))
      this.fail(path, `must be <= ${maximum}, got ${describe(value)}`);
    return value.value;
  }
  string(value, path, pattern = null, example = null, { nonempty = false } = {}) {
    if (typeof value !== "string") this.fail(path, `must be a string, got ${describe(value)}`);
    if (nonempty && !value) this.fail(path, "must be a non-empty string");
    if (pattern && !pattern.test(value))
      this.fail(path, `must look like ${example}, got ${short(pyJsonString(value))}`);
    return value;
  }
  boolean(value, path) {
    if (typeof value !== "boolean") this.fail(path, `must be true or false, got ${describe(value)}`);
    return value;
  }
  numbers(value, path, n = null, rule = ANY) {
    if (!Array.isArray(value))
      this.fail(path, `must be a list of ${n !== null ? n : ""} numbers, got ${describe(value)}`.replace("of  ", "of "));
    if (n !== null && value.length !== n) this.fail(path, `must have ${n} elements, got ${value.length}`);
    return value.map((v, i) => this.number(v, `${path}[${i}]`, rule));
  }
  freeJson(value, path, depth = 0, maxDepth = 32) {
    if (depth > maxDepth) this.fail(path, `nested more than ${maxDepth} levels deep`);
    if (value instanceof NonFinite) this.fail(path, `must be finite, got ${value.text}`);
    if (value instanceof Map) {
      this.obj(value, path, { closed: false });
      const out = {};
      for (const [k, v] of value) out[k] = this.freeJson(v, join(path, keyText(k)), depth + 1, maxDepth);
      return out;
    }
    if (Array.isArray(value)) return value.map((v, i) => this.freeJson(v, `${path}[${i}]`, depth + 1, maxDepth));
    if (isInt(value)) {
      if (!Number.isFinite(value.value)) this.fail(path, "integer too large for a float");
      return value.value;
    }
    return value;
  }
}
