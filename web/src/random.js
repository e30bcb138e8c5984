// The runtime's random streams: one for the S_u/S_o decisions, one for the choice of idle
// targets, both from one seed, so that where the character looks never changes when it looks.
//
// ``decisions(n)`` returns n uniform draws in [0, 1); ``targets(k, n)`` n integers in [0, k).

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

export class RandomStreams {
  constructor(seed) {
    this.seed = seed;
    throw new Error("RandomStreams: the portable random stream is not there yet");
  }
}
