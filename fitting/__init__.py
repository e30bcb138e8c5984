"""Calibration: fit share ratios (and timing) to measured eye/head/torso angles.

Light on import: ``import gazeshare.importers`` does not load JAX; the
fitting API below is loaded on first access (``gazeshare.fitting.fit_share``).

- :func:`calibrate` the whole job (load, fit shares, fit timing); the CLI's core
- :func:`fit_share` share parameters per pooled / subject / group, partial pooling
- :func:`fit_timing` transition timing from recordings
- :func:`validate_against_paper` the validation table
- :func:`write_calibration` parameter files, tables, report, figures (all or nothing)
- :func:`load_measurements`, :func:`check_table`, :func:`settled_endpoints` tables

See docs/calibration.md.
"""

# name -> private module that defines it
_LAZY = {
    "calibrate": "._api",
    "Calibration": "._api",
    "default_cohort": "._api",
    "load_measurements": "._api",
    "DEFAULT_COHORT": "._api",
    "fit_share": "._share_fit",
    "FitResult": "._share_fit",
    "MAX_BOOTSTRAP": "._share_fit",
    "PARAM_LABELS": "._layout",
    "PARAMETERS": "._layout",
    "build_units": "._units",
    "fit_timing": "._timing",
    "TimingResult": "._timing",
    "TimingOptions": "._timing",
    "TIMING_FIELDS": "._timing",
    "validate_against_paper": "._validate",
    "VALIDATION_COLUMNS": "._validate",
    "write_calibration": "._output",
    "group_table": "._output",
    "check_table": "._tables",
    "read_table": "._tables",
    "settled_endpoints": "._tables",
    "TableInfo": "._tables",
    "AGE_BANDS": "._tables",
    "quality_filter": "._tables",
    "QUALITY_FLAGS": "._tables",
    "EXCLUDE_FLAGS": "._tables",
    "EMPTY_COLUMNS_NOTE": "._tables",
    "SolverOptions": "._solver",
    "CHANNELS": "._solver",
    "PAPER_THETA": "._layout",
    "DEFAULT_STARTS": "._solver",
    "solve_units": "._solver",
    "solve_devices": "._compile",
}

__all__ = sorted(_LAZY)


def __getattr__(name):
    module = _LAZY.get(name)
    if module is None:
        raise AttributeError(f"module 'gazeshare.fitting' has no attribute {name!r}")
    import importlib

    return getattr(importlib.import_module(module, __name__), name)


def __dir__():
    return sorted(list(globals()) + list(_LAZY))
