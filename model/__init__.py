"""The share model, the transition model and the parameter container.

Importing ``gazeshare.model`` never imports JAX: the exact numpy functions and
the parameter container are available at once; the smooth JAX functions are
loaded on first access (``gazeshare.model.smooth_share_angles`` ...).
"""

import sys as _sys

from gazeshare.errors import InputError as InputError
from ._params import (
    CONVERSATION_STATES as CONVERSATION_STATES,
    IMPORTANCE_SCALE as IMPORTANCE_SCALE,
    AttentionParams as AttentionParams,
    BlinkRates as BlinkRates,
    EyeParams as EyeParams,
    FaceScan as FaceScan,
    Params as Params,
    ShareParams as ShareParams,
    StateAttention as StateAttention,
    TransitionParams as TransitionParams,
    paper_params as paper_params,
)
from ._channels import (
    MAX_ANGLE_DEG as MAX_ANGLE_DEG,
    CHANNELS as CHANNELS,
    N_CHANNELS as N_CHANNELS,
    PITCH_CHANNELS as PITCH_CHANNELS,
    YAW_CHANNELS as YAW_CHANNELS,
    channel_index as channel_index,
    joint_of as joint_of,
    stack_channels as stack_channels,
)
from ._share import (
    ShareAngles as ShareAngles,
    exact_split as exact_split,
    ShareRatios as ShareRatios,
    importance_scale as importance_scale,
    model_split as model_split,
    root_yaw_deg as root_yaw_deg,
    share_angles as share_angles,
    share_ratios as share_ratios,
)
from ._eye_range import exact_ops as eye_range_exact_ops
from ._transition_np import (
    SegmentState as SegmentState,
    Trajectory as Trajectory,
    TransitionSegment as TransitionSegment,
    attention_delay_s_np as attention_delay_s_np,
    retarget_np as retarget_np,
    segment_state_np as segment_state_np,
    segment_trajectory_np as segment_trajectory_np,
    transition_segment_np as transition_segment_np,
    transition_trajectories_np as transition_trajectories_np,
)

if "jax" in _sys.modules:  # Params are JAX pytrees once JAX is in the process
    from . import _pytree  # noqa: F401  (never imports JAX itself: the runtime is numpy-only)

# name -> module that defines it; these modules import JAX.
_LAZY = {
    "smooth_share_angles": "._smooth",
    "smooth_share_ratios": "._smooth",
    "ShareRaw": "._smooth",
    "share_to_raw": "._smooth",
    "share_from_raw": "._smooth",
    # parameter files (numpy + json only; lazy to keep ``import gazeshare.model`` fast)
    "save_params": "._paramfile",
    "load_params": "._paramfile",
    "ParamFile": "._paramfile",
    "params_to_dict": "._paramfile",
    "params_from_dict": "._paramfile",
    "dumps_params": "._paramfile",
    "make_provenance": "._paramfile",
    "file_record": "._paramfile",
    "params_json_schema": "._schema",
    # the BVH format, read and written (numpy only): write_bvh(path, BvhSkeleton([...]),
    # frames, dt), read_bvh_motion(path, max_bytes=N) -> BvhMotion
    "BvhJoint": "._bvh",
    "BvhSkeleton": "._bvh",
    "BvhMotion": "._bvh",
    "bvh_text": "._bvh",
    "write_bvh": "._bvh",
    "motion_header": "._bvh",
    "read_bvh_motion": "._bvh",
    "smooth_error_bound_deg": "._smooth",
    # the transition model in JAX (the numpy twin is imported above)
    "transition_trajectories": "._transition",
    "transition_segment": "._transition",
    "segment_trajectory": "._transition",
    "segment_state": "._transition",
    "retarget": "._transition",
    "attention_delay_s": "._transition",
    "transition_figure": "._transition_figure",
}


def __getattr__(name):
    module = _LAZY.get(name)
    if module is None:
        raise AttributeError(f"module 'gazeshare.model' has no attribute {name!r}")
    import importlib

    return getattr(importlib.import_module(module, __name__), name)
