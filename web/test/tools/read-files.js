#!/usr/bin/env node
// Read many input files with the JavaScript readers and print one JSON line per file:
// {"file", "error"} or {"file", "value"}. ``read-files.js params|scene|cues FILE...``.
// tests/test_web.py compares the lines with what the Python readers say about the same files.

import fs from "node:fs";
import { CueParser, defaultScene } from "../../src/index.js";
import { cueFile, loadParams, loadScene } from "../../src/node.js";
import { InputError } from "../../src/strict.js";

const [kind, ...files] = process.argv.slice(2);
const out = [];
for (const file of files) {
  try {
    if (kind === "params") out.push({ file, value: loadParams(file).params });
    else if (kind === "scene") {
      const s = loadScene(file);
      out.push({ file, value: { name: s.name, virtual_camera_m: s.virtual_camera_m, controller: s.controller, idle_targets: s.idle_targets } });
    } else {
      const warnings = [];
      const parser = new CueParser(defaultScene(), { warn: (m) => warnings.push(m), source: file });
      const cues = [...cueFile(file, parser)].map((c) => [c.t, c.code, c.point, Number.isNaN(c.value) ? null : c.value, c.text]);
      out.push({ file, value: { cues, warnings, bad: parser.bad, counts: parser.counts } });
    }
  } catch (e) {
    if (!(e instanceof InputError)) throw e;
    out.push({ file, error: e.message });
  }
}
fs.writeSync(1, out.map((o) => JSON.stringify(o)).join("\n") + "\n");
