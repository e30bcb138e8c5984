"""The paper's fig. 5 and fig. 6: eye/head/torso components against the attention angle.

matplotlib is imported inside the functions, so importing ``gazeshare.model``
stays light. The calibration report reuses :func:`plot_share_curves` with
measured points on top.
"""

from __future__ import annotations

import numpy as np

from ._share import _share_params as _share
from ._share import share_angles

_COLOURS = {"eye": "tab:blue", "head": "tab:orange", "torso": "tab:green", "root": "tab:gray"}


def pyplot():
    """``matplotlib.pyplot`` on the Agg backend (unless one was chosen), imported on first use."""
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

    return plt


def save_png(fig, path):
    """Write ``fig`` to ``path`` as a PNG atomically, close it and return ``path``."""
    from gazeshare._io import atomic_path

    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=110, format="png")
    pyplot().close(fig)
    return path


def plot_share_curves(ax, params=None, *, axis="yaw", label_suffix="", linestyle="-", max_deg=None):
    """Draw eye/head/torso (and root, yaw only) components on a matplotlib Axes."""
    p = _share(params)
    if axis not in ("yaw", "pitch"):
        raise ValueError(f"axis must be 'yaw' or 'pitch', got {axis!r}")
    top = max_deg if max_deg is not None else (180.0 if axis == "yaw" else 60.0)
    angle = np.linspace(0.0, top, 721)
    a = share_angles(angle, 0.0, p) if axis == "yaw" else share_angles(0.0, angle, p)
    parts = ["eye", "head", "torso"] + (["root"] if axis == "yaw" else [])
    for part in parts:
        values = getattr(a, f"{part}_{axis}_deg")
        if part == "torso" and axis == "pitch" and not np.any(np.abs(values) > 1e-9):
            continue
        ax.plot(angle, values, linestyle, color=_COLOURS[part], label=f"{part}{label_suffix}")
    breakpoints = p.yaw_breakpoints_deg if axis == "yaw" else p.pitch_breakpoints_deg
    for i, b in enumerate(breakpoints):
        ax.axvline(float(b), color="0.8", linewidth=0.8, zorder=0,
                   label=f"breakpoints{label_suffix}" if i == 0 else None)
    ax.set_xlabel(f"attention direction |A_{'x' if axis == 'yaw' else 'y'}| (deg)")
    ax.set_ylabel(f"component {axis} (deg)")
    ax.set_xlim(0.0, top)
    ax.grid(alpha=0.3)
    return ax


def share_curves_figure(path, params=None, *, compare_paper=False, title=None):
    """Write a PNG with fig. 5 (yaw) and fig. 6 (pitch) side by side; returns the path.

    ``compare_paper`` overlays the paper's curves (dashed) under ``params``.
    """
    plt = pyplot()
    fig, (ax_yaw, ax_pitch) = plt.subplots(1, 2, figsize=(11, 5.0), constrained_layout=True)
    if compare_paper and params is not None:
        plot_share_curves(ax_yaw, None, axis="yaw", label_suffix=" (paper)", linestyle="--")
        plot_share_curves(ax_pitch, None, axis="pitch", label_suffix=" (paper)", linestyle="--")
    plot_share_curves(ax_yaw, params, axis="yaw")
    plot_share_curves(ax_pitch, params, axis="pitch")
    p = _share(params)
    ax_yaw.set_title(
        "fig. 5: horizontal components"
        + ("" if params is None else f" (alpha={float(p.alpha):.2f}, beta={float(p.beta):.2f})")
    )
    ax_pitch.set_title("fig. 6: vertical components")
    # one legend for both panels, below them: inside, it covered the curves
    fig.legend(*ax_yaw.get_legend_handles_labels(), loc="outside lower center",
               ncol=5, fontsize=9,
               frameon=False)
    if title:
        fig.suptitle(title)
    return save_png(fig, path)


def share_axis_figure(path, params=None, *, axis="yaw", compare_paper=False):
    """One axis alone: fig. 5 (``axis="yaw"``) or fig. 6 (``axis="pitch"``) as a PNG."""
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(7.5, 4.2), constrained_layout=True)
    if compare_paper and params is not None:
        plot_share_curves(ax, None, axis=axis, label_suffix=" (paper)", linestyle="--")
    plot_share_curves(ax, params, axis=axis)
    number = 5 if axis == "yaw" else 6
    ax.set_title(f"fig. {number}: {'horizontal' if axis == 'yaw' else 'vertical'} components")
    _legend_outside(ax)
    return save_png(fig, path)


def _legend_outside(ax):
    """The legend right of the panel, where it covers no curve (constrained layout makes
    room for it)."""
    ax.legend(fontsize=9, loc="upper left", bbox_to_anchor=(1.02, 1.0), borderaxespad=0.0,
              frameon=False)
