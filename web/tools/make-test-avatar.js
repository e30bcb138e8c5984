#!/usr/bin/env node
// Build the small VRM 1.0 test avatar of the examples and tests: a blocky figure with the
// humanoid bones VRM 1.0 requires, two eyes on their own bones (white balls with a dark
// pupil, so a turn of the eyes shows in the pixels), eyelids with a "blink" morph target
// bound to the blink expression, and bone-type lookAt with identity range maps.
// Our own geometry, written as a binary glTF (GLB) with the VRMC_vrm extension.
//
//   node web/tools/make-test-avatar.js [OUT.vrm]   (default web/examples/assets/gazeshare-test-avatar.vrm)

import fs from "node:fs";
import path from "node:path";
import { fileURLToPath } from "node:url";

const HERE = path.dirname(fileURLToPath(import.meta.url));
const OUT = process.argv[2] ?? path.join(HERE, "..", "examples", "assets", "gazeshare-test-avatar.vrm");

// -- geometry -------------------------------------------------------------------------------
function box([cx, cy, cz], [sx, sy, sz]) {
  const pos = [], nor = [], idx = [];
  const faces = [
    [[1, 0, 0], [0, 1, 0], [0, 0, 1]], [[-1, 0, 0], [0, 1, 0], [0, 0, -1]],
    [[0, 1, 0], [0, 0, 1], [1, 0, 0]], [[0, -1, 0], [0, 0, -1], [1, 0, 0]],
    [[0, 0, 1], [1, 0, 0], [0, 1, 0]], [[0, 0, -1], [-1, 0, 0], [0, 1, 0]],
  ];
  for (const [n, u, v] of faces) {
    const base = pos.length / 3;
    for (const [a, b] of [[-1, -1], [1, -1], [1, 1], [-1, 1]]) {
      for (let k = 0; k < 3; k++) pos.push([cx, cy, cz][k] + [sx, sy, sz][k] * 0.5 * (n[k] + a * u[k] + b * v[k]));
      nor.push(...n);
    }
    // counter-clockwise seen from outside
    const cross = [u[1] * v[2] - u[2] * v[1], u[2] * v[0] - u[0] * v[2], u[0] * v[1] - u[1] * v[0]];
    const outward = cross[0] * n[0] + cross[1] * n[1] + cross[2] * n[2] > 0;
    idx.push(...(outward ? [base, base + 1, base + 2, base, base + 2, base + 3] : [base, base + 2, base + 1, base, base + 3, base + 2]));
  }
  return { pos, nor, idx };
}

function sphere([cx, cy, cz], r, rings = 12, segs = 16) {
  const pos = [], nor = [], idx = [];
  for (let i = 0; i <= rings; i++) {
    const th = (Math.PI * i) / rings;
    for (let j = 0; j <= segs; j++) {
      const ph = (2 * Math.PI * j) / segs;
      const n = [Math.sin(th) * Math.sin(ph), Math.cos(th), Math.sin(th) * Math.cos(ph)];
      pos.push(cx + r * n[0], cy + r * n[1], cz + r * n[2]);
      nor.push(...n);
    }
  }
  for (let i = 0; i < rings; i++) {
    for (let j = 0; j < segs; j++) {
      const a = i * (segs + 1) + j, b = a + segs + 1;
      idx.push(a, b, a + 1, a + 1, b, b + 1);
    }
  }
  return { pos, nor, idx };
}

const merge = (...parts) => {
  const out = { pos: [], nor: [], idx: [] };
  for (const p of parts) {
    const base = out.pos.length / 3;
    out.pos.push(...p.pos);
    out.nor.push(...p.nor);
    out.idx.push(...p.idx.map((i) => i + base));
  }
  return out;
};

// -- glTF writer ------------------------------------------------------------------------------
const gltf = {
  asset: { version: "2.0", generator: "gazeshare web/tools/make-test-avatar.js" },
  extensionsUsed: ["VRMC_vrm", "KHR_materials_unlit"],
  scene: 0, scenes: [{ nodes: [0] }], nodes: [], meshes: [], materials: [], accessors: [], bufferViews: [], buffers: [],
};
const chunks = [];
let byteLength = 0;

function view(typed, target) {
  const bytes = Buffer.from(typed.buffer, typed.byteOffset, typed.byteLength);
  const pad = (4 - (byteLength % 4)) % 4;
  if (pad) {
    chunks.push(Buffer.alloc(pad));
    byteLength += pad;
  }
  gltf.bufferViews.push({ buffer: 0, byteOffset: byteLength, byteLength: bytes.length, ...(target ? { target } : {}) });
  chunks.push(bytes);
  byteLength += bytes.length;
  return gltf.bufferViews.length - 1;
}

