// The real-time controller: conversation states, the S_u/S_o attention process (Table 1,
// eq. 15-17), the four reflexes (speech onset, sudden motion, mutual-gaze aversion, joint
// attention) and the pose of one or N characters at a fixed tick. A port of
// gazeshare/runtime/_controller.py: same rules, same order of random draws, so that the
// same cues, scene, parameters, rate and seed give the same trace.

import { ASR, CHARACTER_SPEECH, Cue, MOTION, SPEECH_LEVEL, USER_FACE, USER_GAZE } from "./cues.js";
import { paperParams } from "./params.js";
import { pyFixed, pyG } from "./pyfmt.js";
import { RandomStreams } from "./random.js";
import { defaultScene, dist, normaliseText } from "./scene.js";
import { exactShareModel, importanceScale } from "./share.js";
import { EyeLayer } from "./eyes.js";
import { Segment, attentionDelay, retarget, samplePose } from "./transition.js";

export const CONVERSATION_STATES = Object.freeze(["idle", "speaking_start", "speaking", "speaking_end", "listening"]);
const IDLE = 0, SPEAKING_START = 1, SPEAKING = 2, SPEAKING_END = 3, LISTENING = 4;
export const ATTENTION_STATES = Object.freeze(["other", "user"]);
export const TARGET_KINDS = Object.freeze(["user", "idle", "motion", "joint", "aversion"]);
const K_USER = 0, K_IDLE = 1, K_MOTION = 2, K_JOINT = 3, K_AVERSION = 4;
export const POSE_FIELDS = Object.freeze(["eye_yaw_deg", "eye_pitch_deg", "head_yaw_deg", "head_pitch_deg",
  "torso_yaw_deg", "torso_pitch_deg", "root_yaw_deg"]);

const PHASE_GROUPS = 8;
const DEFAULT_IDLE = [[0.35, -0.45, 1.2], [-0.45, -0.35, 1.3], [0.6, 0.1, 1.0], [-0.7, 0.05, 1.0]];
const DEG = 180 / Math.PI;

/** Yaw (left +) and pitch (up +) of a point seen from the character's eyes at rest. */
export function directionDeg(p) {
  const [x, y, z] = p;
  return [Math.atan2(x, z) * DEG, Math.atan2(y, Math.hypot(x, z)) * DEG];
}

/** Python's float modulo (the result takes the divisor's sign). */
function pyMod(a, b) {
  let m = a % b;
  if (m) {
    if (b < 0 !== m < 0) m += b;
  } else m = b < 0 ? -0 : 0;
  return m;
}
const samePoint = (a, b) => a === b || (a !== null && b !== null && a[0] === b[0] && a[1] === b[1] && a[2] === b[2]);
const wrap = (a) => pyMod(a + 180.0, 360.0) - 180.0;

// A small binary heap of (t, seq, cue): the dialogue script's scheduled cues
class EventHeap {
  constructor() {
    this.items = [];
  }
  get length() {
    return this.items.length;
  }
  less(a, b) {
    return a[0] < b[0] || (a[0] === b[0] && a[1] < b[1]);
  }
  push(item) {
    const h = this.items;
    h.push(item);
    let i = h.length - 1;
    while (i > 0) {
      const p = (i - 1) >> 1;
      if (!this.less(h[i], h[p])) break;
      [h[i], h[p]] = [h[p], h[i]];
      i = p;
    }
  }
  peek() {
    return this.items[0];
  }
  pop() {
    const h = this.items;
    const top = h[0];
    const last = h.pop();
    if (h.length) {
      h[0] = last;
      let i = 0;
      for (;;) {
        const l = 2 * i + 1, r = l + 1;
        let m = i;
        if (l < h.length && this.less(h[l], h[m])) m = l;
        if (r < h.length && this.less(h[r], h[m])) m = r;
        if (m === i) break;
        [h[i], h[m]] = [h[m], h[i]];
        i = m;
      }
    }
    return top;
  }
}

