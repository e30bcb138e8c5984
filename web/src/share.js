// The share models, exact, with the root turn beyond b4: the paper's (eq. 1-8, as
// gazeshare/model/_share.py) and the eye-range model (docs/share-model.md, as
// gazeshare/model/_eye_range.py and the runtime's planner in _transition_np.py): same
// formulas in the same operation order.
//
// Extension point: the runtime asks ``shareModel.split(yaw, pitch, share, scale, start)``
// for the seven goal angles of a shift, ``start`` being the pose it starts from; the
// parameter file's ``share.model`` picks one of the two here (``shareModelFor``), and a
// richer share model (more joints, other rules) is a different object with the same method,
// passed to the Controller as ``shareModel``.

import { IMPORTANCE_SCALE, SHARE_MODELS } from "./params.js";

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

/**
 * The eye-range model's change of each joint over a shift (docs/share-model.md): the seven
 * values [eye yaw, eye pitch, head yaw, head pitch, torso yaw, torso pitch, root yaw] for
 * the amplitudes ``yaw``/``pitch`` (degrees, relative to the current root) of a shift that
 * starts with the eye-in-head at ``eyeYaw``/``eyePitch`` and the head-on-torso at ``headYaw``.
 * Torso is the remainder, so the sum is the amplitude on each axis.
 */
export function eyeRangeSplit(yaw, pitch, eyeYaw, eyePitch, headYaw, share, scale = 1.0) {
  const [b1, b2, b3, b4] = share.yaw_breakpoints_deg;
  const [c1, c2] = share.pitch_breakpoints_deg;
  const alpha = share.alpha * scale;
  const beta = share.beta;
  // a field left out is at the paper's point, as ShareParams' defaults
  const sE = share.eye_start_gain ?? 0.0, sH = share.head_start_gain ?? 0.0;
  const gain = share.head_gain ?? 1.0, eMax = share.eye_range_deg ?? 180.0;
  const root = Math.sign(yaw) * Math.max(Math.abs(yaw) - b4, 0.0);
  const rest = yaw - root;
  const ax = Math.abs(rest), ay = Math.abs(pitch);
  const u = sE * (eyeYaw * Math.sign(rest));
  const v = sH * (headYaw * Math.sign(rest));
  const w = sE * (eyePitch * Math.sign(pitch));
  const eyeR = alpha * (1.0 - gain * ramp(ax, b1 - u, b2 - u));
  const headR = beta * (1.0 - eyeR - 0.5 * ramp(ax, b3 - v, b4 - v));
  let ex = eyeR * rest;
  const end = eyeYaw + ex;
  // what the eye cannot take beyond its motor range goes to the head (Guitton & Volle)
  const over = Math.max(end - eMax, 0.0) - Math.max(-eMax - end, 0.0);
  ex = ex - over;
  const hx = headR * rest + over;
  const eyeRY = alpha * (1.0 - gain * ramp(ay, c1 - w, c2 - w));
  const ey = eyeRY * pitch;
  const hy = beta * (1.0 - eyeRY) * pitch;
  return [ex, ey, hx, hy, rest - ex - hx, pitch - ey - hy, root];
}

function ramp(x, lo, hi) {
  return clip01((x - lo) / (hi - lo));
}

/**
 * The goals of a shift under the eye-range model: each joint's angle where the shift starts
 * plus its change for the amplitude from there (the target minus the gaze it starts from).
 * ``start``: ``{ root, channels, eye }`` as {@link ShareModel}'s split receives it.
 */
export function eyeRangeGoals(yaw, pitch, share, scale, start) {
  const { root: root0, channels: p0, eye } = start;
  const d = eyeRangeSplit(yaw + root0 - p0[0], pitch - p0[1], eye[0], eye[1], p0[2], share, scale);
  return [eye[0] + d[0], eye[1] + d[1], p0[2] + d[2], p0[3] + d[3], p0[4] + d[4], p0[5] + d[5], p0[6] + d[6] - root0];
}

/**
 * @typedef {object} ShareModel
 * @property {(yaw: number, pitch: number, share: object, scale: number,
 *   start: {root: number, channels: ArrayLike<number>, eye: ArrayLike<number>}) => number[]} split
 *   the seven goal angles of a shift toward (yaw, pitch) relative to the current root
 *   ``start.root``; ``start.channels`` are the seven channel angles the shift starts from
 *   (gaze yaw, gaze pitch, head yaw, head pitch, torso yaw, torso pitch, root yaw) and
 *   ``start.eye`` the eye-in-head yaw and pitch there
 */

/** The paper's share model (eq. 1-8 and the root turn): the start plays no part. */
export const exactShareModel = Object.freeze({ split: exactSplit });

/** The eye-range model (``share.model = "eye_range"``): the goals depend on the start. */
export const eyeRangeShareModel = Object.freeze({ split: eyeRangeGoals });

/** The share model a parameter set names in ``share.model`` (absent: the paper's). */
export function shareModelFor(share) {
  const model = share.model ?? "paper";
  if (model === "paper") return exactShareModel;
  if (model === "eye_range") return eyeRangeShareModel;
  throw new RangeError(`share model must be one of ${SHARE_MODELS.join(", ")}, got '${model}'`);
}

/**
 * share_angles: the settled split of (yaw, pitch) as named fields, by ``share.model``. Under
 * the eye-range model ``start`` (``{ eyeYaw, eyePitch, headYaw }``, degrees, default 0) is
 * where the shift starts and the angles are each joint's change over it.
 */
export function shareAngles(yaw, pitch, params, importance = "low", start = {}) {
  const share = params.share;
  const scale = importanceScale(importance);
  const { eyeYaw = 0.0, eyePitch = 0.0, headYaw = 0.0 } = start;
  const g = shareModelFor(share) === exactShareModel
    ? exactSplit(yaw, pitch, share, scale)
    : eyeRangeSplit(yaw, pitch, eyeYaw, eyePitch, headYaw, share, scale);
  return {
    eye_yaw_deg: g[0], eye_pitch_deg: g[1], head_yaw_deg: g[2], head_pitch_deg: g[3],
    torso_yaw_deg: g[4], torso_pitch_deg: g[5], root_yaw_deg: g[6],
  };
}