function vec3Accessor(values) {
  const a = new Float32Array(values);
  const min = [Infinity, Infinity, Infinity], max = [-Infinity, -Infinity, -Infinity];
  for (let i = 0; i < a.length; i++) {
    min[i % 3] = Math.min(min[i % 3], a[i]);
    max[i % 3] = Math.max(max[i % 3], a[i]);
  }
  gltf.accessors.push({ bufferView: view(a, 34962), componentType: 5126, count: a.length / 3, type: "VEC3", min, max });
  return gltf.accessors.length - 1;
}

function material(name, rgb) {
  gltf.materials.push({ name, pbrMetallicRoughness: { baseColorFactor: [...rgb, 1], metallicFactor: 0, roughnessFactor: 1 },
    extensions: { KHR_materials_unlit: {} } });
  return gltf.materials.length - 1;
}

function mesh(name, geo, mat, morph = null) {
  const idx = new Uint16Array(geo.idx);
  gltf.accessors.push({ bufferView: view(idx, 34963), componentType: 5123, count: idx.length, type: "SCALAR" });
  const indices = gltf.accessors.length - 1;
  const prim = { attributes: { POSITION: vec3Accessor(geo.pos), NORMAL: vec3Accessor(geo.nor) }, indices, material: mat };
  const m = { name, primitives: [prim] };
  if (morph) {
    prim.targets = [{ POSITION: vec3Accessor(morph.delta) }];
    m.weights = [0];
    m.extras = { targetNames: [morph.name] };
  }
  gltf.meshes.push(m);
  return gltf.meshes.length - 1;
}

function node(name, translation, parent, extra = {}) {
  gltf.nodes.push({ name, translation, ...extra });
  const i = gltf.nodes.length - 1;
  if (parent !== null) (gltf.nodes[parent].children ??= []).push(i);
  return i;
}

// -- the figure (VRM 1.0: +Y up, the avatar faces +Z, its left is +X; metres) ------------------
const SKIN = [0.96, 0.8, 0.69], CLOTH = [0.2, 0.35, 0.7], DARK = [0.15, 0.15, 0.2], WHITE = [1, 1, 1], PUPIL = [0.05, 0.05, 0.08];
const mSkin = material("skin", SKIN), mCloth = material("cloth", CLOTH), mDark = material("trousers", DARK);
const mMouth = material("mouth", [0.6, 0.1, 0.1]);
const mWhite = material("eye_white", WHITE), mPupil = material("pupil", PUPIL), mLid = material("lid", [0.85, 0.62, 0.5]);

const bones = {};
const root = node("Root", [0, 0, 0], null);
bones.hips = node("Hips", [0, 0.95, 0], root);
bones.spine = node("Spine", [0, 0.1, 0], bones.hips);
bones.chest = node("Chest", [0, 0.2, 0], bones.spine);
bones.neck = node("Neck", [0, 0.25, 0], bones.chest);
bones.head = node("Head", [0, 0.08, 0], bones.neck);
const EYE_Y = 0.08, EYE_Z = 0.085, EYE_X = 0.034, EYE_R = 0.016;
bones.leftEye = node("LeftEye", [EYE_X, EYE_Y, EYE_Z], bones.head);
bones.rightEye = node("RightEye", [-EYE_X, EYE_Y, EYE_Z], bones.head);
for (const [side, s] of [["left", 1], ["right", -1]]) {
  const cap = side[0].toUpperCase() + side.slice(1);
  bones[`${side}UpperLeg`] = node(`${cap}UpperLeg`, [s * 0.09, -0.05, 0], bones.hips);
  bones[`${side}LowerLeg`] = node(`${cap}LowerLeg`, [0, -0.42, 0], bones[`${side}UpperLeg`]);
  bones[`${side}Foot`] = node(`${cap}Foot`, [0, -0.42, 0], bones[`${side}LowerLeg`]);
  bones[`${side}UpperArm`] = node(`${cap}UpperArm`, [s * 0.19, 0.18, 0], bones.chest);
  bones[`${side}LowerArm`] = node(`${cap}LowerArm`, [s * 0.26, 0, 0], bones[`${side}UpperArm`]);
  bones[`${side}Hand`] = node(`${cap}Hand`, [s * 0.24, 0, 0], bones[`${side}LowerArm`]);
}

