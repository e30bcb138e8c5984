// gazeshare for JavaScript: reactive attention of CG characters (Hoshino & Mori), the
// runtime of the Python package ported to run in the browser and in Node.

export { Controller, ATTENTION_STATES, CONVERSATION_STATES, POSE_FIELDS, TARGET_KINDS, directionDeg } from "./controller.js";
export { Character } from "./character.js";
export { Cue, CueParser, CUE_TYPES, BAD_CUE_KINDS, cueFromObject, iterCueBytes } from "./cues.js";
export { paperParams, parseParamsText, paramsFromDoc, IMPORTANCE_SCALE } from "./params.js";
export { Scene, defaultScene, parseScene, parseSceneText } from "./scene.js";
export { exactSplit, exactShareModel, importanceScale, shareAngles } from "./share.js";
export { Segment, attentionDelay, retarget, samplePose } from "./transition.js";
export { RandomStreams, ReplayedStreams } from "./random.js";
export { TRACE_COLUMNS, traceHeader, traceRows } from "./trace.js";
export { runSession, summaryLine } from "./session.js";
export { InputError, parseJson } from "./strict.js";
