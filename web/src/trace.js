// The trace CSV of docs/runtime.md, formatted as the Python TraceSink writes it: one row per
// tick, or with N characters a ``character`` column first and one row per character.

import { ATTENTION_STATES, CONVERSATION_STATES, TARGET_KINDS } from "./controller.js";
import { pyFixed } from "./pyfmt.js";

export const TRACE_COLUMNS = Object.freeze(["t", "conversation_state", "attention_state", "target_kind", "target_x_m",
  "target_y_m", "target_z_m", "attention_yaw_deg", "attention_pitch_deg", "eye_yaw_deg", "eye_pitch_deg", "head_yaw_deg",
  "head_pitch_deg", "torso_yaw_deg", "torso_pitch_deg", "root_yaw_deg", "R", "L_s", "eye_left_yaw_deg", "eye_left_pitch_deg",
  "eye_right_yaw_deg", "eye_right_pitch_deg", "lid_closed"]);

/** "%.4f" with negative zero written as zero (the trace's number format). */
export function f4(x) {
  const s = pyFixed(x, 4);
  return s.startsWith("-") && Number(s) === 0 ? s.slice(1) : s;
}

/** The header line of an N-character trace. */
export function traceHeader(n) {
  return (n === 1 ? TRACE_COLUMNS : ["character", ...TRACE_COLUMNS]).join(",") + "\n";
}

/** The rows of the controller's current tick. */
export function traceRows(c) {
  const head = `${pyFixed(c.t, 6)},${CONVERSATION_STATES[c.conversationState]},`;
  const rl = `,${f4(c.R)},${f4(c.L_s)},`;
  const e = c.eyeAngles, lids = c.lidClosed;
  let out = "";
  for (let i = 0; i < c.n; i++) {
    const m = c.targetM, p = c.pose, o = 7 * i;
    out += (c.n > 1 ? `${i},` : "") + head
      + `${ATTENTION_STATES[c.attentionState[i]]},${TARGET_KINDS[c.targetKind[i]]},`
      + `${f4(m[3 * i])},${f4(m[3 * i + 1])},${f4(m[3 * i + 2])},`
      + `${f4(c.attentionYawDeg[i])},${f4(c.attentionPitchDeg[i])},`
      + `${f4(p[o])},${f4(p[o + 1])},${f4(p[o + 2])},${f4(p[o + 3])},${f4(p[o + 4])},${f4(p[o + 5])},${f4(p[o + 6])}`
      + rl + `${f4(e[4 * i])},${f4(e[4 * i + 1])},${f4(e[4 * i + 2])},${f4(e[4 * i + 3])},${f4(lids[i])}\n`;
  }
  return out;
}
