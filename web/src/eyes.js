// Living eyes on top of the share and transition models (docs/eyes.md): blinks, saccades
// while the gaze is held (the user's eyes and mouth in mutual gaze, microsaccades in every
// fixation), two eyes that converge on the 3D point they look at, and lids that follow the
// eyes down. A port of gazeshare/runtime/_eyes.py (its one-character float path, applied to
// each character): same formulas, same order of draws.

export const EYE_FIELDS = Object.freeze(["eye_left_yaw_deg", "eye_left_pitch_deg", "eye_right_yaw_deg", "eye_right_pitch_deg"]);
export const BLINK_CAUSES = Object.freeze(["spontaneous", "gaze_evoked"]);
export const FACE_FEATURES = Object.freeze(["eyes_midpoint", "right_eye", "left_eye", "mouth"]);
const TALKING = new Set([1, 2, 3]); // speaking_start, speaking, speaking_end
const STATE_NAMES = ["idle", "speaking_start", "speaking", "speaking_end", "listening"];
const DEG = 180.0 / Math.PI;
const RAD = Math.PI / 180.0;

export function directionDeg(p) {
  const [x, y, z] = p;
  return [Math.atan2(x, z) * DEG, Math.atan2(y, Math.hypot(x, z)) * DEG];
}

/** Python's (a + 180) % 360 - 180 (the modulo takes the divisor's sign). */
export function wrapDeg(a) {
  let m = (a + 180.0) % 360.0;
  if (m) {
    if (m < 0) m += 360.0;
  } else m = 0;
  return m - 180.0;
}

/** 3 s^2 - 2 s^3 on [0, 1], clamped: the lid and saccade profile. */
export function smoothstep(s) {
  if (s <= 0.0) return 0.0;
  if (s >= 1.0) return 1.0;
  return s * s * (3.0 - 2.0 * s);
}

export function gazeBlinkProbability(amplitudeDeg, eyes) {
  return eyes.gaze_blink_max / (1.0 + Math.exp(-(amplitudeDeg - eyes.gaze_blink_half_deg) / eyes.gaze_blink_width_deg));
}

/** Lid closure (0 open .. 1 shut) ``tau`` seconds into a blink. */
export function blinkClosure(tau, closeS, closedS, openS) {
  if (tau < closeS) return smoothstep(tau / closeS);
  tau -= closeS;
  if (tau < closedS) return 1.0;
  tau -= closedS;
  if (tau < openS) return 1.0 - smoothstep(tau / openS);
  return 0.0;
}

/** The user's right eye, left eye and mouth around their face point (between the eyes). */
export function faceFeaturesM(user, ipd, mouthBelow) {
  const [x, y, z] = user;
  const d = Math.hypot(x, z);
  const [lx, lz] = d > 0.0 ? [z / d, -x / d] : [1.0, 0.0];
  const h = 0.5 * ipd;
  return [[x + h * lx, y, z + h * lz], [x - h * lx, y, z - h * lz], [x, y - mouthBelow, z]];
}

const lerp2 = (a, b, w) => [a[0] + (b[0] - a[0]) * w, a[1] + (b[1] - a[1]) * w];
const lerp3 = (a, b, w) => [a[0] + (b[0] - a[0]) * w, a[1] + (b[1] - a[1]) * w, a[2] + (b[2] - a[2]) * w];

class Eye {
  constructor() {
    this.faceOn = false;
    this.face = null;
    this.feature = 0;
    this.faceNext = this.microNext = this.blinkNext = this.nextEvent = Infinity;
    this.blinkEnd = this.busy = -Infinity;
    this.tdir = [0.0, 0.0];
    this.f0 = this.f1 = [0.0, 0.0, 1.0];
    this.m0 = this.m1 = [0.0, 0.0];
    this.fT0 = this.mT0 = this.bT0 = -Infinity;
    this.fD = this.mD = 1.0;
  }
}

