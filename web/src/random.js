// The runtime's one random generator, PCG32 (PCG-XSH-RR 64/32, O'Neill 2014), seeded and
// drawn exactly as docs/runtime.md ("Random numbers") and the Python runtime
// (gazeshare/runtime/_random.py) do, so that a seed gives the same trace in both.
//
// A seed stream seed(seed mod 2^64, 0) gives each stream k = 1, 2, ... of STREAMS its
// initstate as two outputs (high word first); stream k is seed(initstate_k, k).

const MASK64 = (1n << 64n) - 1n;
const MULT = 6364136223846793005n;
const TWO_POW_M32 = 2.0 ** -32;

export const STREAMS = Object.freeze(["decisions", "idle_targets", "blinks", "face_saccades", "microsaccades"]);

/** PCG-XSH-RR 64/32: 64-bit state, odd 64-bit increment (the stream), 32-bit output. */
export class Pcg32 {
  constructor(initstate, initseq) {
    this.inc = ((BigInt(initseq) << 1n) | 1n) & MASK64;
    this.state = 0n;
    this.nextU32();
    this.state = (this.state + (BigInt(initstate) & MASK64)) & MASK64;
    this.nextU32();
  }

  /** The next 32-bit output (a number in [0, 2^32)). */
  nextU32() {
    const old = this.state;
    this.state = (old * MULT + this.inc) & MASK64;
    const xorshifted = Number((((old >> 18n) ^ old) >> 27n) & 0xffffffffn);
    const rot = Number(old >> 59n);
    return ((xorshifted >>> rot) | (xorshifted << ((32 - rot) & 31))) >>> 0;
  }

  /** A float in [0, 1): one output times 2^-32 (exact). */
  uniform() {
    return this.nextU32() * TWO_POW_M32;
  }

  /** An integer in [0, n): floor(uniform() * n) (n < 2^21, so the product is exact). */
  below(n) {
    return Math.floor(this.uniform() * n);
  }

  /** -mean * log(1 - u): one uniform. */
  exponential(mean) {
    return -mean * Math.log(1.0 - this.uniform());
  }

  /** A standard normal, Box-Muller's cosine half: u1 then u2. */
  normal() {
    const u1 = this.uniform();
    const u2 = this.uniform();
    return Math.sqrt(-2.0 * Math.log(1.0 - u1)) * Math.cos(2.0 * Math.PI * u2);
  }

  /** A log-normal with this mean and coefficient of variation. */
  lognormal(mean, cv) {
    const s2 = Math.log(1.0 + cv * cv);
    return Math.exp(Math.log(mean) - 0.5 * s2 + Math.sqrt(s2) * this.normal());
  }
}

/** The runtime's streams of ``seed`` (an integer; negative: two's complement mod 2^64). */
export function runtimeStreams(seed) {
  const root = new Pcg32(BigInt.asUintN(64, BigInt(seed)), 0n);
  const streams = {};
  STREAMS.forEach((name, i) => {
    const hi = BigInt(root.nextU32());
    const lo = BigInt(root.nextU32());
    streams[name] = new Pcg32((hi << 32n) | lo, BigInt(i + 1));
  });
  return streams;
}

/**
 * The controller's draws: ``decisions(n)`` uniforms, ``targets(k, n)`` integers in [0, k);
 * ``streams`` holds every stream of the seed (the eyes draw from theirs).
 */
export class RandomStreams {
  constructor(seed = 0) {
    this.seed = seed;
    this.streams = runtimeStreams(seed);
  }
  decisions(n) {
    const s = this.streams.decisions;
    const out = new Array(n);
    for (let i = 0; i < n; i++) out[i] = s.uniform();
    return out;
  }
  targets(k, n) {
    const s = this.streams.idle_targets;
    const out = new Array(n);
    for (let i = 0; i < n; i++) out[i] = s.below(k);
    return out;
  }
}

/**
 * Decision and target draws recorded from another runtime, replayed in order (tests compare
 * the controller's rules apart from the generator); the eyes' streams are seed ``seed``'s.
 * Throws when the recording runs out.
 */
export class ReplayedStreams {
  constructor(decisions, targets, seed = 0) {
    this.streams = runtimeStreams(seed);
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
