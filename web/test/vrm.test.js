// The VRM adapter's axes: on the test avatar (VRM 1.0, loaded with three-vrm) and on a VRM
// 0.x rig (its avatar faces -Z), a pose that looks up and to the avatar's left turns the
// head's forward axis up and toward the avatar's left, and lid_closed drives the blink.
import assert from "node:assert/strict";
import fs from "node:fs";
import path from "node:path";
import { test } from "node:test";
import { fileURLToPath } from "node:url";
import * as THREE from "three";
import { GLTFLoader } from "three/examples/jsm/loaders/GLTFLoader.js";
import { VRMLoaderPlugin } from "@pixiv/three-vrm";
import { applyPose } from "../src/vrm.js";

const HERE = path.dirname(fileURLToPath(import.meta.url));
const AVATAR = path.join(HERE, "..", "examples", "assets", "gazeshare-test-avatar.vrm");
// yaw alone composes exactly over the bones (one axis), so does pitch alone, and so do the
// eyes' yaw and pitch on one bone (Ry(yaw) Rx(-pitch))
const TURN = { eye_yaw_deg: 0, eye_pitch_deg: 0, head_yaw_deg: 30, head_pitch_deg: 0, torso_yaw_deg: 10, torso_pitch_deg: 0, root_yaw_deg: 5 };
const NOD = { eye_yaw_deg: 0, eye_pitch_deg: 0, head_yaw_deg: 0, head_pitch_deg: 20, torso_yaw_deg: 0, torso_pitch_deg: 0, root_yaw_deg: 0 };
const EYES = { eye_yaw_deg: 10, eye_pitch_deg: 5, head_yaw_deg: 0, head_pitch_deg: 0, torso_yaw_deg: 0, torso_pitch_deg: 0, root_yaw_deg: 0, lid_closed: 1 };
const deg = (f, facing) => [Math.atan2(facing * f.x, facing * f.z) * 180 / Math.PI, Math.asin(f.y) * 180 / Math.PI];
const near = (got, want, tol, what) =>
  assert.ok(Math.abs(got[0] - want[0]) < tol && Math.abs(got[1] - want[1]) < tol, `${what}: ${got} (want ${want})`);

async function loadAvatar() {
  const data = fs.readFileSync(AVATAR);
  const loader = new GLTFLoader();
  loader.register((parser) => new VRMLoaderPlugin(parser));
  const gltf = await loader.parseAsync(data.buffer.slice(data.byteOffset, data.byteOffset + data.byteLength), "");
  return gltf.userData.vrm;
}

const forward = (node, facing) => {
  node.updateWorldMatrix(true, false);
  return new THREE.Vector3(0, 0, facing).transformDirection(node.matrixWorld);
};

test("VRM 1.0 (the test avatar): faces +Z, turns to its left (+X), looks up; eyes by lookAt; blink", async () => {
  const vrm = await loadAvatar();
  assert.equal(vrm.meta.metaVersion, "1");
  const head = () => forward(vrm.humanoid.getRawBoneNode("head"), 1);
  const eye = () => forward(vrm.humanoid.getRawBoneNode("leftEye"), 1);
  applyPose(vrm, TURN);
  vrm.update(0);
  near(deg(head(), 1), [45, 0], 1e-6, "head after a 45 deg turn");
  assert.ok(head().x > 0, "the avatar's left is +X");
  applyPose(vrm, NOD);
  vrm.update(0);
  near(deg(head(), 1), [0, 20], 1e-6, "head after a 20 deg nod up");
  applyPose(vrm, EYES);
  vrm.update(0);
  near(deg(head(), 1), [0, 0], 1e-6, "head at rest");
  near(deg(eye(), 1), [10, 5], 1e-4, "eye by lookAt (identity range maps)");
  assert.equal(vrm.expressionManager.getValue("blink"), 1);
});

test("VRM 0.x: the avatar faces -Z; the same poses turn to its left (-X) and look up", () => {
  // a VRM 0.x rig as three-vrm gives it: normalized bones in the model's space (facing -Z)
  const names = ["hips", "spine", "chest", "neck", "head", "leftEye", "rightEye"];
  const bones = Object.fromEntries(names.map((n) => [n, new THREE.Object3D()]));
  for (let i = 1; i < 5; i++) bones[names[i - 1]].add(bones[names[i]]);
  bones.head.add(bones.leftEye, bones.rightEye);
  const vrm = { meta: { metaVersion: "0" }, humanoid: { getNormalizedBoneNode: (n) => bones[n] ?? null } };
  applyPose(vrm, TURN);
  near(deg(forward(bones.head, -1), -1), [45, 0], 1e-9, "head after a 45 deg turn");
  assert.ok(forward(bones.head, -1).x < 0, "the avatar's left is -X");
  applyPose(vrm, NOD);
  near(deg(forward(bones.head, -1), -1), [0, 20], 1e-9, "head after a 20 deg nod up");
  applyPose(vrm, EYES); // no lookAt: the eye bones turn
  near(deg(forward(bones.leftEye, -1), -1), [10, 5], 1e-9, "left eye");
  near(deg(forward(bones.rightEye, -1), -1), [10, 5], 1e-9, "right eye");
});
