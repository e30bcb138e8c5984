"""Write ``web/test/golden/eye_range_params.json``: the parameter file ``gazeshare calibrate``
writes, with its defaults, for one synthetic person of the eye-range model measured in a
two-target lab with a torso tracker (data_synthetic.sample_two_target; one file per block,
as a lab records them). So the golden cases run the runtime on a calibrated eye-range file
whose every share field is fitted away from the paper's point.

``python web/test/golden/make_eye_range_params.py`` (about a minute). The file is committed:
its provenance carries the time it was made, so make_golden.py reads it rather than remaking it.
"""

from __future__ import annotations

import os
import shutil
import sys
import tempfile
from pathlib import Path

from gazeshare.cli.main import main as gazeshare
from gazeshare.data_synthetic import EyeRangePopulation, TwoTargetDesign, sample_two_target

HERE = Path(__file__).resolve().parent
OUT = HERE / "eye_range_params.json"
SEED = 5


def main() -> int:
    cohort = sample_two_target(SEED, 1, TwoTargetDesign(trials_per_block=40, torso=True),
                               EyeRangePopulation(model="eye_range"))
    with tempfile.TemporaryDirectory() as tmp:
        lab = Path(tmp)
        names = []
        for block, part in cohort.endpoints.groupby("block", sort=False):
            names.append(f"{block}.csv")
            part.drop(columns=["block"]).to_csv(lab / names[-1], index=False)
        here = os.getcwd()
        os.chdir(lab)  # the provenance names the inputs as the lab's files, not a temp path
        try:
            code = gazeshare(["calibrate", *names, "-o", "cal", "--quiet"])
        finally:
            os.chdir(here)
        if code:
            return code
        shutil.copyfile(lab / "cal/params/t001.json", OUT)
    print(f"wrote {OUT.relative_to(HERE.parents[2])}; the truth: {cohort.truth['t001'].share}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