/**
 * Reactive attention for ``characters`` characters at ``rateHz``.
 *
 * Options: ``params`` (default the paper's), ``scene`` (default the weapon shop), ``seed``,
 * ``reactive`` (false: the paper's baseline without sec. 6), ``dialogue`` (answer asr cues
 * from the scene's script), ``recordEvents``, ``shareModel`` (an object with
 * ``split(yaw, pitch, share, scale)``; default the paper's exact model), ``random`` (the
 * random streams; default seeded from ``seed``), ``recordEyes`` (keep the eyes' events in
 * ``eyeLog``).
 *
 * After each {@link Controller#tick}: ``t``, ``pose`` (Float64Array N*7, POSE_FIELDS per
 * character), ``attentionState``, ``targetKind``, ``targetM`` (N*3), ``attentionYawDeg``,
 * ``attentionPitchDeg``, ``R``, ``L_s``, ``conversationState``, ``eyeAngles`` (N*4:
 * EYE_FIELDS per character), ``lidClosed`` (N), ``fixation`` (N*3).
 */
export class Controller {
  constructor({ params = null, scene = null, characters = 1, rateHz = 60.0, seed = 0, reactive = true, dialogue = true,
    recordEvents = false, recordEyes = false, shareModel = exactShareModel, random = null } = {}) {
    if (!(Number.isInteger(characters) && characters >= 1)) throw new RangeError(`characters must be a positive integer, got ${characters}`);
    if (!(rateHz > 0 && Number.isFinite(rateHz))) throw new RangeError(`rateHz must be positive, got ${rateHz}`);
    this.params = params ?? paperParams();
    this.scene = scene ?? defaultScene();
    this.settings = this.scene.controller;
    const n = (this.n = characters);
    this.rateHz = rateHz;
    this.dt = 1.0 / rateHz;
    this.reactive = reactive;
    this.useDialogue = dialogue;
    this.events = recordEvents ? [] : null;
    // two streams from one seed: the S_u/S_o decisions and the choice of idle targets
    this.random = random ?? new RandomStreams(seed);
    const share = this.params.share;
    this.split = (yaw, pitch, scale) => shareModel.split(yaw, pitch, share, scale);

    const att = this.params.attention;
    this.stateParams = CONVERSATION_STATES.map((s) => [att.states[s].R, att.states[s].L_s]);
    this.speechRule = [att.speech_onset.R, att.speech_onset.L_s];
    this.motionRule = [att.motion.R, att.motion.L_s];
    this.aversionAfterS = att.mutual_gaze_aversion_after_s;
    this.jointDwellS = att.joint_attention_dwell_s;
    const tp = (this.tp = this.params.transition);
    this.t0None = attentionDelay(tp, "none");
    this.t0Motion = attentionDelay(tp, "motion");
    this.t0Track = tp.t0_min_s;

    const pois = this.scene.points_of_interest;
    this.idle = this.scene.idle_targets.length
      ? this.scene.idle_targets.map((name) => [pois.get(name).position_m, importanceScale(pois.get(name).importance)])
      : DEFAULT_IDLE.map((p) => [p, 1.0]);
    this.idleDir = this.idle.map(([p]) => directionDeg(p));

    // -- global (one user) state
    this.k = 0;
    this.t = 0.0;
    this.conversationState = IDLE;
    this.userFaceM = this.scene.virtual_camera_m.slice();
    this.userDir = directionDeg(this.userFaceM);
    this.charSpeaking = false;
    this.charStartT = 0.0;
    this.charEndT = Infinity;
    this.endWindowUntil = -Infinity;
    this.userSpeaking = false;
    this.userOnsetT = -Infinity;
    this.userLoudT = -Infinity;
    this.onsetFired = false;
    this.sensorUtterance = false;
    this.override = null; // [kind, R, L, until]
    this.overridePoint = null;
    this.motionImportance = 1.0;
    this.req = null;
    this.gazeT = -Infinity;
    this.mutualStart = null;
    this.mutualActive = false;
    this.dwellAnchor = null;
    this.dwellStart = null;
    this.dwellPoi = null;
    this.jointPoint = null;
    this.jointImportance = 1.0;
    this.eventsHeap = new EventHeap();
    this.seq = 0;
    [this.R, this.L_s] = this.stateParams[IDLE];
    this.lastParams = null;

    // -- per-character state
    this.attentionState = new Int8Array(n).fill(1);
    this.targetKind = new Int8Array(n);
    this.targetM = new Float64Array(3 * n);
    for (let i = 0; i < n; i++) this.targetM.set(this.userFaceM, 3 * i);
    this.attentionYawDeg = new Float64Array(n).fill(this.userDir[0]);
    this.attentionPitchDeg = new Float64Array(n).fill(this.userDir[1]);
    this.importance = new Float64Array(n).fill(1.0);
    this.nextDec = new Float64Array(n);
    this.nextDecMin = 0.0;
    this.retargetRow = new Uint8Array(n);
    this.retargetAny = false;
    this.retargetT0 = new Float64Array(n).fill(this.t0None);
    this.pendT = new Float64Array(n).fill(Infinity);
    this.pendMin = Infinity;
    this.pendYaw = new Float64Array(n);
    this.pendPitch = new Float64Array(n);
    this.pendImp = new Float64Array(n).fill(1.0);
    this.pendM = new Float64Array(3 * n);
    for (let i = 0; i < n; i++) this.pendM.set(this.userFaceM, 3 * i);
    this.pendUser = new Uint8Array(n).fill(1);
    this.reflexPending = new Uint8Array(n);
    this.reflexT = -Infinity;
    this.reflexDbfs = -Infinity;
    const groups = Math.min(n, PHASE_GROUPS);
    this.phaseLeft = Float64Array.from({ length: n }, (_, i) => 1.0 - (i % groups) / groups);

    this.pose = new Float64Array(7 * n);
    this.segments = Array.from({ length: n }, () => retarget(new Segment(), null, 0.0, 0.0, 0.0, tp, this.split));
    this.spare = new Segment();
    // the tick from which a row's pose is constant (Infinity while a shift moves it; at rest
    // before the first shift)
    this.settledK = new Float64Array(n).fill(-1);
    this.movedNow = new Uint8Array(n); // whose pose was sampled on this tick
    // the eyes over the pose (docs/eyes.md): blinks, saccades, vergence, lids
    this.eyeLog = recordEyes ? [] : null;
    this.eyes = new EyeLayer(this.params.eyes, n, this.random.streams, { dt: this.dt, state: IDLE, log: this.eyeLog });
    this.eyeState = IDLE;
    // start at rest already looking at the user: plan the first shift at t = 0
    this.pendT.fill(0.0);
    this.pendMin = 0.0;
    this.pendYaw.fill(this.userDir[0]);
    this.pendPitch.fill(this.userDir[1]);
  }

