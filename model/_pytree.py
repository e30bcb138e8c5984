"""Register the parameter dataclasses as JAX pytrees (imported by the JAX modules only).

Every numeric field of the share, transition and attention parameters is a leaf;
``AttentionParams.states`` is a dict of ``StateAttention`` (dicts are pytrees). The eye
parameters are static metadata (no solver fits them). Registration happens once, on import.
"""

from __future__ import annotations

import dataclasses

import jax

from ._params import (
    AttentionParams,
    BlinkRates,
    EyeParams,
    FaceScan,
    Params,
    ShareParams,
    StateAttention,
    TransitionParams,
)

_CLASSES = (ShareParams, TransitionParams, StateAttention, AttentionParams, Params)
# the eyes are not fitted by the solvers: their fields are static (hashable) metadata
_STATIC = (BlinkRates, FaceScan, EyeParams)


def _register(cls, static=False):
    # a string field (the share model's name) is static: it selects code, not a value
    fields = dataclasses.fields(cls)
    meta = [f.name for f in fields if static or f.type in ("str", str)]
    data = [f.name for f in fields if f.name not in meta]
    jax.tree_util.register_dataclass(cls, data_fields=data, meta_fields=meta)


for _cls in _CLASSES + _STATIC:
    try:
        _register(_cls, static=_cls in _STATIC)
    except ValueError:  # already registered (module reloaded)
        pass
