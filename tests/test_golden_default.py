"""The default ``gazeshare calibrate`` (the embedded cohort, shares and timing) writes what it
wrote before the calibration engine was restructured.

``tests/data/golden_default/`` holds its ``validation.csv``, ``estimates.csv``, ``groups.csv``
and the fitted sections of its parameter files (share, transition, uncertainty and the
provenance counts, residuals and model check), captured in float64 (the tests' precision)
with::

    JAX_ENABLE_X64=1 gazeshare calibrate -o OUT --no-figures --quiet

Every structural change to ``gazeshare.fitting`` must leave them bit for bit as they are
on a machine of the kind that captured them (``host.txt``: the instruction set XLA
compiles for); a change of the maths that moves them is a new capture, with the reason in
its commit. XLA vectorises for the processor it runs on (AVX-512 or not), so on another
kind of machine the last bits move and the optimiser's stopping rule passes them on
(interval ends and standard errors by up to about 1e-6 relative): there every text field
must be the same and every number within :data:`RTOL` (relative) or :data:`ATOL`.
"""

import json
from pathlib import Path

import jax
import numpy as np
import pytest

from gazeshare.cli.main import main
from gazeshare.fitting import _compile

GOLDEN = Path(__file__).parent / "data" / "golden_default"
RTOL = 1e-5
ATOL = 1e-7
SAME_KIND = (GOLDEN / "host.txt").read_text().strip() == _compile._host_tag()


def _close(a, b) -> bool:
    """The same value: bit for bit on the capture's kind of machine, else text equal and
    numbers within RTOL or ATOL (JSON trees and CSV fields alike)."""
    if SAME_KIND or a == b:
        return a == b
    if isinstance(a, dict) and isinstance(b, dict):
        return a.keys() == b.keys() and all(_close(a[k], b[k]) for k in a)
    if isinstance(a, list) and isinstance(b, list):
        return len(a) == len(b) and all(_close(x, y) for x, y in zip(a, b))
    try:
        x, y = float(a), float(b)
    except (TypeError, ValueError):
        return False
    if isinstance(a, bool) or isinstance(b, bool):
        return False
    return abs(x - y) <= ATOL + RTOL * abs(x)


def _close_rows(w: str, g: str) -> bool:
    fw, fg = w.split(","), g.split(",")
    return len(fw) == len(fg) and all(_close(x, y) for x, y in zip(fw, fg))


@pytest.fixture(scope="module")
def default_calibration(tmp_path_factory):
    """The output folder and ``programs``: each compiled call's program (name, static options,
    argument shapes) and how many calls ran it."""
    out = tmp_path_factory.mktemp("golden") / "calib"
    programs = {}
    call_all = _compile.call_all

    def counted(name, fn, calls, **kw):
        for c in calls:
            shapes = tuple(np.shape(x) for x in jax.tree_util.tree_leaves(c))
            key = (name, repr(kw.get("static")), shapes)
            programs[key] = programs.get(key, 0) + 1
        return call_all(name, fn, calls, **kw)

    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(_compile, "call_all", counted)
        assert main(["calibrate", "-o", str(out), "--no-figures", "--quiet"]) == 0
    return out, programs


def test_every_solve_of_a_model_runs_one_program(default_calibration):
    """The first solves, holds, pooling, profile refits and cross-validation refits of each
    share model (the paper's, the eye-range) all run one compiled program: a first run
    compiles two. The timing fit's onset search, solve and prediction run one program
    each, cached like the share solver's."""
    programs = default_calibration[1]
    names = sorted(name for name, _, _ in programs)
    assert names == ["solve_units", "solve_units", "timing_pred_batch", "timing_refine_batch",
                     "timing_solve_batch"], sorted(programs)


@pytest.mark.parametrize("name", ["validation.csv", "estimates.csv", "groups.csv"])
def test_default_calibration_tables_are_unchanged(default_calibration, name):
    got = (default_calibration[0] / name).read_text().splitlines()
    want = (GOLDEN / name).read_text().splitlines()
    assert got[0] == want[0], f"{name}: columns changed"
    changed = [(w, g) for w, g in zip(want, got) if not _close_rows(w, g)]
    assert len(got) == len(want) and not changed, (
        f"{name}: {len(changed)} row(s) changed, e.g.\n  was {changed[0][0]}\n  now "
        f"{changed[0][1]}" if changed else f"{name}: {len(want)} rows, now {len(got)}")


def test_default_calibration_parameter_files_are_unchanged(default_calibration):
    want = json.loads((GOLDEN / "params.json").read_text())
    files = sorted((default_calibration[0] / "params").glob("*.json"))
    assert [p.name for p in files] == sorted(want)
    for p in files:
        d = json.loads(p.read_text())
        for key in ("share", "transition", "uncertainty"):
            got = d[key]
            if key == "share":  # schema_version 2 adds the share model's fields: the
                # default cohort (the paper's model) chooses eq. 3-8, at its paper point
                got = {k: v for k, v in got.items() if k in want[p.name][key]}
                assert d["share"]["model"] == "paper", f"{p.name}: share model changed"
            assert _close(got, want[p.name][key]), f"{p.name}: {key} changed"
        for key, value in want[p.name]["provenance"].items():
            assert _close(d["provenance"][key], value), f"{p.name}: provenance.{key} changed"