  /** Per-eye yaw and pitch in the head (N*4: left yaw, left pitch, right yaw, right pitch). */
  get eyeAngles() {
    return this.eyes.angles;
  }

  /** Lid closure per character, 0 open .. 1 shut. */
  get lidClosed() {
    return this.eyes.lidClosed;
  }

  /** The point each character's eyes converge on (N*3, character frame, metres). */
  get fixation() {
    return this.eyes.fixation;
  }

  /** The motion location while the motion rule holds, else null. */
  get motionPointM() {
    return this.overridePoint;
  }

  /** The joint-attention region's centre while the user's gaze dwells there, else null. */
  get jointPointM() {
    return this.jointPoint;
  }

  /** Whether scripted replies are still scheduled. */
  get hasScheduled() {
    return this.eventsHeap.length > 0;
  }

  // -- cues -----------------------------------------------------------------------------
  pushEvent(cue) {
    this.eventsHeap.push([cue.t, this.seq, cue]);
    this.seq += 1;
  }

  event(t, label, text = "") {
    if (this.events) this.events.push([t, label, text]);
  }

  /** Update the user/conversation state from one cue (called by tick). */
  applyCue(cue) {
    const code = cue.code;
    const s = this.settings;
    if (code === SPEECH_LEVEL) {
      if (!this.reactive) return;
      const marker = cue.text;
      if (marker === "onset") this.sensorUtterance = true;
      else if (marker === "offset") this.sensorUtterance = false;
      if (cue.value >= s.speech_threshold_dbfs || this.sensorUtterance) {
        if (!this.userSpeaking) {
          this.userSpeaking = true;
          this.userOnsetT = cue.t;
          this.onsetFired = false;
          this.event(cue.t, "user_speech_start");
        } else if (marker === "onset" && !this.onsetFired) {
          this.userOnsetT = cue.t;
        }
        this.userLoudT = cue.t;
        if (this.onsetFired && cue.value > this.reflexDbfs) this.louderOnset(cue.value);
        if (!this.onsetFired && (marker === "onset"
            || (cue.value >= s.speech_onset_threshold_dbfs && cue.t - this.userOnsetT <= s.speech_onset_window_s))) {
          this.onsetFired = true;
          this.reflexDbfs = cue.value;
          this.req = ["speech", cue.value];
          this.event(cue.t, "speech_onset", `${pyFixed(cue.value, 0)} dBFS` + (marker === "onset" ? " (sensor onset)" : ""));
        }
      }
    } else if (code === USER_GAZE) {
      if (this.reactive) this.gaze(cue);
    } else if (code === USER_FACE) {
      this.userFace(cue.point);
    } else if (code === MOTION) {
      if (this.reactive && cue.value >= s.motion_threshold) {
        this.req = ["motion", cue.point, cue.value];
        this.event(cue.t, "motion", pyG(cue.value, 2));
      }
    } else if (code === CHARACTER_SPEECH) {
      if (cue.text === "start") {
        this.charSpeaking = true;
        this.charStartT = cue.t;
        this.charEndT = cue.value === cue.value ? cue.t + cue.value : Infinity;
        this.endWindowUntil = -Infinity;
        this.event(cue.t, "character_speech_start");
      } else if (this.charSpeaking) {
        this.charSpeaking = false;
        if (this.charEndT === Infinity) this.endWindowUntil = cue.t + s.speaking_end_s;
        this.charEndT = Infinity;
        this.event(cue.t, "character_speech_end");
      }
    } else if (code === ASR) {
      this.event(cue.t, "asr", cue.text);
      if (this.useDialogue) this.reply(cue);
    }
  }