const part = (name, parent, geo, mat, morph) => node(name, [0, 0, 0], parent, { mesh: mesh(name, geo, mat, morph) });
part("body_pelvis", bones.hips, box([0, 0.03, 0], [0.3, 0.16, 0.18]), mDark);
part("body_spine", bones.spine, box([0, 0.1, 0], [0.3, 0.2, 0.18]), mCloth);
part("body_chest", bones.chest, box([0, 0.12, 0], [0.36, 0.24, 0.2]), mCloth);
part("body_neck", bones.neck, box([0, 0.04, 0], [0.07, 0.08, 0.07]), mSkin);
part("body_head", bones.head, merge(box([0, 0.09, -0.005], [0.17, 0.21, 0.18]), box([0, 0.2, -0.01], [0.18, 0.05, 0.19])), mSkin);
part("body_hair", bones.head, box([0, 0.235, -0.015], [0.19, 0.03, 0.2]), mDark);
part("body_mouth", bones.head, box([0, 0.02, EYE_Z], [0.05, 0.008, 0.004]), mMouth);
for (const side of ["left", "right"]) {
  const s = side === "left" ? 1 : -1;
  part(`${side}_eye_white`, bones[`${side}Eye`], sphere([0, 0, 0], EYE_R), mWhite);
  part(`${side}_pupil`, bones[`${side}Eye`], sphere([0, 0, EYE_R * 0.8], EYE_R * 0.5, 8, 12), mPupil);
  part(`${side}_upper_arm`, bones[`${side}UpperArm`], box([s * 0.13, 0, 0], [0.26, 0.07, 0.07]), mCloth);
  part(`${side}_lower_arm`, bones[`${side}LowerArm`], box([s * 0.12, 0, 0], [0.24, 0.06, 0.06]), mSkin);
  part(`${side}_upper_leg`, bones[`${side}UpperLeg`], box([0, -0.21, 0], [0.1, 0.42, 0.1]), mDark);
  part(`${side}_lower_leg`, bones[`${side}LowerLeg`], box([0, -0.21, 0], [0.09, 0.42, 0.09]), mDark);
  part(`${side}_foot`, bones[`${side}Foot`], box([0, -0.03, 0.04], [0.09, 0.06, 0.18]), mDark);
}
// eyelids: open they sit above the eyes, a ridge on the face; the "blink" target moves them
// down over the eyes, which they enclose (so a shut eye is hidden from the side too)
const LID_W = 2.4 * EYE_R, LID_H = 2.3 * EYE_R, LID_D = 2.4 * EYE_R;
const lids = merge(...[1, -1].map((s) => box([s * EYE_X, EYE_Y + EYE_R + LID_H / 2 + 0.002, EYE_Z + 0.1 * EYE_R], [LID_W, LID_H, LID_D])));
const drop = EYE_R + LID_H / 2 + 0.002; // shut, the lid's centre is at the eye's centre
const delta = lids.pos.map((_, i) => (i % 3 === 1 ? -drop : 0));
const lidNode = part("eyelids", bones.head, lids, mLid, { name: "blink", delta });

const humanBones = Object.fromEntries(Object.entries(bones).map(([name, n]) => [name, { node: n }]));
const identity = { inputMaxValue: 90, outputScale: 90 };
gltf.extensions = {
  VRMC_vrm: {
    specVersion: "1.0",
    meta: {
      name: "gazeshare test avatar", version: "1", authors: ["gazeshare"], copyrightInformation: "gazeshare authors, MIT licence",
      licenseUrl: "https://vrm.dev/licenses/1.0/", avatarPermission: "everyone", allowExcessivelyViolentUsage: false,
      allowExcessivelySexualUsage: false, commercialUsage: "corporation", allowPoliticalOrReligiousUsage: false,
      allowAntisocialOrHateUsage: false, creditNotation: "unnecessary", allowRedistribution: true,
      modification: "allowModificationRedistribution", otherLicenseUrl: "https://opensource.org/license/mit",
    },
    humanoid: { humanBones },
    lookAt: {
      type: "bone", offsetFromHeadBone: [0, EYE_Y, EYE_Z],
      rangeMapHorizontalInner: identity, rangeMapHorizontalOuter: identity, rangeMapVerticalDown: identity, rangeMapVerticalUp: identity,
    },
    expressions: {
      preset: { blink: { morphTargetBinds: [{ node: lidNode, index: 0, weight: 1.0 }], isBinary: false, overrideBlink: "none", overrideLookAt: "none", overrideMouth: "none" } },
    },
  },
};

// -- GLB ----------------------------------------------------------------------------------------
const bin = Buffer.concat(chunks);
const binPadded = Buffer.concat([bin, Buffer.alloc((4 - (bin.length % 4)) % 4)]);
gltf.buffers.push({ byteLength: binPadded.length });
let json = Buffer.from(JSON.stringify(gltf), "utf-8");
json = Buffer.concat([json, Buffer.alloc((4 - (json.length % 4)) % 4, 0x20)]);
const header = Buffer.alloc(12);
header.writeUInt32LE(0x46546c67, 0);
header.writeUInt32LE(2, 4);
header.writeUInt32LE(12 + 8 + json.length + 8 + binPadded.length, 8);
const chunkHead = (len, type) => {
  const b = Buffer.alloc(8);
  b.writeUInt32LE(len, 0);
  b.writeUInt32LE(type, 4);
  return b;
};
const glb = Buffer.concat([header, chunkHead(json.length, 0x4e4f534a), json, chunkHead(binPadded.length, 0x004e4942), binPadded]);
fs.mkdirSync(path.dirname(OUT), { recursive: true });
fs.writeFileSync(OUT, glb);
process.stdout.write(`${OUT}: ${glb.length} bytes, ${gltf.nodes.length} nodes, ${Object.keys(humanBones).length} humanoid bones\n`);
