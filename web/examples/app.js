// The example page: a VRM avatar driven by the gazeshare runtime, its speech-onset reflex
// fired by a voice-activity detector on the microphone. Query options: ?vrm=URL (default
// the test avatar), ?params=URL (a gazeshare parameter file), ?seed=N, ?rate=HZ (the tick
// rate, default 60), ?autostart=1 (ask for the microphone at once; the browser test uses it).

import * as THREE from "three";
import { GLTFLoader } from "three/addons/loaders/GLTFLoader.js";
import { VRMLoaderPlugin, VRMUtils } from "@pixiv/three-vrm";
import { Character, parseParamsText } from "gazeshare";
import { applyPose } from "gazeshare/vrm";
import { startVoiceActivity } from "gazeshare/vad";

const query = new URLSearchParams(location.search);
const canvas = document.getElementById("view");
const renderer = new THREE.WebGLRenderer({ canvas, antialias: false, preserveDrawingBuffer: true });
renderer.setPixelRatio(1);
const scene = new THREE.Scene();
scene.background = new THREE.Color(0xe8ecf2);
scene.add(new THREE.HemisphereLight(0xffffff, 0x667788, 2.0));
// the user's eye: the scene's virtual camera, 1.6 m in front of the avatar's eyes
const camera = new THREE.PerspectiveCamera(20, 1, 0.05, 50);
const log = []; // per frame: audio time, pose (read by the browser test)
const events = [];
const state = { vrm: null, character: null, audio: null, eyeHeight: 1.5 };
window.__gazeshare = { log, events, state };

function resize() {
  const w = innerWidth, h = innerHeight;
  renderer.setSize(w, h, false);
  camera.aspect = w / h;
  camera.updateProjectionMatrix();
}
addEventListener("resize", resize);
resize();

async function makeCharacter() {
  let params = null;
  if (query.get("params")) {
    const url = query.get("params");
    params = parseParamsText(await (await fetch(url)).text(), url).params;
  }
  state.character = new Character({ params, seed: Number(query.get("seed") ?? 0), rateHz: Number(query.get("rate") ?? 60) });
}

async function loadVrm(url) {
  const loader = new GLTFLoader();
  loader.register((parser) => new VRMLoaderPlugin(parser));
  const gltf = await loader.loadAsync(url);
  const vrm = gltf.userData.vrm;
  if (state.vrm) scene.remove(state.vrm.scene);
  VRMUtils.rotateVRM0(vrm); // a VRM 0.x avatar faces +Z like a 1.0 one (its bones keep their frames)
  scene.add(vrm.scene);
  vrm.scene.updateMatrixWorld(true);
  const head = vrm.humanoid.getNormalizedBoneNode("head");
  const eyes = new THREE.Vector3();
  head.getWorldPosition(eyes);
  const offset = vrm.lookAt?.offsetFromHeadBone ?? new THREE.Vector3(0, 0.06, 0);
  state.eyeHeight = eyes.y + offset.y;
  const cam = state.character.scene.virtual_camera_m; // the user in the character frame
  camera.position.set(cam[0], state.eyeHeight + cam[1], cam[2]);
  camera.lookAt(0, state.eyeHeight - 0.05, 0);
  state.vrm = vrm;
}

async function startMic() {
  if (state.audio) return;
  const stream = await navigator.mediaDevices.getUserMedia({ audio: { echoCancellation: false, noiseSuppression: false, autoGainControl: false } });
  // the character is brought up to the moment of each voice event before it hears it, so the
  // reflex starts on the tick after the onset, not on the next animation frame
  const c = state.character;
  const now = (fn) => (dbfs) => {
    advance();
    fn.call(c, dbfs);
  };
  const listener = { speechStart: now(c.speechStart), speechLevel: now(c.speechLevel), speechEnd: now(c.speechEnd) };
  state.audio = await startVoiceActivity(stream, listener, { onEvent: (e) => events.push(e) });
  document.getElementById("mic").textContent = "listening";
}
document.getElementById("mic").onclick = () => startMic().catch((e) => (document.getElementById("state").textContent = String(e)));