  louderOnset(dbfs) {
    // a louder block of the utterance whose onset fired the reflex: a shorter T_0 for the
    // reflex's shift while it has not started (sec. 6.3)
    this.reflexDbfs = dbfs;
    const req = this.req;
    if (req !== null && req[0] === "speech") {
      this.req = ["speech", Math.max(req[1], dbfs)];
      return;
    }
    if (!this.reflexPending.some((x) => x)) return;
    const t0 = attentionDelay(this.tp, "speech", dbfs);
    const start = Math.max(this.t, this.reflexT + t0);
    for (let i = 0; i < this.n; i++) {
      if (!(this.reflexPending[i] && this.pendT[i] > start)) continue;
      if (this.retargetAny && this.retargetRow[i]) this.retargetT0[i] = start - this.t;
      if (!this.retargetRow[i]) this.pendT[i] = start;
    }
    this.pendMin = Math.min(...this.pendT);
  }

  reply(cue) {
    const script = this.scene.dialogue;
    const text = ` ${normaliseText(cue.text)} `;
    for (const rule of script.rules) {
      if (rule.match.some((m) => text.includes(` ${m} `))) {
        let start = cue.t + script.reply_delay_s;
        if (this.charSpeaking && this.charEndT < Infinity) start = Math.max(start, this.charEndT);
        this.pushEvent(new Cue(start, CHARACTER_SPEECH, null, rule.duration_s, "start"));
        this.pushEvent(new Cue(start + rule.duration_s, CHARACTER_SPEECH, null, NaN, "end"));
        this.event(start, "reply", rule.reply);
        return;
      }
    }
  }

  userFace(p) {
    const old = this.userDir;
    this.userFaceM = p;
    const now = (this.userDir = directionDeg(p));
    const moved = Math.abs(wrap(now[0] - old[0])) + Math.abs(now[1] - old[1]);
    if (moved > this.settings.retarget_threshold_deg) {
      const rows = [];
      for (let i = 0; i < this.n; i++) if (this.attentionState[i] === 1 && this.targetKind[i] === K_USER) rows.push(i);
      if (rows.length) this.setTarget(rows, K_USER, p, 1.0, this.t0Track);
    } else {
      // the eyes follow (the distance, a small step); the head stays
      for (let i = 0; i < this.n; i++) if (this.pendUser[i] && this.pendT[i] < Infinity) this.pendM.set(p, 3 * i);
      this.eyes.userMoved(this.t, p.slice());
    }
  }

