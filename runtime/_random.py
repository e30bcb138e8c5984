"""The runtime's one random generator: PCG32 (O'Neill 2014, ``pcg32_srandom_r`` /
``pcg32_random_r`` of the PCG reference C code), with the few distributions the runtime
draws, each derived from uniforms by formulas that another language reproduces bit for bit.

The algorithm, the seeding and the order of draws are documented in docs/runtime.md
("Random numbers"); a port must follow that text, so keep the two in step. Pure Python
integers: a draw is a handful of integer operations, and the runtime draws a few dozen
numbers a second per character.
"""

from __future__ import annotations

import math

_MASK64 = (1 << 64) - 1
_MULT = 6364136223846793005
_TWO_POW_M32 = 2.0 ** -32

STREAMS = ("decisions", "idle_targets", "blinks", "face_saccades", "microsaccades")
"""The streams of one seed, in the order their states are drawn from the seed stream."""


class Pcg32:
    """PCG-XSH-RR 64/32: 64-bit state, odd 64-bit increment (the stream), 32-bit output."""

    __slots__ = ("state", "inc")

    def __init__(self, initstate: int, initseq: int):
        self.inc = ((int(initseq) << 1) | 1) & _MASK64
        self.state = 0
        self.next_u32()
        self.state = (self.state + (int(initstate) & _MASK64)) & _MASK64
        self.next_u32()

    def next_u32(self) -> int:
        """The next 32-bit output (an int in [0, 2**32))."""
        old = self.state
        self.state = (old * _MULT + self.inc) & _MASK64
        xorshifted = (((old >> 18) ^ old) >> 27) & 0xFFFFFFFF
        rot = old >> 59
        return ((xorshifted >> rot) | (xorshifted << ((32 - rot) & 31))) & 0xFFFFFFFF

    def uniform(self) -> float:
        """A float in [0, 1): one output times 2**-32 (exact in a double)."""
        return self.next_u32() * _TWO_POW_M32

    def below(self, n: int) -> int:
        """An integer in [0, n): floor(uniform() * n) (n < 2**21, so the product is exact)."""
        return int(self.uniform() * n)

    def exponential(self, mean: float) -> float:
        """-mean * log(1 - u): one uniform."""
        return -mean * math.log(1.0 - self.uniform())

    def normal(self) -> float:
        """A standard normal by Box-Muller's cosine half: two uniforms u1, u2 (in that
        order), sqrt(-2 log(1 - u1)) * cos(2 pi u2); the sine half is not kept."""
        u1 = self.uniform()
        u2 = self.uniform()
        return math.sqrt(-2.0 * math.log(1.0 - u1)) * math.cos(2.0 * math.pi * u2)

    def lognormal(self, mean: float, cv: float) -> float:
        """A log-normal with this mean and coefficient of variation: exp(mu + sigma z),
        sigma = sqrt(log(1 + cv^2)), mu = log(mean) - sigma^2 / 2, z = :meth:`normal`."""
        s2 = math.log(1.0 + cv * cv)
        return math.exp(math.log(mean) - 0.5 * s2 + math.sqrt(s2) * self.normal())


def runtime_streams(seed: int) -> dict:
    """The runtime's streams of ``seed``: a seed stream ``Pcg32(seed mod 2**64, 0)`` gives each
    stream k = 1, 2, ... of :data:`STREAMS` (in order) its initstate as two outputs
    ``(hi << 32) | lo``, and stream k is ``Pcg32(initstate_k, k)``."""
    root = Pcg32(int(seed) & _MASK64, 0)
    streams = {}
    for k, name in enumerate(STREAMS, start=1):
        hi = root.next_u32()
        lo = root.next_u32()
        streams[name] = Pcg32((hi << 32) | lo, k)
    return streams
