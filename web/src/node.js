// Node-only file readers with the Python readers' refusals (not regular files, size caps,
// UTF-8), for the command-line twin and tests.

import fs from "node:fs";
import { CueParser, iterCueBytes } from "./cues.js";
import { MAX_FILE_BYTES, parseParamsText } from "./params.js";
import { SCENE_MAX_BYTES, parseSceneText } from "./scene.js";
import { InputError, decodeUtf8, oneLine } from "./strict.js";

const KINDS = [["isDirectory", "a folder"], ["isFIFO", "a FIFO (named pipe)"], ["isCharacterDevice", "a character device"],
  ["isBlockDevice", "a block device"], ["isSocket", "a socket"]];

/** The bytes of an input file; one InputError line for anything the Python opener refuses. */
export function readInput(path, what, maxBytes = null) {
  const source = oneLine(path);
  if (path.split("/").pop().includes(".gz-tmp"))
    throw new InputError(`${source}: is a temporary file left by gazeshare (its name holds '.gz-tmp'), not ${what}`);
  let st;
  try {
    st = fs.statSync(path);
  } catch (e) {
    const reason = e.code === "ELOOP" ? "a loop of symbolic links" : e.code === "ENOENT" ? "No such file or directory"
      : e.code === "EACCES" ? "Permission denied" : e.message;
    throw new InputError(`${source}: cannot read: ${reason}`);
  }
  if (!st.isFile()) {
    const kind = KINDS.find(([test]) => st[test]())?.[1] ?? "not a regular file";
    throw new InputError(`${source}: cannot read: is ${kind}, not ${what}`);
  }
  if (maxBytes !== null && st.size > maxBytes)
    throw new InputError(`${source}: file is too large for ${what} (${st.size} bytes; the limit is ${maxBytes})`);
  try {
    return fs.readFileSync(path);
  } catch (e) {
    throw new InputError(`${source}: cannot read: ${e.code === "EACCES" ? "Permission denied" : e.message}`);
  }
}

/** Read and validate a parameter file. */
export function loadParams(path) {
  const bytes = readInput(path, "a parameter file", MAX_FILE_BYTES);
  return parseParamsText(decodeUtf8(bytes, oneLine(path)), path);
}

/** Read and validate a scene file. */
export function loadScene(path) {
  const bytes = readInput(path, "a scene file", SCENE_MAX_BYTES);
  return parseSceneText(decodeUtf8(bytes, oneLine(path)), path);
}

/** The cues of a JSON Lines file (read whole), bad lines counted by ``parser``. */
export function cueFile(path, parser) {
  return iterCueBytes(readInput(path, "a cue log"), parser, path);
}

export { CueParser };