  gaze(cue) {
    const s = this.settings;
    let p = cue.point;
    this.gazeT = cue.t;
    if (dist(p, [0, 0, 0]) <= this.scene.face_radius_m) {
      if (this.mutualStart === null) this.mutualStart = cue.t;
      this.dwellAnchor = this.dwellStart = null;
      return;
    }
    this.mutualStart = null;
    const poi = this.scene.poiAt(p);
    if (poi !== null) p = poi.position_m;
    if (this.dwellAnchor === null || dist(p, this.dwellAnchor) > s.gaze_dwell_radius_m) {
      this.dwellAnchor = p;
      this.dwellStart = cue.t;
      this.dwellPoi = poi;
    }
  }

  // -- the tick -------------------------------------------------------------------------
  /** Advance one tick: apply ``cues`` (those due by this tick), decide, plan and pose. */
  tick(cues = []) {
    const t = (this.t = this.k * this.dt);
    for (const cue of cues) this.applyCue(cue);
    const heap = this.eventsHeap;
    while (heap.length && heap.peek()[0] <= t) this.applyCue(heap.pop()[2]);

    this.updateConversation(t);
    if (this.override !== null && t >= this.override[3]) {
      this.override = null;
      this.overridePoint = null;
    }
    if (this.gazeT > -Infinity) this.updateGazeRules(t);

    if (this.override !== null) [this.R, this.L_s] = [this.override[1], this.override[2]];
    else [this.R, this.L_s] = this.stateParams[this.conversationState];
    const lp = this.lastParams;
    if (lp === null || lp[0] !== this.R || lp[1] !== this.L_s) {
      this.lastParams = [this.R, this.L_s];
      if (this.req === null) this.decide(this.allRows(), t, true);
    }
    if (this.req !== null) this.reflex(t);
    if (t >= this.nextDecMin) {
      const due = [];
      for (let i = 0; i < this.n; i++) if (this.nextDec[i] <= t) due.push(i);
      this.decide(due, t, false);
    }
    if (this.retargetAny) this.plan(t);
    if (this.conversationState !== this.eyeState) {
      // the eyes' blink rate and face-scan mode
      this.eyeState = this.conversationState;
      this.eyes.setState(this.conversationState, t);
    }
    if (t >= this.pendMin) this.startShifts(t);
    const k = this.k;
    let moved = false;
    for (let i = 0; i < this.n; i++) {
      if (k > this.settledK[i]) {
        this.movedNow[i] = 0;
        continue;
      }
      const seg = this.segments[i];
      samplePose(seg, t, this.pose, 7 * i);
      this.movedNow[i] = 1;
      moved = true;
      if (t >= seg.end) this.settledK[i] = k; // constant from here until the next shift
    }
    this.tickEyes(t, moved);
    this.k += 1;
    return this;
  }

  tickEyes(t, moved) {
    // the eyes of the characters whose pose moved or whose eye events are due
    const eyes = this.eyes;
    if (!moved && t < eyes.wakeMin) return;
    // with several characters the Python runtime counts every row as moving on tick 0 when
    // any row is (the rows at rest read sample 0 of their pose buffer): the same eyes here
    const all = this.n > 1 && this.k === 0;
    eyes.update(t, this.pose, all ? () => true : (i) => this.movedNow[i] === 1);
  }

  allRows() {
    return (this._all ??= Array.from({ length: this.n }, (_, i) => i));
  }

  updateConversation(t) {
    const s = this.settings;
    if (this.userSpeaking && t - this.userLoudT >= s.speech_offset_hold_s) {
      this.userSpeaking = false;
      this.event(t, "user_speech_end");
    }
    let state;
    if (this.charSpeaking) {
      if (t - this.charStartT < s.speaking_start_s) state = SPEAKING_START;
      else if (this.charEndT - t <= s.speaking_end_s) state = SPEAKING_END;
      else state = SPEAKING;
    } else if (t < this.endWindowUntil && !this.userSpeaking) state = SPEAKING_END;
    else if (this.userSpeaking) state = LISTENING;
    else state = IDLE;
    this.conversationState = state;
  }

