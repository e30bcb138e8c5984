// Replaying a cue stream through a controller as the Python run_session does: the cues whose
// time has come are handed to the tick that passes them; without ``seconds`` the run ends
// ``tailS`` after the last cue and the last scripted reply.

import { BAD_CUE_KINDS, CUE_TYPES } from "./cues.js";
import { pyFixed, pyG } from "./pyfmt.js";

/** Run ``ctl`` over ``cues`` (an iterable of Cue in time order); ``onTick(ctl)`` per tick. */
export function runSession(ctl, cues, { seconds = null, tailS = 2.0, onTick = null } = {}) {
  const dt = ctl.dt;
  const it = cues ? cues[Symbol.iterator]() : [][Symbol.iterator]();
  const step = () => {
    const r = it.next();
    return r.done ? null : r.value;
  };
  let nxt = step();
  let endT = null;
  const wall0 = performance.now();
  const batch = [];
  for (;;) {
    const t = ctl.k * dt;
    if (seconds !== null && t >= seconds - 1e-9) break;
    batch.length = 0;
    while (nxt !== null && nxt.t <= t) {
      batch.push(nxt);
      nxt = step();
    }
    if (seconds === null && nxt === null && !ctl.hasScheduled) {
      if (endT === null) endT = t + tailS;
      if (t >= endT - 1e-9) break;
    }
    ctl.tick(batch);
    if (onTick) onTick(ctl);
  }
  let after = nxt !== null ? 1 : 0;
  if (nxt !== null) while (step() !== null) after += 1;
  return { ticks: ctl.k, seconds: ctl.k * dt, rateHz: ctl.rateHz, characters: ctl.n, wallS: (performance.now() - wall0) / 1000,
    drops: { "cues after the end": after } };
}

/** The summary line of ``gazeshare run``. */
export function summaryLine(s, parser) {
  const counts = parser ? parser.counts : Object.fromEntries(CUE_TYPES.map((k) => [k, 0]));
  const bad = parser ? parser.bad : Object.fromEntries(BAD_CUE_KINDS.map((k) => [k, 0]));
  const cues = Object.entries(counts).filter(([, v]) => v).map(([k, v]) => `${k} ${v}`).join(", ") || "none";
  const nbad = Object.values(bad).reduce((a, b) => a + b, 0);
  const badText = Object.entries(bad).filter(([, v]) => v).map(([k, v]) => `${k} ${v}`).join(", ");
  let text = `${s.ticks} ticks (${pyFixed(s.seconds, 2)} s at ${pyG(s.rateHz)} Hz, ${s.characters} character${s.characters !== 1 ? "s" : ""}) in `
    + `${pyFixed(s.wallS, 2)} s; cues: ${cues}; bad cues skipped: ${nbad}` + (nbad ? ` (${badText})` : "");
  const drops = Object.entries(s.drops).filter(([, v]) => v);
  text += "; dropped: " + (drops.map(([k, v]) => `${k} ${v}`).join(", ") || "none");
  return text;
}
