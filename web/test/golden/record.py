"""Run ``gazeshare run`` in-process and record, beside its trace, every random draw the
Python runtime made (``DRAWS.json``): ``python record.py DRAWS.json -- <gazeshare run args>``.

The JavaScript tests replay those draws to check the controller's rules apart from the
random generator (test/golden.test.js).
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


def main(argv):
    out, sep, args = argv[0], argv[1], argv[2:]
    assert sep == "--", "usage: record.py DRAWS.json -- <gazeshare run arguments>"
    logs = []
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
    decisions, targets = logs if len(logs) == 2 else ([], [])
    with open(out, "w", encoding="utf-8") as fh:
        json.dump({"decisions": decisions, "targets": targets}, fh)
    return code


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
