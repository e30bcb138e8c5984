// The VRM adapter: a pose of the runtime (the trace's fields) onto a @pixiv/three-vrm VRM.
//
// Bones (the normalized humanoid rig, so the model's own rest rotations do not matter):
// ``hips`` takes the root yaw; the torso (torso on pelvis) is split over ``spine`` (40%) and
// ``chest`` (60%); the head (head on torso) over ``neck`` (40%) and ``head`` (60%), as the
// Python runtime's BVH and VMC outputs split them. Each bone gets the rotation
// Ry(yaw) Rx(-pitch) of the character frame (+x the avatar's left, +y up, +z the way it
// faces; yaw left +, pitch up +), Euler order "YXZ".
//
// Axes and handedness. three.js is right-handed, +Y up. A VRM 1.0 avatar faces +Z with its
// left at +X: the character frame itself, so a bone's Euler is (x = -pitch, y = yaw). A VRM
// 0.x avatar faces -Z in its own space (VRMUtils.rotateVRM0 turns the whole scene, not the
// bones' frames), which is the character frame turned 180 deg about +Y: yaw keeps its sign,
// pitch flips, so a bone's Euler is (x = +pitch, y = yaw). The adapter reads
// ``vrm.meta.metaVersion`` ("0" or "1") to tell them apart.
//
// Eyes: the model's lookAt (``vrm.lookAt``: bone or expression type, with the model's range
// maps) takes the cyclopean eye (eye in head: ``eye_yaw_deg``, ``eye_pitch_deg``);
// three-vrm's lookAt pitch is positive downward, so it gets -eye_pitch_deg. With per-eye
// angles in the pose (``eye_left_yaw_deg`` ...) and bone-type lookAt, each eye bone gets its
// own rotation instead. Without a lookAt the eye bones are rotated directly.
//
// Lids: ``lid_closed`` (0 open .. 1 shut) sets the ``blink`` expression.

const DEG = Math.PI / 180;

export const BONE_SPLIT = Object.freeze([
  // bone, pose field prefix, share
  ["spine", "torso", 0.4],
  ["chest", "torso", 0.6],
  ["neck", "head", 0.4],
  ["head", "head", 0.6],
]);

/** +1 for a VRM 1.0 avatar (faces +Z), -1 for VRM 0.x (faces -Z): the sign of -pitch on X. */
export function facingSign(vrm) {
  return vrm?.meta?.metaVersion === "0" ? -1 : 1;
}

function setYawPitch(bone, yawDeg, pitchDeg, sign, layer) {
  if (!bone) return;
  if (layer) {
    // post-multiply onto the rotation the animation wrote this frame
    const q = bone.quaternion.clone();
    bone.rotation.set(-sign * pitchDeg * DEG, yawDeg * DEG, 0, "YXZ");
    bone.quaternion.premultiply(q);
  } else {
    bone.rotation.set(-sign * pitchDeg * DEG, yawDeg * DEG, 0, "YXZ");
  }
}

/**
 * Drive ``vrm`` (a three-vrm VRM) with ``pose`` (an object with the trace's fields, e.g.
 * ``Character.update(dt)``). Call it before ``vrm.update(dt)`` each frame.
 * ``options.layer``: post-multiply onto the current bone rotations (an animation mixer that
 * writes them every frame) instead of replacing them.
 * @param {import("@pixiv/three-vrm").VRM} vrm
 * @param {object} pose the trace's fields (``eye_yaw_deg`` ... ``root_yaw_deg``,
 *   optionally ``eye_left_yaw_deg`` ... and ``lid_closed``)
 * @param {{layer?: boolean}} [options]
 */
export function applyPose(vrm, pose, { layer = false } = {}) {
  const humanoid = vrm.humanoid;
  const sign = facingSign(vrm);
  const bone = (name) => humanoid?.getNormalizedBoneNode(name) ?? null;
  setYawPitch(bone("hips"), pose.root_yaw_deg ?? 0, 0, sign, layer);
  for (const [name, prefix, share] of BONE_SPLIT)
    setYawPitch(bone(name), share * (pose[`${prefix}_yaw_deg`] ?? 0), share * (pose[`${prefix}_pitch_deg`] ?? 0), sign, layer);

  const perEye = pose.eye_left_yaw_deg !== undefined && pose.eye_right_yaw_deg !== undefined;
  const lookAt = vrm.lookAt;
  const boneLookAt = lookAt?.applier?.constructor?.type === "bone" || lookAt?.applier?.type === "bone";
  if (lookAt && !(perEye && boneLookAt)) {
    lookAt.autoUpdate = false;
    lookAt.target = null;
    lookAt.yaw = pose.eye_yaw_deg ?? 0;
    lookAt.pitch = -(pose.eye_pitch_deg ?? 0);
  } else {
    if (lookAt) lookAt.autoUpdate = false;
    const l = perEye ? [pose.eye_left_yaw_deg, pose.eye_left_pitch_deg] : [pose.eye_yaw_deg, pose.eye_pitch_deg];
    const r = perEye ? [pose.eye_right_yaw_deg, pose.eye_right_pitch_deg] : [pose.eye_yaw_deg, pose.eye_pitch_deg];
    setYawPitch(bone("leftEye"), l[0] ?? 0, l[1] ?? 0, sign, false);
    setYawPitch(bone("rightEye"), r[0] ?? 0, r[1] ?? 0, sign, false);
  }
  if (pose.lid_closed !== undefined && vrm.expressionManager) vrm.expressionManager.setValue("blink", pose.lid_closed);
}
