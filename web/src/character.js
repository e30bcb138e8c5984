// The live API: a character driven by calls from the app (voice activity, recogniser, motion
// and gaze sensors) and advanced by the render loop's frame time.
//
//   const ch = new Character({ params, scene, seed });
//   vad.onStart = () => ch.speechStart();      // the reflex: eyes and head to the user
//   recogniser.onResult = (text) => ch.recognized(text);
//   renderer.setAnimationLoop(() => applyPose(vrm, ch.update(clock.getDelta())));

import { Controller, ATTENTION_STATES, CONVERSATION_STATES, TARGET_KINDS } from "./controller.js";
import { CueParser } from "./cues.js";
import { EYE_FIELDS } from "./eyes.js";
import { InputError } from "./strict.js";

const FIELDS = ["eye_yaw_deg", "eye_pitch_deg", "head_yaw_deg", "head_pitch_deg", "torso_yaw_deg", "torso_pitch_deg", "root_yaw_deg"];

/**
 * One controller (1..N characters) on the app's clock. Cues are stamped with the time of
 * the call and applied by the next tick; ``update(dt)`` runs the ticks the frame time
 * covers (fixed rate, ``rateHz``) and returns the pose of ``character`` (default 0).
 */
export class Character {
  /**
   * @param {object} [options] the {@link Controller}'s options (params, scene, seed,
   *   rateHz, characters, reactive, dialogue, shareModel) and ``warn(message)``
   */
  constructor(options = {}) {
    this.controller = new Controller(options);
    this.scene = this.controller.scene;
    this.time = 0.0;
    this.parser = new CueParser(this.scene, { warn: options.warn ?? null, source: "live" });
    this.queue = [];
    this.speaking = false;
    this.levelDbfs = -25.0;
    this.pose = this.poseOf(0);
  }

  push(obj) {
    const cue = this.parser.parse({ t: this.time, ...obj }, " (live)");
    if (cue === null) {
      const [where, kind, what] = this.parser.firstBad;
      throw new InputError(`bad cue${where} (${kind}): ${what}`);
    }
    this.queue.push(cue);
  }

  /**
   * The user started speaking (a voice-activity onset): the speech-onset reflex.
   * @param {number} [dbfs] the speech level, dB full scale (louder: a quicker reflex)
   */
  speechStart(dbfs = -25.0) {
    this.speaking = true;
    this.levelDbfs = dbfs;
    this.push({ type: "speech_level", dbfs, event: "onset" });
  }

  /** The current speech level while the user speaks (louder: a quicker reflex). */
  speechLevel(dbfs) {
    this.levelDbfs = dbfs;
    this.push({ type: "speech_level", dbfs });
  }

  /** The user stopped speaking. */
  speechEnd(dbfs = -60.0) {
    this.speaking = false;
    this.push({ type: "speech_level", dbfs, event: "offset" });
  }

  /** What the recogniser heard (the scene's dialogue script may answer it). */
  recognized(text) {
    this.push({ type: "asr", text: String(text) });
  }

  /** Sudden motion at ``point`` ([x, y, z] m, character frame), ``amount`` >= 0. */
  motion(point, amount = 0.2) {
    this.push({ type: "motion", scene_m: [...point], amount });
  }

  /**
   * Where the user looks: a point [x, y, z] (character frame, m) or ``{screen_px: [x, y]}``
   * (window pixels; resolved through the scene's screen).
   */
  userGaze(direction) {
    this.push(Array.isArray(direction) ? { type: "user_gaze", scene_m: [...direction] } : { type: "user_gaze", ...direction });
  }

  /** Where the user's face is: [x, y, z] (character frame) or ``{camera_px: [x, y]}``. */
  userFace(point) {
    this.push(Array.isArray(point) ? { type: "user_face", scene_m: [...point] } : { type: "user_face", ...point });
  }

  /** The character's own speech: ``"start"`` (with its duration if known) or ``"end"``. */
  characterSpeech(state, durationS = null) {
    this.push(durationS === null ? { type: "character_speech", state } : { type: "character_speech", state, duration_s: durationS });
  }

  /**
   * Advance by ``dt`` seconds; returns the pose (the trace's fields) of ``character``.
   * ``onTick(pose)``, if given, sees the pose of every tick the frame time covers.
   */
  /**
   * @param {number} dt seconds since the last call (>= 0)
   * @param {number} [character] which character's pose to return
   * @param {(pose: object) => void} [onTick]
   * @returns {object} the pose: the trace's columns (angles in degrees)
   */
  update(dt, character = 0, onTick = null) {
    if (!(dt >= 0 && Number.isFinite(dt))) throw new RangeError(`dt must be a finite number >= 0, got ${dt}`);
    const ctl = this.controller;
    this.time += dt;
    while (ctl.k * ctl.dt <= this.time + 1e-9) {
      const t = ctl.k * ctl.dt;
      if (this.speaking && ctl.k % Math.max(1, Math.round(ctl.rateHz / 20)) === 0)
        this.queue.push(this.parser.parse({ t: Math.max(t, this.parser.lastT), type: "speech_level", dbfs: this.levelDbfs }));
      const due = [];
      while (this.queue.length && this.queue[0].t <= t) due.push(this.queue.shift());
      ctl.tick(due);
      if (onTick) onTick(this.poseOf(character));
    }
    this.pose = this.poseOf(character);
    return this.pose;
  }

  /** The pose and states of character ``i`` after the last tick. */
  poseOf(i) {
    const c = this.controller;
    const out = {
      t: c.t, conversation_state: CONVERSATION_STATES[c.conversationState],
      attention_state: ATTENTION_STATES[c.attentionState[i]], target_kind: TARGET_KINDS[c.targetKind[i]],
      target_x_m: c.targetM[3 * i], target_y_m: c.targetM[3 * i + 1], target_z_m: c.targetM[3 * i + 2],
      attention_yaw_deg: c.attentionYawDeg[i], attention_pitch_deg: c.attentionPitchDeg[i], R: c.R, L_s: c.L_s,
    };
    FIELDS.forEach((f, j) => (out[f] = c.pose[7 * i + j]));
    EYE_FIELDS.forEach((f, j) => (out[f] = c.eyeAngles[4 * i + j]));
    out.lid_closed = c.lidClosed[i];
    return out;
  }
}