  updateGazeRules(t) {
    const s = this.settings;
    if (t - this.gazeT > s.cue_timeout_s) this.mutualStart = this.dwellAnchor = this.dwellStart = null;
    const g = this.gazeT;
    const mutual = this.mutualStart !== null && g - this.mutualStart > this.aversionAfterS;
    if (mutual && !this.mutualActive) {
      this.event(t, "mutual_gaze");
      this.mutualActive = true;
      const rows = [];
      for (let i = 0; i < this.n; i++) if (this.attentionState[i] === 1) rows.push(i);
      if (rows.length && !(this.override !== null && this.override[0] === "speech")) this.decide(rows, t, true);
    }
    this.mutualActive = mutual;
    let joint = null;
    if (this.dwellStart !== null && g - this.dwellStart > this.jointDwellS) {
      joint = this.dwellAnchor;
      const dwell = g - this.dwellStart;
      const level = dwell > s.importance_high_dwell_s ? "high" : "medium";
      const poi = this.dwellPoi;
      const imp = Math.min(importanceScale(level), poi ? importanceScale(poi.importance) : 1.0);
      const moved = !samePoint(joint, this.jointPoint);
      if (moved || imp !== this.jointImportance) {
        if (moved) this.event(t, "joint_attention", poi ? poi.name : "");
        this.jointPoint = joint;
        this.jointImportance = imp;
        if (this.override === null || this.override[0] !== "motion") {
          const rows = [];
          for (let i = 0; i < this.n; i++) {
            const kind = this.targetKind[i];
            if (this.attentionState[i] === 0 && (kind === K_IDLE || kind === K_JOINT || kind === K_AVERSION)) rows.push(i);
          }
          if (rows.length) this.setTarget(rows, K_JOINT, joint, imp, this.t0None);
        }
      }
    }
    this.jointPoint = joint;
    if (joint === null) this.jointImportance = 1.0;
  }

  period(R, L) {
    // eq. 17: t = (1 - R) L; at R = 1 the period would vanish: decide every L instead
    return R >= 1.0 ? L : (1.0 - R) * L;
  }

  reflex(t) {
    const req = this.req;
    this.req = null;
    const all = this.allRows();
    if (req[0] === "speech") {
      const [R, L] = this.speechRule;
      const hold = this.settings.speech_onset_hold_s;
      this.override = ["speech", R, L, t + (hold === null ? L : hold)];
      this.R = R;
      this.L_s = L;
      const t0 = attentionDelay(this.tp, "speech", req[1]);
      this.attentionState.fill(1);
      this.setTarget(all, K_USER, this.userFaceM, 1.0, t0);
      this.reflexPending.fill(1);
      this.reflexT = t;
      this.reflexDbfs = req[1];
    } else {
      const [R, L] = this.motionRule;
      const hold = this.settings.motion_hold_s;
      this.override = ["motion", R, L, t + (hold === null ? L : hold)];
      this.R = R;
      this.L_s = L;
      const [, p, amount] = req;
      this.overridePoint = p;
      const level = amount >= this.settings.motion_threshold * this.settings.motion_high_factor ? "high" : "medium";
      this.motionImportance = importanceScale(level);
      this.attentionState.fill(0);
      this.setTarget(all, K_MOTION, p, this.motionImportance, this.t0Motion);
    }
    this.lastParams = [this.R, this.L_s];
    const period = this.period(this.R, this.L_s);
    let min = Infinity;
    for (let i = 0; i < this.n; i++) {
      this.nextDec[i] = t + period * this.phaseLeft[i];
      if (this.nextDec[i] < min) min = this.nextDec[i];
    }
    this.nextDecMin = min;
  }

  decide(rows, t, fresh) {
    // draw the next attention state for ``rows`` (eq. 15-16: S_u with probability R)
    if (!rows.length) return;
    const R = this.R, L = this.L_s;
    const period = this.period(R, L);
    for (const i of rows) {
      if (fresh) this.nextDec[i] = t + period * this.phaseLeft[i];
      else {
        // keep the schedule on its own grid; several elapsed periods are one draw
        const nd = this.nextDec[i];
        const late = Math.floor((t - nd) / period) + 1.0;
        this.nextDec[i] = nd + Math.max(late, 1.0) * period;
      }
    }
    let min = Infinity;
    for (let i = 0; i < this.n; i++) if (this.nextDec[i] < min) min = this.nextDec[i];
    this.nextDecMin = min;
    const u = this.random.decisions(rows.length);
    const aversion = this.mutualActive && !(this.override !== null && this.override[0] === "speech");
    const pStay = Math.min(R, 1.0 - this.settings.mutual_gaze_aversion_probability);
    const toUser = [], toOther = [];
    rows.forEach((i, j) => {
      const old = this.attentionState[i];
      const pUser = aversion && old === 1 ? pStay : R;
      const now = u[j] < pUser ? 1 : 0;
      this.attentionState[i] = now;
      if (now !== old) (now === 1 ? toUser : toOther).push(i);
    });
    if (toUser.length) this.setTarget(toUser, K_USER, this.userFaceM, 1.0, this.t0None);
    if (toOther.length) this.chooseOther(toOther);
  }

