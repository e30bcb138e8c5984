// The runtime's random streams: one for the S_u/S_o decisions, one for the choice of idle
// targets, both from one seed, so that where the character looks never changes when it looks.
//
// ``decisions(n)`` returns n uniform draws in [0, 1); ``targets(k, n)`` n integers in [0, k).
//
// NumpyStreams reproduces the Python runtime's generator bit for bit: numpy's SeedSequence
// (spawned into two children), PCG64 (XSL-RR 128/64), Generator.random (53-bit doubles) and
// Generator.integers (Lemire's bounded integers on the 32-bit outputs).

const M32 = 0xffffffffn;
const M64 = (1n << 64n) - 1n;
const M128 = (1n << 128n) - 1n;
const PCG_MULT = 0x2360ed051fc65da44385df649fccf645n;

const mul32 = (a, b) => Math.imul(a, b) >>> 0;

/** Little-endian 32-bit words of a non-negative integer (numpy's _coerce_to_uint32_array). */
function words32(value) {
  let v = BigInt(value);
  if (v < 0n) throw new RangeError(`a seed must be a non-negative integer, got ${value}`);
  if (v === 0n) return [0];
  const out = [];
  while (v > 0n) {
    out.push(Number(v & M32));
    v >>= 32n;
  }
  return out;
}

/** numpy.random.SeedSequence(entropy, spawn_key).generate_state(nWords) as uint32 words. */
export function seedSequenceState(entropy, spawnKey, nWords) {
  const POOL = 4;
  let run = words32(entropy);
  const spawn = spawnKey.flatMap(words32);
  if (spawn.length && run.length < POOL) run = run.concat(Array(POOL - run.length).fill(0));
  const ent = run.concat(spawn);
  let hashConst = 0x43b0d7e5;
  const hashmix = (value) => {
    value = (value ^ hashConst) >>> 0;
    hashConst = mul32(hashConst, 0x931e8875);
    value = mul32(value, hashConst);
    return (value ^ (value >>> 16)) >>> 0;
  };
  const mix = (x, y) => {
    const r = (mul32(0xca01f9dd, x) - mul32(0x4973f715, y)) >>> 0;
    return (r ^ (r >>> 16)) >>> 0;
  };
  const pool = new Array(POOL);
  for (let i = 0; i < POOL; i++) pool[i] = hashmix(i < ent.length ? ent[i] : 0);
  for (let s = 0; s < POOL; s++) for (let d = 0; d < POOL; d++) if (s !== d) pool[d] = mix(pool[d], hashmix(pool[s]));
  for (let s = POOL; s < ent.length; s++) for (let d = 0; d < POOL; d++) pool[d] = mix(pool[d], hashmix(ent[s]));
  let hb = 0x8b51f9dd;
  const out = [];
  for (let i = 0; i < nWords; i++) {
    let v = (pool[i % POOL] ^ hb) >>> 0;
    hb = mul32(hb, 0x58f38ded);
    v = mul32(v, hb);
    out.push((v ^ (v >>> 16)) >>> 0);
  }
  return out;
}

/** numpy's PCG64 bit generator (XSL-RR output of a 128-bit LCG). */
export class Pcg64 {
  constructor(entropy, spawnKey = []) {
    const w = seedSequenceState(entropy, spawnKey, 8).map(BigInt);
    const u64 = (i) => w[2 * i] | (w[2 * i + 1] << 32n);
    const seed = (u64(0) << 64n) | u64(1);
    const inc = (u64(2) << 64n) | u64(3);
    this.inc = ((inc << 1n) | 1n) & M128;
    this.state = 0n;
    this.step();
    this.state = (this.state + seed) & M128;
    this.step();
    this.hasUint32 = false;
    this.uinteger = 0;
  }
  step() {
    this.state = (this.state * PCG_MULT + this.inc) & M128;
  }
  nextUint64() {
    this.step();
    const s = this.state;
    const x = ((s >> 64n) ^ s) & M64;
    const rot = Number(s >> 122n);
    return ((x >> BigInt(rot)) | (x << BigInt((64 - rot) & 63))) & M64;
  }
  nextUint32() {
    if (this.hasUint32) {
      this.hasUint32 = false;
      return this.uinteger;
    }
    const next = this.nextUint64();
    this.hasUint32 = true;
    this.uinteger = Number(next >> 32n);
    return Number(next & M32);
  }
  /** Generator.random(): a double in [0, 1) from the top 53 bits. */
  nextDouble() {
    return Number(this.nextUint64() >> 11n) * (1.0 / 9007199254740992.0);
  }
  /** Generator.integers(0, k): Lemire's bounded integer on 32-bit outputs (k <= 2^32). */
  below(k) {
    const rng = k - 1;
    if (rng === 0) return 0;
    const excl = BigInt(rng + 1);
    let m = BigInt(this.nextUint32()) * excl;
    let leftover = m & M32;
    if (leftover < excl) {
      const threshold = (M32 - BigInt(rng)) % excl;
      while (leftover < threshold) {
        m = BigInt(this.nextUint32()) * excl;
        leftover = m & M32;
      }
    }
    return Number(m >> 32n);
  }
}

/** The Python runtime's streams: SeedSequence(seed).spawn(2) -> decisions, targets. */
export class RandomStreams {
  constructor(seed = 0) {
    this.seed = seed;
    this.decisionGen = new Pcg64(seed, [0]);
    this.targetGen = new Pcg64(seed, [1]);
  }
  decisions(n) {
    const out = new Array(n);
    for (let i = 0; i < n; i++) out[i] = this.decisionGen.nextDouble();
    return out;
  }
  targets(k, n) {
    const out = new Array(n);
    for (let i = 0; i < n; i++) out[i] = this.targetGen.below(k);
    return out;
  }
}

/**
 * Draws recorded from another runtime, replayed in order (tests compare the controller's
 * rules apart from the generator). Throws when the recording runs out.
 */
export class ReplayedStreams {
  constructor(decisions, targets) {
    this.d = decisions;
    this.g = targets;
    this.i = 0;
    this.j = 0;
  }
  decisions(n) {
    if (this.i + n > this.d.length) throw new RangeError("the recorded decision draws ran out");
    const out = this.d.slice(this.i, this.i + n);
    this.i += n;
    return out;
  }
  targets(k, n) {
    if (this.j + n > this.g.length) throw new RangeError("the recorded target draws ran out");
    const out = this.g.slice(this.j, this.j + n);
    this.j += n;
    return out;
  }
}
