"""Run ``gazeshare run`` in-process and record, beside its trace, every random draw the
Python runtime made and the trace at full precision:
``python record.py DRAWS.json FULL.csv -- <gazeshare run args>``.

The JavaScript tests replay those draws to check the controller's rules apart from the
random generator, and compare the angles to 1e-6 deg against FULL.csv (the trace's
columns, numbers written with repr) (test/golden.test.js).
"""

import json
import sys

from gazeshare.cli.main import main as gazeshare
from gazeshare.runtime import _controller


class _Recorder:
    """A PCG32 stream that logs what the controller drew from it."""

    def __init__(self, stream, log):
        self._stream, self._log = stream, log

    def uniform(self):
        out = self._stream.uniform()
        self._log.append(out)
        return out

    def below(self, n):
        out = self._stream.below(n)
        self._log.append(out)
        return out


def _full_rows(c, rows):
    from gazeshare.runtime import ATTENTION_STATES, CONVERSATION_STATES, TARGET_KINDS

    for i in range(c.n):
        values = [c.t, CONVERSATION_STATES[c.conversation_state],
                  ATTENTION_STATES[c.attention_state[i]], TARGET_KINDS[c.target_kind[i]],
                  *c.target_m[i], c.attention_yaw_deg[i], c.attention_pitch_deg[i], *c.pose[i],
                  c.R, c.L_s, *c.eye_angles_deg[i], c.lid_closed[i]]
        rows.append(([i] if c.n > 1 else []) + values)


def main(argv):
    out, full, sep, args = argv[0], argv[1], argv[2], argv[3:]
    assert sep == "--", "usage: record.py DRAWS.json FULL.csv -- <gazeshare run arguments>"
    rows = []
    import gazeshare.runtime as runtime

    plain_write = runtime.TraceSink.write

    def write(self, c):
        plain_write(self, c)
        _full_rows(c, rows)

    runtime.TraceSink.write = write
    logs = {"decisions": [], "idle_targets": []}
    real = _controller.runtime_streams

    def runtime_streams(seed):
        streams = real(seed)
        for name, log in logs.items():
            streams[name] = _Recorder(streams[name], log)
        return streams

    _controller.runtime_streams = runtime_streams
    try:
        code = gazeshare(["run", *args])
    finally:
        _controller.runtime_streams = real
        runtime.TraceSink.write = plain_write
    with open(full, "w", encoding="utf-8") as fh:
        for row in rows:
            fh.write(",".join(repr(float(v)) if not isinstance(v, str) else v for v in row)
                     + "\n")
    with open(out, "w", encoding="utf-8") as fh:
        json.dump({"decisions": logs["decisions"], "targets": logs["idle_targets"]}, fh)
    return code


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