  chooseOther(rows) {
    // C_o: the motion location, the joint-attention region, or an idle target
    if (this.overridePoint !== null) this.setTarget(rows, K_MOTION, this.overridePoint, this.motionImportance, this.t0None);
    else if (this.jointPoint !== null) this.setTarget(rows, K_JOINT, this.jointPoint, this.jointImportance, this.t0None);
    else {
      const picks = this.random.targets(this.idle.length, rows.length);
      const kind = this.mutualActive ? K_AVERSION : K_IDLE;
      rows.forEach((i, j) => {
        const [p, imp] = this.idle[picks[j]];
        this.setRow(i, kind, p, imp, this.idleDir[picks[j]], this.t0None);
      });
    }
  }

  setTarget(rows, kind, point, imp, t0) {
    const dir = directionDeg(point);
    for (const i of rows) this.setRow(i, kind, point, imp, dir, t0);
  }

  setRow(i, kind, point, imp, dir, t0) {
    this.reflexPending[i] = 0;
    this.targetKind[i] = kind;
    this.targetM[3 * i] = point[0];
    this.targetM[3 * i + 1] = point[1];
    this.targetM[3 * i + 2] = point[2];
    this.importance[i] = imp;
    this.attentionYawDeg[i] = dir[0];
    this.attentionPitchDeg[i] = dir[1];
    this.retargetT0[i] = t0;
    this.retargetRow[i] = 1;
    this.retargetAny = true;
  }

  plan(t) {
    // schedule the shift of every retargeted character at t + T_0 (the eye onset)
    this.retargetAny = false;
    let min = Infinity;
    for (let i = 0; i < this.n; i++) {
      if (this.retargetRow[i]) {
        this.pendT[i] = t + this.retargetT0[i];
        this.pendYaw[i] = this.attentionYawDeg[i];
        this.pendPitch[i] = this.attentionPitchDeg[i];
        this.pendImp[i] = this.importance[i];
        this.pendM.set(this.targetM.subarray(3 * i, 3 * i + 3), 3 * i);
        this.pendUser[i] = this.targetKind[i] === K_USER ? 1 : 0;
        this.retargetRow[i] = 0;
      }
      if (this.pendT[i] < min) min = this.pendT[i];
    }
    this.pendMin = min;
  }

  shiftToEyes(i, t, yaw) {
    // the target point and the gaze amplitude from the current pose (gaze-evoked blinks)
    const p = this.pose, o = 7 * i;
    const gazeYaw = p[o] + p[o + 2] + p[o + 4] + p[o + 6];
    const gazePitch = p[o + 1] + p[o + 3] + p[o + 5];
    const amp = Math.hypot(wrap(yaw - gazeYaw), this.pendPitch[i] - gazePitch);
    this.eyes.shiftStarted(i, t, Array.from(this.pendM.subarray(3 * i, 3 * i + 3)), this.pendUser[i] === 1, amp);
  }

  startShifts(t) {
    let min = Infinity;
    for (let i = 0; i < this.n; i++) {
      if (this.pendT[i] <= t) {
        const root0 = this.pose[7 * i + 6];
        // the target relative to the current root stays within (-180, 180]
        const yaw = root0 + wrap(this.pendYaw[i] - root0);
        const scale = this.pendImp[i];
        const next = retarget(this.spare, this.segments[i], this.pendT[i], yaw, this.pendPitch[i], this.tp,
          (y, p) => this.split(y, p, scale));
        this.spare = this.segments[i];
        this.segments[i] = next;
        this.shiftToEyes(i, t, yaw);
        this.settledK[i] = Infinity;
        this.pendT[i] = Infinity;
        this.reflexPending[i] = 0;
      }
      if (this.pendT[i] < min) min = this.pendT[i];
    }
    this.pendMin = min;
  }
}