/**
 * The eyes of ``n`` characters (``params.eyes``) at tick ``dt``, drawing from the ``blinks``,
 * ``face_saccades`` and ``microsaccades`` streams. After {@link EyeLayer#update}:
 * ``angles`` (Float64Array n*4, EYE_FIELDS), ``lidClosed`` (n), ``fixation`` (n*3),
 * ``blinks`` (n*2, counts by BLINK_CAUSES).
 */
export class EyeLayer {
  constructor(eyes, n, streams, { dt, state = 0, log = null }) {
    this.p = eyes;
    this.n = n;
    this.dt = dt;
    this.blinkRng = streams.blinks;
    this.faceRng = streams.face_saccades;
    this.microRng = streams.microsaccades;
    this.log = log;
    this.rates = STATE_NAMES.map((s) => eyes.blink_rate_per_min[s]);
    this.state = state;
    this.halfIpd = 0.5 * eyes.interpupillary_distance_m;
    this.blinkLen = eyes.blink_close_s + eyes.blink_closed_s + eyes.blink_open_s;
    this.eyes = Array.from({ length: n }, () => new Eye());
    this.angles = new Float64Array(4 * n);
    this.lidClosed = new Float64Array(n);
    this.fixation = new Float64Array(3 * n);
    for (let i = 0; i < n; i++) this.fixation[3 * i + 2] = 1.0;
    this.blinks = new Int32Array(2 * n);
    this.wakeMin = 0.0;
    // first draws, character by character: the first spontaneous interval, then the first
    // microsaccade interval
    for (const e of this.eyes) e.blinkNext = this.blinkInterval(0.0);
    for (const e of this.eyes) e.microNext = this.microInterval(0.0);
    this.eyes.forEach((e) => this.schedule(e));
    this.wakeMin = Math.min(...this.eyes.map((e) => e.nextEvent));
  }

  blinkInterval(t) {
    const rate = this.rates[this.state];
    if (rate <= 0.0) return Infinity;
    return t + this.blinkRng.lognormal(60.0 / rate, this.p.blink_interval_cv);
  }

  microInterval(t) {
    const rate = this.p.microsaccade_rate_hz;
    if (rate <= 0.0) return Infinity;
    return t + this.microRng.lognormal(1.0 / rate, this.p.microsaccade_interval_cv);
  }

  faceInterval(t) {
    const scan = TALKING.has(this.state) ? this.p.face_talking : this.p.face_listening;
    return t + this.faceRng.lognormal(scan.interval_mean_s, this.p.face_interval_cv);
  }

  schedule(e) {
    e.nextEvent = Math.min(e.blinkNext, e.microNext, e.faceNext);
    if (e.nextEvent < this.wakeMin) this.wakeMin = e.nextEvent;
  }

  setBusy(e, until) {
    if (until > e.busy) e.busy = until;
    if (until <= this.wakeMin) this.wakeMin = until;
  }

  /** A new conversation state: pending spontaneous blinks run at its rate. */
  setState(state, t) {
    const old = this.rates[this.state], now = this.rates[state];
    this.state = state;
    if (old === now) return;
    for (const e of this.eyes) {
      if (now <= 0.0) e.blinkNext = Infinity;
      else if (old <= 0.0) e.blinkNext = this.blinkInterval(t);
      else if (e.blinkNext > t) e.blinkNext = t + (e.blinkNext - t) * (old / now);
      this.schedule(e);
    }
  }

