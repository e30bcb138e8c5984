"""The paper's fig. 7: A(t), B(t), H(t), E(t) of a large attention shift, from the code.

Uses the numpy twin (no JAX) and imports matplotlib inside the functions, so importing
``gazeshare.model`` stays light. :func:`plot_transition` draws on any Axes (the calibration
report can overlay measured trajectories).
"""

from __future__ import annotations

import numpy as np

from ._figures import pyplot, save_png
from ._transition_np import segment_state_np, split_params, transition_segment_np

_COLOURS = {"eye": "tab:blue", "head": "tab:orange", "torso": "tab:green", "root": "tab:gray",
            "gaze": "black", "target": "tab:red"}


def plot_transition(ax, params=None, *, yaw_deg=90.0, pitch_deg=0.0, onset_s=0.1,
                    seconds=1.4, velocity_ax=None):
    """Draw A(t), gaze, B(t), H(t), E(t) (and the root when it moves) on a matplotlib Axes."""
    _, tp = split_params(params)
    t = np.linspace(0.0, seconds, 1401)
    seg = transition_segment_np(yaw_deg, pitch_deg, params, onset_s=onset_s)
    state = segment_state_np(seg, t)
    pose, vel = state.pose, state.velocity
    gaze = pose.eye_yaw_deg + pose.head_yaw_deg + pose.torso_yaw_deg + pose.root_yaw_deg
    attention = np.where(t >= onset_s, yaw_deg, 0.0)
    ax.plot(t, attention, color=_COLOURS["target"], linestyle=":", label="A(t) attention")
    ax.plot(t, gaze, color=_COLOURS["gaze"], linewidth=1.0, label="gaze E+H+B(+R)")
    parts = [("torso", "B(t) torso"), ("head", "H(t) head"), ("eye", "E(t) eye")]
    if np.any(np.abs(pose.root_yaw_deg) > 1e-9):
        parts.insert(0, ("root", "R(t) root"))
    for part, label in parts:
        ax.plot(t, getattr(pose, f"{part}_yaw_deg"), color=_COLOURS[part], label=label)
        if velocity_ax is not None:
            velocity_ax.plot(t, getattr(vel, f"{part}_yaw_deg"), color=_COLOURS[part], label=part)
    e_max = float(np.asarray(tp.eye_max_deg))
    ax.axhline(e_max, color=_COLOURS["eye"], linewidth=0.7, linestyle="--")
    ax.annotate("E_max", (0.01 * seconds, e_max), ha="left", va="bottom", color=_COLOURS["eye"],
                fontsize=9)
    for part, name in (("head", "H_Th"), ("torso", "B_Ta")):
        final = float(getattr(pose, f"{part}_yaw_deg")[-1])
        ax.axhline(final, color=_COLOURS[part], linewidth=0.7, linestyle="--")
        ax.annotate(name, (0.01 * seconds, final), ha="left", va="bottom", color=_COLOURS[part],
                    fontsize=9)
    for part, c in (("eye", 0), ("head", 2), ("torso", 4)):
        start = float(np.asarray(seg.start_s)[c])
        ax.axvline(start, color=_COLOURS[part], linewidth=0.6, alpha=0.5, zorder=0,
                   label="movement start (thin, joint colour)" if part == "eye" else None)
    if velocity_ax is None:  # below, the velocity panel shares and labels the time axis
        ax.set_xlabel("time (s)")
    ax.set_ylabel("yaw (deg)")
    ax.set_xlim(0.0, seconds)
    ax.grid(alpha=0.3)
    if velocity_ax is not None:
        velocity_ax.set_xlabel("time (s)")
        velocity_ax.set_ylabel("yaw velocity (deg/s)")
        velocity_ax.set_xlim(0.0, seconds)
        velocity_ax.grid(alpha=0.3)
    return ax


def transition_figure(path, params=None, *, yaw_deg=90.0, pitch_deg=0.0):
    """Write fig. 7 (a ``yaw_deg`` shift: angles, and velocities below) as a PNG; returns path."""
    plt = pyplot()
    fig, (ax, ax_v) = plt.subplots(
        2, 1, figsize=(9.0, 6.5), sharex=True, constrained_layout=True,
        gridspec_kw={"height_ratios": [2.2, 1.0]},
    )
    plot_transition(ax, params, yaw_deg=yaw_deg, pitch_deg=pitch_deg, velocity_ax=ax_v)
    ax.set_title(f"fig. 7: eye, head and torso during a {yaw_deg:g} deg attention shift")
    for a in (ax, ax_v):  # right of the panels, where they cover no curve
        a.legend(fontsize=9, loc="upper left", bbox_to_anchor=(1.02, 1.0), borderaxespad=0.0,
                 frameon=False)
    return save_png(fig, path)
