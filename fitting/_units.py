"""The units of a share fit: the trials of each subject, group or the pooled cohort, padded.

:func:`build_units` groups a checked endpoint table into a :class:`UnitData` (frozen):
arrays with a leading unit axis, trials padded to a shape bucket (:func:`bucket`) so fits
of similar sizes run one compiled solver. Padding and missing samples are NaN in ``obs``.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np
import pandas as pd

from gazeshare.model import CHANNELS, N_CHANNELS, PITCH_CHANNELS, YAW_CHANNELS, channel_index

from . import _layout as L
from ._layout import N_PARAMS
from ._starts import START_COLUMNS

_BUCKETS = (8, 16, 32, 48, 64, 96, 128, 160, 192, 224, 256, 320, 384, 448, 512, 640, 768, 1024,
            1536, 2048, 3072, 4096)


def bucket(n):
    """The padded trial count of a unit with ``n`` trials (a shape bucket)."""
    for b in _BUCKETS:
        if n <= b:
            return b
    return int(np.ceil(n / 2048) * 2048)


@dataclass(frozen=True)
class UnitData:
    """Trials of each unit, padded: arrays with leading axis = unit."""

    ids: list
    yaw: np.ndarray  # (U, N)
    pitch: np.ndarray
    importance: np.ndarray
    obs: np.ndarray  # (U, N, 7) NaN where missing
    n_trials: np.ndarray  # (U,)
    group: list  # group of each unit ("" for pooled/group units)
    subjects: list  # subjects in each unit
    fold: bool = False  # no torso columns: head is head + torso
    pad_units: int = 0  # pad the unit axis to at least this (compile reuse)
    starts: np.ndarray | None = None  # (U, N, 3) START_COLUMNS at onset, 0 where unrecorded

    @property
    def start_array(self) -> np.ndarray:
        """(U, N, 3) each trial's start (eye-in-head yaw, pitch, head-on-torso yaw), deg:
        0 (rest) where the table records none."""
        if self.starts is None:
            return np.zeros(self.yaw.shape + (len(START_COLUMNS),))
        return self.starts

    def subset(self, idx) -> "UnitData":
        """The units ``idx`` (positions, repeats allowed), with the same padding."""
        pick = lambda lst: [lst[i] for i in idx]  # noqa: E731
        return dataclasses.replace(self, ids=pick(self.ids), yaw=self.yaw[idx],
                                   pitch=self.pitch[idx], importance=self.importance[idx],
                                   obs=self.obs[idx], n_trials=np.asarray(self.n_trials)[idx],
                                   group=pick(self.group), subjects=pick(self.subjects),
                                   starts=None if self.starts is None else self.starts[idx])

    def masked(self, keep) -> "UnitData":
        """These units with only the trials ``keep`` (U, N) bool measured: the others
        count as missing (a training part of a cross-validation)."""
        obs = np.where(np.asarray(keep, dtype=bool)[..., None], self.obs, np.nan)
        return dataclasses.replace(self, obs=obs)

    @property
    def valid(self):
        return np.isfinite(self.obs)

    @property
    def measured_trials(self):
        """``(yaw, pitch)``, each (U, N) bool: the trials with a yaw (pitch) channel
        measured, padding excluded."""
        valid = self.valid
        trial = np.arange(valid.shape[1])[None, :] < np.asarray(self.n_trials)[:, None]
        yaw = channel_index(*YAW_CHANNELS)
        pitch = channel_index(*PITCH_CHANNELS)
        return valid[..., yaw].any(-1) & trial, valid[..., pitch].any(-1) & trial

    def axis(self, name):
        """``(|angle|, measured)``, each (U, N): the target angle of axis ``name`` ("yaw"
        or "pitch") and the trials with a channel of that axis measured."""
        yaw_ok, pitch_ok = self.measured_trials
        return (np.abs(self.yaw), yaw_ok) if name == "yaw" else (np.abs(self.pitch), pitch_ok)

    def trials_beside(self, value):
        """``(below, above)``, each (U, P) int: the measured trials whose |yaw| (for b1-b4)
        or |pitch| (c1, c2) lies below / above each breakpoint of ``value`` (U, P); 0 for
        the weights."""
        below = np.zeros((len(self.ids), N_PARAMS), dtype=int)
        above = np.zeros((len(self.ids), N_PARAMS), dtype=int)
        for k in np.flatnonzero(L.IS_BREAKPOINT):
            a, ok = self.axis(L.AXIS[k])
            v = np.asarray(value, dtype=float)[:, k][:, None]
            below[:, k] = ((a < v) & ok).sum(axis=1)
            above[:, k] = ((a > v) & ok).sum(axis=1)
        return below, above


def build_units(endpoints: pd.DataFrame, by: str, pad_trials: int | None = None, *,
                fold: bool = False, pad_units: int = 0) -> UnitData:
    """Group a checked endpoint table into padded units (pooled / subject / group).

    ``pad_trials``: at least this many trials per unit; ``fold``: the table has no torso
    columns (its head is head + torso); ``pad_units``: the solves pad the unit axis to at
    least this many units (compile reuse)."""
    if by not in ("pooled", "subject", "group"):
        raise ValueError(f"by must be 'pooled', 'subject' or 'group', got {by!r}")
    df = endpoints
    if by == "pooled":
        keys = np.zeros(len(df), dtype=np.int64)
        ids = ["pooled"]
    else:
        col = df[by].astype(str).to_numpy()
        ids = list(pd.unique(col))
        keys = pd.Categorical(col, categories=ids).codes.astype(np.int64)
    order = np.argsort(keys, kind="stable")
    keys_s = keys[order]
    counts = np.bincount(keys_s, minlength=len(ids))
    n = bucket(int(counts.max()))
    if pad_trials is not None:
        n = max(n, int(pad_trials))
    u_count = len(ids)
    pos = np.arange(len(order)) - np.repeat(np.cumsum(counts) - counts, counts)
    yaw = np.zeros((u_count, n))
    pitch = np.zeros((u_count, n))
    imp = np.ones((u_count, n))
    obs = np.full((u_count, n, N_CHANNELS), np.nan)
    yaw[keys_s, pos] = df["target_yaw_deg"].to_numpy()[order]
    pitch[keys_s, pos] = df["target_pitch_deg"].to_numpy()[order]
    imp[keys_s, pos] = df["importance_scale"].to_numpy()[order]
    obs[keys_s, pos] = df[list(CHANNELS)].to_numpy(dtype=float)[order]
    starts = None
    if any(c in df.columns for c in START_COLUMNS):
        starts = np.zeros((u_count, n, len(START_COLUMNS)))
        cols = [pd.to_numeric(df[c], errors="coerce").to_numpy(dtype=float) if c in df.columns
                else np.zeros(len(df)) for c in START_COLUMNS]
        starts[keys_s, pos] = np.nan_to_num(np.stack(cols, axis=-1))[order]
    subj = df["subject"].astype(str).to_numpy()
    grp = df["group"].astype(str).to_numpy()
    subjects = [list(pd.unique(subj[keys == u])) for u in range(u_count)]
    if by == "subject":
        group = [str(grp[keys == u][0]) for u in range(u_count)]
    elif by == "group":
        group = list(ids)
    else:
        group = [""]
    return UnitData(ids=ids, yaw=yaw, pitch=pitch, importance=imp, obs=obs,
                    n_trials=counts, group=group, subjects=subjects, fold=bool(fold),
                    pad_units=int(pad_units or 0), starts=starts)

