#!/usr/bin/env node
// The Node twin of ``gazeshare run`` for cue-log replay: the same arguments give the same
// trace CSV as the Python command, so the two runtimes can be checked on anyone's inputs.
//
//   node web/bin/gazeshare-run.js --cues LOG.jsonl [--params P] [--scene S] [--seed N]
//        [--characters N] [--rate HZ] [--seconds S] [--no-reactive] [--no-dialogue]
//        --trace OUT.csv [--force]

import { InputError } from "../src/strict.js";
import { PROG, USAGE, UsageError, runCommand } from "../src/run.js";
import { oneLine } from "../src/strict.js";

try {
  runCommand(process.argv.slice(2));
} catch (e) {
  if (e instanceof UsageError) {
    process.stderr.write(`${USAGE}\n${PROG}: error: ${e.message}\n`);
    process.exit(2);
  }
  if (!(e instanceof InputError)) throw e;
  process.stderr.write(`${PROG}: error: ${oneLine(e.message)}\n`);
  process.exit(1);
}
