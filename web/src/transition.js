// The transition model (paper sec. 3.3, fig. 7) for one character in scalar arithmetic:
// the formulas and operation order of gazeshare/model/_transition_np.py (its one-row path),
// so that a shift planned here matches the Python runtime's to rounding.
//
// A segment holds seven channels (gaze yaw/pitch, head yaw/pitch, torso yaw/pitch, root
// yaw), each a quintic in tau = clip((t - start) / duration, 0, 1); the eye is
// clip(gaze - head - torso (- root), -limit, limit).

export const MIN_JERK_PEAK_RATIO = 1.875;
export const AMPLITUDE_EPS_DEG = 1e-6;
const ACTIVE_EPS = 1e-12;
const JOINT_CHANNELS = [[0, 1], [2, 3], [4, 5], [6]];
const JOINTS = ["gaze", "head", "torso", "root"];

/** A planned shift: Float64Arrays over the 7 channels, coef[6 * channel + power]. */
export class Segment {
  constructor() {
    this.start = new Float64Array(7);
    this.duration = new Float64Array(7);
    this.p0 = new Float64Array(7);
    this.v0 = new Float64Array(7);
    this.a0 = new Float64Array(7);
    this.goal = new Float64Array(7);
    this.coef = new Float64Array(42);
    this.limit = new Float64Array(2);
    this.end = 0.0; // latest channel end: the pose is constant after it
  }
}

/** T_0, the time to direct attention after a cue (sec. 3.2, 6.2, 6.3), seconds. */
export function attentionDelay(tp, cue = "none", dbfs = null) {
  let scale;
  if (cue === "none") scale = 1.0;
  else if (cue === "motion") scale = tp.t0_motion_scale;
  else if (cue === "speech") {
    const louder = dbfs - tp.t0_speech_ref_dbfs;
    scale = 2 ** (-louder / tp.t0_speech_db_per_halving);
  } else throw new RangeError(`cue must be 'none', 'motion' or 'speech', got '${cue}'`);
  const v = tp.t0_min_s + (tp.t0_s - tp.t0_min_s) * scale;
  return Math.min(Math.max(v, tp.t0_min_s), tp.t0_max_s);
}

function freshDuration(tp, j, a) {
  if (j === 0) return (MIN_JERK_PEAK_RATIO * a) / (tp.eye_peak_velocity_deg_s * -Math.expm1(-a / tp.eye_velocity_scale_deg));
  const name = JOINTS[j];
  return tp[`${name}_duration_base_s`] + tp[`${name}_duration_per_deg_s`] * a;
}

/**
 * Plan a shift toward (yaw, pitch) at ``ts`` into ``out``, continuing from ``prev``'s
 * state at ``ts`` (or from rest when ``prev`` is null). ``split(yaw, pitch)`` gives the
 * seven share angles relative to the current root.
 */
