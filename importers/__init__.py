"""Readers of real recordings (BVH, Pupil Labs, Salient360, XDF, and any CSV/TSV,
Parquet, MATLAB .mat or HDF5 file through a column map), clock alignment
and gaze-shift segmentation into the measurement tables (docs/conventions.md).

The usual entry point is :func:`read_recordings` (what ``gazeshare import`` and
``gazeshare calibrate`` call); the readers, :func:`align_streams` and
:func:`segment_gaze_shifts` are its steps. docs/importers.md has the formats.
"""

from ._align import (
    Alignment as Alignment,
    align_streams as align_streams,
    estimate_lag_s as estimate_lag_s,
    resample as resample,
)
from gazeshare.model import BvhJoint as BvhJoint, BvhMotion as BvhMotion  # the BVH format
from ._bvh import (
    SKELETONS as SKELETONS,
    bvh_angles as bvh_angles,
    load_skeleton_map as load_skeleton_map,
    read_bvh as read_bvh,
    read_bvh_motion as read_bvh_motion,
)
from ._columns import (
    ColumnMap as ColumnMap,
    load_column_map as load_column_map,
    read_mapped as read_mapped,
)
from ._common import Recording as Recording, Stream as Stream
from ._detect import FORMATS as FORMATS, detect_format as detect_format
from ._pupil import read_neon as read_neon, read_neon_blinks as read_neon_blinks, \
    read_pupil_core as read_pupil_core
from ._read import (
    read_recording as read_recording,
    read_recordings as read_recordings,
    table_paths as table_paths,
    write_table as write_table,
    write_tables as write_tables,
)
from ._salient360 import read_salient360 as read_salient360
from ._segment import (
    SegmentOptions as SegmentOptions,
    detect_shifts as detect_shifts,
    gaze_in_world as gaze_in_world,
    segment_gaze_shifts as segment_gaze_shifts,
)
from ._xdf import read_xdf as read_xdf
