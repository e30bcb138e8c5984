// The exact share model (paper eq. 1-8) with the root turn beyond b4, as
// gazeshare/model/_share.py: same formulas in the same operation order.
//
// Extension point: the runtime asks ``shareModel.split(yaw, pitch, share, scale)`` for the
// seven goal angles; a richer share model (more joints, other rules) is a different object
// with the same method, passed to the Controller as ``shareModel``.

import { IMPORTANCE_SCALE } from "./params.js";

/** Alpha multiplier for an importance name ("low", "medium", "high") or a number. */
export function importanceScale(importance) {
  if (typeof importance === "number") return importance;
  if (!(importance in IMPORTANCE_SCALE))
    throw new RangeError(`importance must be one of high, low, medium, got '${importance}'`);
  return IMPORTANCE_SCALE[importance];
}

const clip01 = (x) => Math.min(Math.max(x, 0.0), 1.0);

/**
 * The seven share angles [eye yaw, eye pitch, head yaw, head pitch, torso yaw, torso pitch,
 * root yaw] of an attention direction (degrees, yaw left +, pitch up +, relative to the
 * current root). ``scale`` multiplies alpha (importance).
 */
export function exactSplit(yaw, pitch, share, scale = 1.0) {
  const [b1, b2, b3, b4] = share.yaw_breakpoints_deg;
  const [c1, c2] = share.pitch_breakpoints_deg;
  const alpha = share.alpha * scale;
  const beta = share.beta;
  const absYaw = Math.abs(yaw);
  const sign = yaw > 0 ? 1.0 : yaw < 0 ? -1.0 : 0.0;
  const root = sign * Math.max(absYaw - b4, 0.0);
  const rest = yaw - root;
  const ax = Math.min(absYaw, b4);
  const ay = Math.abs(pitch);
  const eyeX = alpha * (1.0 - clip01((ax - b1) / (b2 - b1)));
  const headX = beta * (1.0 - eyeX - 0.5 * clip01((ax - b3) / (b4 - b3)));
  const eyeY = alpha * (1.0 - clip01((ay - c1) / (c2 - c1)));
  const headY = beta * (1.0 - eyeY);
  const ex = eyeX * rest;
  const hx = headX * rest;
  const ey = eyeY * pitch;
  const hy = headY * pitch;
  return [ex, ey, hx, hy, rest - ex - hx, pitch - ey - hy, root];
}

/** The paper's share model (eq. 1-8 and the root turn): the runtime's default. */
export const exactShareModel = Object.freeze({ split: exactSplit });

/** share_angles: the settled split of (yaw, pitch) as named fields. */
export function shareAngles(yaw, pitch, params, importance = "low") {
  const g = exactSplit(yaw, pitch, params.share, importanceScale(importance));
  return {
    eye_yaw_deg: g[0], eye_pitch_deg: g[1], head_yaw_deg: g[2], head_pitch_deg: g[3],
    torso_yaw_deg: g[4], torso_pitch_deg: g[5], root_yaw_deg: g[6],
  };
}