export function retarget(out, prev, ts, ty, tpi, tp, split) {
  const p0 = [0, 0, 0, 0, 0, 0, 0], v0 = [0, 0, 0, 0, 0, 0, 0], a0 = [0, 0, 0, 0, 0, 0, 0];
  const eye = [0, 0];
  if (prev !== null) {
    const { start: st, duration: du, coef } = prev;
    for (let ch = 0; ch < 7; ch++) {
      const o = 6 * ch;
      const c0 = coef[o], c1 = coef[o + 1], c2 = coef[o + 2], c3 = coef[o + 3], c4 = coef[o + 4], c5 = coef[o + 5];
      const d = du[ch];
      const s = ts - st[ch];
      const tau = Math.min(Math.max(s / d, 0.0), 1.0);
      p0[ch] = ((((c5 * tau + c4) * tau + c3) * tau + c2) * tau + c1) * tau + c0;
      if (s >= 0.0 && s <= d) {
        v0[ch] = ((((5.0 * c5 * tau + 4.0 * c4) * tau + 3.0 * c3) * tau + 2.0 * c2) * tau + c1) / d;
        a0[ch] = (((20.0 * c5 * tau + 12.0 * c4) * tau + 6.0 * c3) * tau + 2.0 * c2) / (d * d);
      }
    }
    const body = [p0[2] + p0[4] + p0[6], p0[3] + p0[5]];
    for (let axis = 0; axis < 2; axis++) {
      const raw = p0[axis] - body[axis];
      const hi = raw - prev.limit[axis];
      const lo = -raw - prev.limit[axis];
      eye[axis] = raw - (hi >= 0.0 ? hi : 0.0) + (lo >= 0.0 ? lo : 0.0);
    }
  }
  const root0 = p0[6];
  const g = split(ty - root0, tpi);
  const goal = [ty, tpi, g[2], g[3], g[4], g[5], root0 + g[6]];

  const eps2 = AMPLITUDE_EPS_DEG ** 2;
  const rscale2 = tp.retarget_scale_deg ** 2;
  const latency = [0.0, tp.head_latency_s, tp.torso_latency_s, tp.root_latency_s];
  let upstream = ts;
  for (let j = 0; j < 4; j++) {
    const chans = JOINT_CHANNELS[j];
    let total = eps2;
    for (const c of chans) {
      const part = goal[c] - p0[c];
      total = total + part * part;
    }
    const fresh = freshDuration(tp, j, Math.sqrt(total));
    let startJ, duration;
    if (prev === null) {
      let activity = 0;
      for (const c of chans) activity = activity + (Math.abs(v0[c]) + Math.abs(a0[c]));
      startJ = activity > ACTIVE_EPS ? ts : upstream + latency[j];
      duration = fresh;
    } else {
      const c0 = chans[0];
      const oldStart = prev.start[c0];
      const oldEnd = oldStart + prev.duration[c0];
      let activity = 0, change2 = 0;
      for (const c of chans) {
        activity = activity + (Math.abs(prev.goal[c] - prev.p0[c]) + Math.abs(prev.v0[c]) + Math.abs(prev.a0[c]));
        change2 = change2 + (goal[c] - prev.goal[c]) ** 2;
      }
      const pending = ts < oldStart;
      const moving = !pending && ts < oldEnd && activity > ACTIVE_EPS;
      startJ = pending ? oldStart : moving ? ts : upstream + latency[j];
      if (moving) {
        const change = Math.sqrt(change2 + eps2);
        const extra = freshDuration(tp, j, change) * -Math.expm1(-change2 / rscale2);
        duration = (oldEnd - ts) + extra;
      } else duration = fresh;
    }
    for (const c of chans) {
      out.start[c] = startJ;
      out.duration[c] = duration;
    }
    upstream = startJ;
  }
  out.limit[0] = Math.max(Math.max(tp.eye_max_deg, Math.abs(g[0])), Math.abs(eye[0]));
  out.limit[1] = Math.max(Math.max(tp.eye_max_pitch_deg, Math.abs(g[1])), Math.abs(eye[1]));
  let end = -Infinity;
  for (let c = 0; c < 7; c++) {
    const d = out.duration[c];
    const vd = v0[c] * d;
    const ad = a0[c] * d * d;
    const delta = goal[c] - p0[c];
    const o = 6 * c;
    out.coef[o] = p0[c];
    out.coef[o + 1] = vd;
    out.coef[o + 2] = 0.5 * ad;
    out.coef[o + 3] = 10.0 * delta - 6.0 * vd - 1.5 * ad;
    out.coef[o + 4] = -15.0 * delta + 8.0 * vd + 1.5 * ad;
    out.coef[o + 5] = 6.0 * delta - 3.0 * vd - 0.5 * ad;
    out.p0[c] = p0[c];
    out.v0[c] = v0[c];
    out.a0[c] = a0[c];
    out.goal[c] = goal[c];
    end = Math.max(end, out.start[c] + d);
  }
  out.end = end;
  return out;
}

/**
 * The pose of ``seg`` at time ``t`` into ``pose`` (offset ``o``): eye yaw, eye pitch, head
 * yaw, head pitch, torso yaw, torso pitch, root yaw (degrees).
 */
export function samplePose(seg, t, pose, o = 0) {
  const { start, duration, coef } = seg;
  for (let c = 0; c < 7; c++) {
    let tau = (t - start[c]) / duration[c];
    tau = tau < 0.0 ? 0.0 : tau > 1.0 ? 1.0 : tau;
    const k = 6 * c;
    let p = coef[k + 5] * tau;
    p += coef[k + 4]; p *= tau;
    p += coef[k + 3]; p *= tau;
    p += coef[k + 2]; p *= tau;
    p += coef[k + 1]; p *= tau;
    p += coef[k];
    pose[o + c] = p;
  }
  const rawYaw = pose[o] - pose[o + 2] - pose[o + 4] - pose[o + 6];
  const rawPitch = pose[o + 1] - pose[o + 3] - pose[o + 5];
  const ly = seg.limit[0], lp = seg.limit[1];
  pose[o] = rawYaw < -ly ? -ly : rawYaw > ly ? ly : rawYaw;
  pose[o + 1] = rawPitch < -lp ? -lp : rawPitch > lp ? lp : rawPitch;
  return pose;
}
