"""Sensors: devices and recorded files -> the runtime's cues (paper sec. 4, 6).

Head trackers (OpenTrack UDP, LSL, Hatire serial) give the user's gaze point on
the screen (eq. 9-12); a camera gives sudden movements and the user's face
(eq. 13-14); a microphone gives the speech level with onsets; pocketsphinx
recognises the scene's lines on its own thread. All share one session clock and
one bounded queue (:func:`open_live_source`). Numpy, OpenCV and the device
libraries only: never JAX.
"""

from ._asr import (
    SHOP_LINES as SHOP_LINES,
    Recogniser as Recogniser,
    jsgf_grammar as jsgf_grammar,
    make_decoder as make_decoder,
    match_line as match_line,
)
from ._audio import (
    SAMPLE_RATE_HZ as SAMPLE_RATE_HZ,
    LevelConfig as LevelConfig,
    LevelDetector as LevelDetector,
    MicSensor as MicSensor,
    WavReplay as WavReplay,
    block_dbfs as block_dbfs,
    load_wav_mono as load_wav_mono,
    recording_floor_dbfs as recording_floor_dbfs,
)
from ._base import CueQueue as CueQueue, Faults as Faults, SessionClock as SessionClock
from ._camera import (
    CameraSensor as CameraSensor,
    MotionConfig as MotionConfig,
    MotionDetector as MotionDetector,
    hue_deg as hue_deg,
)
from ._demo import DEMO_SEED as DEMO_SEED, run_demo as run_demo
from ._gaze import (
    GAZE_MODELS as GAZE_MODELS,
    GazeMapper as GazeMapper,
    ScreenGeometry as ScreenGeometry,
    gaze_point_px as gaze_point_px,
)
from ._headtrack import (
    HATIRE_FRAME_BYTES as HATIRE_FRAME_BYTES,
    OPENTRACK_PORT as OPENTRACK_PORT,
    HatireSerial as HatireSerial,
    HeadTrackFile as HeadTrackFile,
    LslHeadPose as LslHeadPose,
    OpenTrackReceiver as OpenTrackReceiver,
    decode_opentrack as decode_opentrack,
    hatire_frame as hatire_frame,
    opentrack_datagram as opentrack_datagram,
    parse_hatire as parse_hatire,
    read_head_track as read_head_track,
)
from ._live import (
    LiveSource as LiveSource,
    open_live_source as open_live_source,
    parse_head_tracker as parse_head_tracker,
    scene_lines as scene_lines,
)
from ._shop import (
    OpenTrackSender as OpenTrackSender,
    ShopTimeline as ShopTimeline,
    write_head_track as write_head_track,
)
