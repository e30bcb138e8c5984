"""The runtime's one random generator (PCG32) and its documented streams and distributions:
the values a port to another language must reproduce (docs/runtime.md, "Random numbers")."""

import math

import numpy as np

from gazeshare.runtime import Controller, TraceSink, default_scene
from gazeshare.runtime._random import STREAMS, Pcg32, runtime_streams


def test_pcg32_matches_the_reference_demo():
    # pcg32-demo of the PCG reference C code: pcg32_srandom_r(&rng, 42u, 54u)
    r = Pcg32(42, 54)
    assert [r.next_u32() for _ in range(6)] == [
        0xa15c02b7, 0x7b47f409, 0xba1d3330, 0x83d2f293, 0xbfa4784b, 0xcbed606e]


def test_streams_are_seeded_from_the_seed_stream_as_documented():
    root = Pcg32(0, 0)
    words = [root.next_u32() for _ in range(2 * len(STREAMS))]
    streams = runtime_streams(0)
    for k, name in enumerate(STREAMS, start=1):
        expect = Pcg32((words[2 * k - 2] << 32) | words[2 * k - 1], k)
        assert streams[name].state == expect.state and streams[name].inc == 2 * k + 1
    # the first outputs docs/runtime.md lists for seed 0
    assert [streams["decisions"].next_u32() for _ in range(3)] == [
        0x71ba381d, 0x065c3cc1, 0x6f1b361c]
    assert [streams["idle_targets"].next_u32() for _ in range(3)] == [
        0xca75b4f2, 0x3454147d, 0x6f60b6da]
    # a negative seed is its two's complement modulo 2**64
    assert runtime_streams(-1)["decisions"].state == runtime_streams(2**64 - 1)["decisions"].state


def test_distributions_follow_their_formulas():
    a, b = Pcg32(7, 3), Pcg32(7, 3)
    assert a.uniform() == b.next_u32() * 2.0 ** -32
    assert a.below(5) == math.floor(b.next_u32() * 2.0 ** -32 * 5)
    assert a.exponential(2.0) == -2.0 * math.log(1.0 - b.next_u32() * 2.0 ** -32)
    u1, u2 = b.uniform(), b.uniform()
    assert a.normal() == math.sqrt(-2.0 * math.log(1.0 - u1)) * math.cos(2.0 * math.pi * u2)


def test_distributions_have_their_moments():
    r = Pcg32(11, 1)
    n = 20000
    u = np.array([r.uniform() for _ in range(n)])
    assert u.min() >= 0.0 and u.max() < 1.0 and abs(u.mean() - 0.5) < 0.01
    z = np.array([r.normal() for _ in range(n)])
    assert abs(z.mean()) < 0.03 and abs(z.std() - 1.0) < 0.03
    e = np.array([r.exponential(3.0) for _ in range(n)])
    assert abs(e.mean() / 3.0 - 1.0) < 0.03
    ln = np.array([r.lognormal(2.0, 0.5) for _ in range(n)])
    assert abs(ln.mean() / 2.0 - 1.0) < 0.03 and abs(ln.std() / ln.mean() - 0.5) < 0.05
    k = np.array([r.below(4) for _ in range(n)])
    assert set(np.unique(k)) == {0, 1, 2, 3}


def _trace(path, seed, n):
    ctl = Controller(scene=default_scene(), seed=seed, n_characters=n)
    sink = TraceSink(path, n)
    for _ in range(60 * 20):
        ctl.tick()
        sink.write(ctl)
    sink.close()
    return path.read_bytes()


def test_the_same_seed_gives_a_byte_identical_trace(tmp_path):
    for n in (1, 3):
        a = _trace(tmp_path / f"a{n}.csv", 12, n)
        assert a == _trace(tmp_path / f"b{n}.csv", 12, n)
        assert a != _trace(tmp_path / f"c{n}.csv", 13, n)
