"""The real-time runtime: reactive attention of CG characters from cues (paper sec. 5-6).

Numpy and the standard library only (never JAX): python-osc is imported when a VMC sink is
opened, matplotlib when a timeline figure is drawn. Formats and rules: docs/runtime.md.
"""

from ._controller import (
    ATTENTION_STATES as ATTENTION_STATES,
    CONVERSATION_STATES as CONVERSATION_STATES,
    POSE_FIELDS as POSE_FIELDS,
    TARGET_KINDS as TARGET_KINDS,
    Controller as Controller,
)
from ._eyes import BLINK_CAUSES as BLINK_CAUSES, EYE_FIELDS as EYE_FIELDS
from ._cues import (
    BAD_CUE_KINDS as BAD_CUE_KINDS,
    CUE_TYPES as CUE_TYPES,
    BadCue as BadCue,
    Cue as Cue,
    CueParser as CueParser,
    cue_from_dict as cue_from_dict,
    iter_cue_file as iter_cue_file,
)
from ._layering import (
    JOINT_SPLIT as JOINT_SPLIT,
    LAYERED_JOINTS as LAYERED_JOINTS,
    joint_yaw_pitch_deg as joint_yaw_pitch_deg,
    layer_on_base as layer_on_base,
    quat_from_yaw_pitch as quat_from_yaw_pitch,
    quat_to_unity as quat_to_unity,
)
from ._outputs import (
    TRACE_COLUMNS as TRACE_COLUMNS,
    VMC_BONES as VMC_BONES,
    BvhSink as BvhSink,
    TimelineRecorder as TimelineRecorder,
    TraceSink as TraceSink,
    VmcSink as VmcSink,
    character_paths as character_paths,
    character_skeleton as character_skeleton,
    parse_host_port as parse_host_port,
    recorded_yaw_pitch_deg as recorded_yaw_pitch_deg,
)
from ._scene import (
    ControllerSettings as ControllerSettings,
    DialogueRule as DialogueRule,
    DialogueScript as DialogueScript,
    PointOfInterest as PointOfInterest,
    Scene as Scene,
    ScreenGeometry as ScreenGeometry,
    WebcamGeometry as WebcamGeometry,
    default_scene as default_scene,
    load_scene as load_scene,
    parse_scene as parse_scene,
)
from ._session import SessionSummary as SessionSummary, run_session as run_session
from ._timeline import CUE_NAMES as CUE_NAMES
from ._timeline import timeline_figure as timeline_figure