const drop = document.getElementById("drop");
addEventListener("dragover", (e) => e.preventDefault());
addEventListener("drop", (e) => {
  e.preventDefault();
  const file = e.dataTransfer.files[0];
  if (file) loadVrm(URL.createObjectURL(file)).then(() => (drop.textContent = file.name));
});

// ?probe=1: per frame, where the pupils are on screen relative to the eye whites (the
// browser test reads the rendered pixels through it)
const probe = query.get("probe") === "1";
let pixels = null;
function eyeProbe() {
  const gl = renderer.getContext();
  const w = gl.drawingBufferWidth, h = gl.drawingBufferHeight;
  const x0 = Math.floor(w * 0.3), y0 = Math.floor(h * 0.3), rw = Math.floor(w * 0.4), rh = Math.floor(h * 0.4);
  if (!pixels || pixels.length !== rw * rh * 4) pixels = new Uint8Array(rw * rh * 4);
  gl.readPixels(x0, y0, rw, rh, gl.RGBA, gl.UNSIGNED_BYTE, pixels);
  // eye-white and pupil pixels (the test avatar's unlit colours); the two eyes are told
  // apart at the mean x of the white pixels
  const whites = [], pupils = [];
  for (let y = 0; y < rh; y++) {
    for (let x = 0; x < rw; x++) {
      const i = 4 * (y * rw + x);
      const r = pixels[i], g = pixels[i + 1], b = pixels[i + 2];
      if (r > 245 && g > 245 && b > 245) whites.push(x);
      else if (r < 90 && g < 90 && b < 100 && Math.abs(r - g) < 12) pupils.push(x);
    }
  }
  const out = { white_px: whites.length, pupil_px: pupils.length, pupil_offset_px: [null, null] };
  if (!whites.length) return out;
  const split = whites.reduce((a, b) => a + b, 0) / whites.length;
  const mean = (xs) => (xs.length ? xs.reduce((a, b) => a + b, 0) / xs.length : null);
  // pupil centroid minus white centroid, each eye, in pixels (+: screen right)
  out.pupil_offset_px = [(x) => x < split, (x) => x >= split].map((side) => {
    const w = mean(whites.filter(side)), p = mean(pupils.filter((x) => side(x) && Math.abs(x - split) < rw / 4));
    return w === null || p === null ? null : p - w;
  });
  return out;
}

// the character runs on the page's clock (a long pause counts at most 0.25 s)
let last = performance.now();
function advance() {
  const t = performance.now();
  const dt = Math.min((t - last) / 1000, 0.25);
  last = t;
  const ticks = [];
  const pose = state.character.update(dt, 0, probe ? (p) => ticks.push(p) : null);
  if (probe) {
    // every tick, stamped on the audio clock: the audio time now less the tick's lag behind
    // the character's time now
    const audio = state.audio ? state.audio.context.currentTime : null;
    for (const p of ticks) log.push({ audioTime: audio === null ? null : audio - (state.character.time - p.t), ...p });
    if (log.length > 40000) log.splice(0, 20000);
  }
  return [pose, dt];
}

function frame() {
  const { vrm, character } = state;
  if (vrm && character) {
    const [pose, dt] = advance();
    applyPose(vrm, pose);
    vrm.update(dt);
    renderer.render(scene, camera);
    // the frame's pixels go with the tick it shows
    if (probe && log.length && log.at(-1).t === pose.t) Object.assign(log.at(-1), eyeProbe());
    document.getElementById("state").textContent =
      `${pose.conversation_state}  looking at: ${pose.attention_state === "user" ? "you" : pose.target_kind}\n` +
      `eyes ${pose.eye_yaw_deg.toFixed(1)}/${pose.eye_pitch_deg.toFixed(1)}  head ${pose.head_yaw_deg.toFixed(1)}/${pose.head_pitch_deg.toFixed(1)}`;
  }
  requestAnimationFrame(frame);
}

await makeCharacter();
await loadVrm(query.get("vrm") ?? "./assets/gazeshare-test-avatar.vrm");
requestAnimationFrame(frame);
if (query.get("autostart")) await startMic();
window.__gazeshare.ready = true;