  /** Character ``i`` starts a gaze shift to ``point`` (the user's face when ``toUser``). */
  shiftStarted(i, t, point, toUser, amplitudeDeg) {
    const e = this.eyes[i];
    e.tdir = directionDeg(point);
    e.f0 = e.f1 = point;
    e.fT0 = -Infinity;
    e.fD = 1.0;
    e.m0 = e.m1 = [0.0, 0.0];
    e.mT0 = -Infinity;
    e.mD = 1.0;
    if (this.log) this.log.push([t, i, "shift", amplitudeDeg]);
    const u = this.blinkRng.uniform();
    if (u < gazeBlinkProbability(amplitudeDeg, this.p) && t >= e.blinkEnd) this.blink(i, e, t, 1);
    e.faceOn = !!toUser;
    if (e.faceOn) {
      e.face = [point, ...faceFeaturesM(point, this.p.interpupillary_distance_m, this.p.mouth_below_eyes_m)];
      e.feature = 0;
      e.faceNext = this.faceInterval(t);
    } else e.faceNext = Infinity;
    this.schedule(e);
    this.setBusy(e, t);
  }

  /**
   * The user's face point moved without a new shift (by less than the retarget threshold):
   * the eyes of those in mutual gaze follow it (vergence, the face features) while the
   * shift's direction, and so the head, stays.
   */
  userMoved(t, point) {
    let face = null;
    this.eyes.forEach((e) => {
      if (!e.faceOn) return;
      face ??= [point, ...faceFeaturesM(point, this.p.interpupillary_distance_m, this.p.mouth_below_eyes_m)];
      e.face = face;
      const f = face[e.feature];
      e.f0 = e.f1 = f;
      e.fT0 = -Infinity;
      e.fD = 1.0;
      this.setBusy(e, t);
    });
  }

  blink(i, e, t, cause) {
    e.bT0 = t;
    e.blinkEnd = t + this.blinkLen;
    this.setBusy(e, e.blinkEnd);
    this.blinks[2 * i + cause] += 1;
    if (this.log) this.log.push([t, i, "blink", cause]);
  }

  events(i, e, t) {
    // due events in this order: spontaneous blink, microsaccade, face saccade
    if (t >= e.blinkNext) {
      if (t < e.blinkEnd) {
        // due during a blink: merged with it (the lids are closing), counted
        this.blinks[2 * i] += 1;
        if (this.log) this.log.push([t, i, "blink_merged", 0]);
      } else this.blink(i, e, t, 0);
      e.blinkNext = this.blinkInterval(t);
    }
    if (t >= e.microNext) this.microsaccade(i, e, t);
    if (t >= e.faceNext) this.faceSaccade(i, e, t);
    this.schedule(e);
  }

  /**
   * Advance to tick time ``t`` with ``pose`` (Float64Array n*7): due events first, in
   * ascending character order, then the angles and lids of every character whose pose
   * moved (``moving(i)``) or whose blink or saccade is in flight.
   */
  update(t, pose, moving) {
    for (let i = 0; i < this.n; i++) {
      const e = this.eyes[i];
      if (t >= e.nextEvent) this.events(i, e, t);
    }
    let busyAny = false, next = Infinity;
    for (let i = 0; i < this.n; i++) {
      const e = this.eyes[i];
      if (moving(i) || e.busy > t - this.dt) this.poseOne(i, e, t, pose);
      if (e.busy > t) busyAny = true;
      if (e.nextEvent < next) next = e.nextEvent;
    }
    this.wakeMin = busyAny ? t : next;
  }

  microsaccade(i, e, t) {
    const p = this.p, rng = this.microRng;
    const amp = Math.min(rng.lognormal(p.microsaccade_mean_deg, p.microsaccade_cv), p.microsaccade_max_deg);
    const u = rng.uniform();
    const w = smoothstep((t - e.mT0) / e.mD);
    const [oy, op] = w >= 1.0 ? e.m1 : lerp2(e.m0, e.m1, w);
    // back toward the fixation point, within +-90 deg
    const theta = oy !== 0.0 || op !== 0.0 ? Math.atan2(-op, -oy) + (u - 0.5) * Math.PI : (u - 0.5) * 2.0 * Math.PI;
    const d = p.saccade_base_s + p.saccade_per_deg_s * amp;
    e.m0 = [oy, op];
    e.m1 = [oy + amp * Math.cos(theta), op + amp * Math.sin(theta)];
    e.mT0 = t;
    e.mD = d;
    this.setBusy(e, t + d);
    e.microNext = this.microInterval(t);
    if (this.log) this.log.push([t, i, "microsaccade", amp]);
  }

