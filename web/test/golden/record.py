"""Run ``gazeshare run`` in-process and record, beside its trace, every random draw the
Python runtime made and the trace at full precision:
``python record.py DRAWS.json FULL.csv -- <gazeshare run args>``.

The JavaScript tests replay those draws to check the controller's rules apart from the
random generator, and compare the angles to 1e-6 deg against FULL.csv (the trace's
columns, numbers written with repr) (test/golden.test.js).
"""

import json
import sys

import numpy as np


class _Recorder:
    def __init__(self, gen, log):
        self._gen, self._log = gen, log

    def random(self, size=None):
        out = self._gen.random(size)
        self._log.extend(float(x) for x in np.atleast_1d(out))
        return out

    def integers(self, *args, **kwargs):
        out = self._gen.integers(*args, **kwargs)
        self._log.extend(int(x) for x in np.atleast_1d(out))
        return out


def _full_rows(c, rows):
    from gazeshare.runtime import ATTENTION_STATES, CONVERSATION_STATES, TARGET_KINDS

    for i in range(c.n):
        values = [c.t, CONVERSATION_STATES[c.conversation_state],
                  ATTENTION_STATES[c.attention_state[i]], TARGET_KINDS[c.target_kind[i]],
                  *c.target_m[i], c.attention_yaw_deg[i], c.attention_pitch_deg[i], *c.pose[i],
                  c.R, c.L_s]
        rows.append(([i] if c.n > 1 else []) + values)


def main(argv):
    out, full, sep, args = argv[0], argv[1], argv[2], argv[3:]
    assert sep == "--", "usage: record.py DRAWS.json FULL.csv -- <gazeshare run arguments>"
    logs = []
    rows = []
    import gazeshare.runtime as runtime

    plain_write = runtime.TraceSink.write

    def write(self, c):
        plain_write(self, c)
        _full_rows(c, rows)

    runtime.TraceSink.write = write
    real = np.random.default_rng

    def default_rng(seed=None):
        logs.append([])
        return _Recorder(real(seed), logs[-1])

    from gazeshare.cli.main import main as gazeshare
    from gazeshare.runtime import _controller

    _controller.np.random.default_rng = default_rng
    try:
        code = gazeshare(["run", *args])
    finally:
        _controller.np.random.default_rng = real
        runtime.TraceSink.write = plain_write
    with open(full, "w", encoding="utf-8") as fh:
        for row in rows:
            fh.write(",".join(repr(float(v)) if not isinstance(v, str) else v for v in row)
                     + "\n")
    decisions, targets = logs if len(logs) == 2 else ([], [])
    with open(out, "w", encoding="utf-8") as fh:
        json.dump({"decisions": decisions, "targets": targets}, fh)
    return code


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
