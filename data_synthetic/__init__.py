"""Synthetic eye/head/torso recordings with known truth (docs/conventions.md tables).

``sample_cohort`` draws subjects around a population (head movers and non-movers,
eye-only range, age groups), simulates gaze shifts with the transition model and
adds measurement noise; ``write_cohort`` writes the tables, the truth parameter
files and lab-format files (BVH, Pupil-Labs-style gaze.csv). See
docs/synthetic-data.md.
"""

from ._cohort import (
    ENDPOINT_COLUMNS as ENDPOINT_COLUMNS,
    RECORDING_COLUMNS as RECORDING_COLUMNS,
    Cohort as Cohort,
    LabFormats as LabFormats,
    sample_cohort as sample_cohort,
)
from ._lab import SKELETON as SKELETON, LabRecording as LabRecording
from ._noise import NoiseModel as NoiseModel
from ._population import (
    DEFAULT_GROUPS as DEFAULT_GROUPS,
    AgeGroup as AgeGroup,
    Population as Population,
    without_group_effects as without_group_effects,
)
from ._two_target import (
    EyeRangePopulation as EyeRangePopulation,
    TwoTargetCohort as TwoTargetCohort,
    TwoTargetDesign as TwoTargetDesign,
    sample_two_target as sample_two_target,
)
from ._write import csv_bytes as csv_bytes, write_cohort as write_cohort
