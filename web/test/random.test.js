// PCG32 and the runtime's streams against the test vectors of docs/runtime.md.
import assert from "node:assert/strict";
import { test } from "node:test";
import { Pcg32, RandomStreams, runtimeStreams } from "../src/random.js";

const hex = (g, n) => Array.from({ length: n }, () => g.nextU32().toString(16).padStart(8, "0"));

test("PCG32 seed(42, 54): the reference demo's first round", () => {
  assert.deepEqual(hex(new Pcg32(42n, 54n), 6), ["a15c02b7", "7b47f409", "ba1d3330", "83d2f293", "bfa4784b", "cbed606e"]);
});

test("seed 0: the first outputs of decisions and idle_targets", () => {
  const s = runtimeStreams(0);
  assert.deepEqual(hex(s.decisions, 3), ["71ba381d", "065c3cc1", "6f1b361c"]);
  assert.deepEqual(hex(s.idle_targets, 3), ["ca75b4f2", "3454147d", "6f60b6da"]);
});

test("uniforms are outputs times 2^-32; integers floor(u n)", () => {
  const r = new RandomStreams(0);
  assert.deepEqual(r.decisions(2), [0x71ba381d / 2 ** 32, 0x065c3cc1 / 2 ** 32]);
  assert.deepEqual(r.targets(4, 2), [Math.floor((0xca75b4f2 / 2 ** 32) * 4), Math.floor((0x3454147d / 2 ** 32) * 4)]);
});

test("a negative seed is taken modulo 2^64", () => {
  assert.deepEqual(hex(runtimeStreams(-1).decisions, 2), hex(runtimeStreams(2n ** 64n - 1n).decisions, 2));
});