  faceSaccade(i, e, t) {
    const p = this.p, rng = this.faceRng;
    const scan = TALKING.has(this.state) ? p.face_talking : p.face_listening;
    const u1 = rng.uniform();
    const u2 = rng.uniform();
    const feature = u1 < scan.mouth_probability ? 3 : u2 < 0.5 ? 1 : 2;
    e.faceNext = this.faceInterval(t);
    if (this.log) this.log.push([t, i, "face_saccade", feature]);
    if (feature === e.feature) return; // already there: the fixation goes on
    const w = smoothstep((t - e.fT0) / e.fD);
    const now = w >= 1.0 ? e.f1 : lerp3(e.f0, e.f1, w);
    const target = e.face[feature];
    const [y0, p0] = directionDeg(now);
    const [y1, p1] = directionDeg(target);
    const d = p.saccade_base_s + p.saccade_per_deg_s * Math.hypot(y1 - y0, p1 - p0);
    e.feature = feature;
    e.f0 = now;
    e.f1 = target;
    e.fT0 = t;
    e.fD = d;
    this.setBusy(e, t + d);
  }

  poseOne(i, e, t, pose) {
    const o = 7 * i;
    let eyeYaw = pose[o], eyePitch = pose[o + 1];
    const psiDeg = pose[o + 2] + pose[o + 4] + pose[o + 6]; // the head's yaw in the character frame
    let w = smoothstep((t - e.fT0) / e.fD);
    const f = w >= 1.0 ? e.f1 : lerp3(e.f0, e.f1, w);
    const [cyl, cpl, cyr, cpr] = this.vergence(e.tdir, f, psiDeg * RAD);
    this.fixation[3 * i] = f[0];
    this.fixation[3 * i + 1] = f[1];
    this.fixation[3 * i + 2] = f[2];
    w = smoothstep((t - e.mT0) / e.mD);
    const [my, mp] = w >= 1.0 ? e.m1 : lerp2(e.m0, e.m1, w);
    eyeYaw += my;
    eyePitch += mp;
    const leftPitch = eyePitch + cpl, rightPitch = eyePitch + cpr;
    this.angles[4 * i] = eyeYaw + cyl;
    this.angles[4 * i + 1] = leftPitch;
    this.angles[4 * i + 2] = eyeYaw + cyr;
    this.angles[4 * i + 3] = rightPitch;
    const p = this.p;
    const b = blinkClosure(t - e.bT0, p.blink_close_s, p.blink_closed_s, p.blink_open_s);
    let down = -(0.5 * (leftPitch + rightPitch)) * p.lid_per_deg_down;
    down = down <= 0.0 ? 0.0 : down >= 1.0 ? 1.0 : down;
    this.lidClosed[i] = b + (1.0 - b) * down;
  }

  vergence(tdir, f, psi) {
    // each eye's direction to f less the shift target's direction from the eyes' midpoint;
    // the left eye sits at +half the IPD along the head's left axis (cos psi, 0, -sin psi)
    const [fx, fy, fz] = f;
    const hc = this.halfIpd * Math.cos(psi);
    const hs = this.halfIpd * Math.sin(psi);
    const [ty, tp] = tdir;
    let dx = fx - hc, dz = fz + hs;
    const cyl = wrapDeg(Math.atan2(dx, dz) * DEG - ty);
    const cpl = Math.atan2(fy, Math.hypot(dx, dz)) * DEG - tp;
    dx = fx + hc;
    dz = fz - hs;
    const cyr = wrapDeg(Math.atan2(dx, dz) * DEG - ty);
    const cpr = Math.atan2(fy, Math.hypot(dx, dz)) * DEG - tp;
    return [cyl, cpl, cyr, cpr];
  }
}
