"""Register the parameter dataclasses as JAX pytrees (imported by the JAX modules only).

Every numeric field is a leaf; ``AttentionParams.states`` is a dict of
``StateAttention`` (dicts are pytrees). Registration happens once, on import.
"""

from __future__ import annotations

import dataclasses

import jax

from ._params import AttentionParams, Params, ShareParams, StateAttention, TransitionParams

_CLASSES = (ShareParams, TransitionParams, StateAttention, AttentionParams, Params)


def _register(cls):
    # a string field (the share model's name) is static: it selects code, not a value
    fields = dataclasses.fields(cls)
    meta = [f.name for f in fields if f.type in ("str", str)]
    data = [f.name for f in fields if f.name not in meta]
    jax.tree_util.register_dataclass(cls, data_fields=data, meta_fields=meta)


for _cls in _CLASSES:
    try:
        _register(_cls)
    except ValueError:  # already registered (module reloaded)
        pass
