"""The default ``gazeshare calibrate`` (the embedded cohort, shares and timing) writes what it
wrote before the calibration engine was restructured.

``tests/data/golden_default/`` holds its ``validation.csv``, ``estimates.csv``, ``groups.csv``
and the fitted sections of its parameter files (share, transition, uncertainty and the
provenance counts, residuals and model check), captured in float64 (the tests' precision)
with::

    JAX_ENABLE_X64=1 gazeshare calibrate -o OUT --no-figures --quiet

Every structural change to ``gazeshare.fitting`` must leave them bit for bit as they are;
a change of the maths that moves them is a new capture, with the reason in its commit.
"""

import json
from pathlib import Path

import pytest

from gazeshare.cli.main import main

GOLDEN = Path(__file__).parent / "data" / "golden_default"


@pytest.fixture(scope="module")
def default_calibration(tmp_path_factory):
    out = tmp_path_factory.mktemp("golden") / "calib"
    assert main(["calibrate", "-o", str(out), "--no-figures", "--quiet"]) == 0
    return out


@pytest.mark.parametrize("name", ["validation.csv", "estimates.csv", "groups.csv"])
def test_default_calibration_tables_are_unchanged(default_calibration, name):
    got = (default_calibration / name).read_text().splitlines()
    want = (GOLDEN / name).read_text().splitlines()
    assert got[0] == want[0], f"{name}: columns changed"
    changed = [(w, g) for w, g in zip(want, got) if w != g]
    assert len(got) == len(want) and not changed, (
        f"{name}: {len(changed)} row(s) changed, e.g.\n  was {changed[0][0]}\n  now "
        f"{changed[0][1]}" if changed else f"{name}: {len(want)} rows, now {len(got)}")


def test_default_calibration_parameter_files_are_unchanged(default_calibration):
    want = json.loads((GOLDEN / "params.json").read_text())
    files = sorted((default_calibration / "params").glob("*.json"))
    assert [p.name for p in files] == sorted(want)
    for p in files:
        d = json.loads(p.read_text())
        for key in ("share", "transition", "uncertainty"):
            got = d[key]
            if key == "share":  # schema_version 2 adds the share model's fields: the
                # default cohort (the paper's model) chooses eq. 3-8, at its paper point
                got = {k: v for k, v in got.items() if k in want[p.name][key]}
                assert d["share"]["model"] == "paper", f"{p.name}: share model changed"
            assert got == want[p.name][key], f"{p.name}: {key} changed"
        for key, value in want[p.name]["provenance"].items():
            assert d["provenance"][key] == value, f"{p.name}: provenance.{key} changed"
