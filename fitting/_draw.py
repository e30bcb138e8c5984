"""Drawing the calibration report's figures from plain data (numpy arrays, strings).

:mod:`gazeshare.fitting._report` turns a fit into one *payload* per figure (a dict of
arrays and labels, see its ``_*_data`` functions); :func:`render` draws a payload on
a matplotlib Figure (Agg canvas, no pyplot, fixed margins) and :func:`png_bytes`
encodes it. This module imports neither JAX nor pandas, so a ``render`` callable
(:func:`gazeshare.fitting._report.render_figures`) can draw the figures in another process
while the fit goes on (``gazeshare calibrate``'s figure worker does); the same code draws
them in-process, so the PNG files are the same either way.
"""

from __future__ import annotations

import io

import numpy as np

_JOINT_COLOURS = {"eye": "tab:blue", "head": "tab:orange", "torso": "tab:green",
                  "root": "tab:purple"}
_OTHER = "0.72"
_PAPER_STYLE = dict(color="k", ls="--", lw=1.0)
_AXIS_LABELS = ("b1 (deg)", "b2 (deg)", "b3 (deg)", "b4 (deg)", "c1 (deg)", "c2 (deg)",
                "alpha (0-1)", "beta (0-1)")
_TITLES = ("b1: eye share falls", "b2: eye share 0", "b3: torso joins", "b4: root turns",
           "c1: pitch share falls", "c2: pitch share 0", "alpha: eye weight",
           "beta: head weight")
WIDTH_IN = 9.0
"""Every figure is drawn at its print size, this wide (a landscape page inside its margins),
so that its text is at least :data:`FONT_PT` printed."""
FONT_PT = 9
_TITLE_PT = 10
_DPI = 150
_TITLE_Y = 1.0
"""Titles sit just above their panel (where matplotlib's automatic placement puts them
when, as here, no tick labels are at the top); a fixed position spares the automatic
placement, which measures every tick label of the panel at each draw (a fifth of the
figures' drawing time)."""


def preload() -> None:
    """Import the parts of matplotlib the figures use (a figure worker does this while
    the fit runs)."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg  # noqa: F401
    from matplotlib.figure import Figure  # noqa: F401
    from matplotlib.lines import Line2D  # noqa: F401


def share_grid(n_panels):
    """(rows, columns) of a share figure with ``n_panels`` channels: two columns."""
    cols = max(min(n_panels, 2), 1)
    return (n_panels + cols - 1) // cols, cols


def share_size(n_panels):
    """Figure size (inches) of a share figure with ``n_panels`` channels."""
    rows = share_grid(n_panels)[0]
    return (WIDTH_IN, 2.6 * rows + _VGAP_IN * (rows - 1) + 1.15)


_SHARE_LEGEND_IN = 2.1
_VGAP_IN = 1.0
"""Inches between rows of panels: the upper row's x labels and the lower row's titles."""
_GRID_SIZE = (WIDTH_IN, 6.4)
"""The 2 x 4 small multiples (one parameter per panel), their legend below."""
_GRID_BOTTOM_IN = 1.55

LAYOUTS = {"share": ((2, 2, share_size(4), _SHARE_LEGEND_IN),
                     (2, 2, share_size(3), _SHARE_LEGEND_IN)),
           "residuals": ((2, 4, (WIDTH_IN, 5.8), 0.0),),
           "breakpoints": ((2, 4, _GRID_SIZE, 0.0, _GRID_BOTTOM_IN),),
           "groups": ((2, 4, _GRID_SIZE, 0.0, _GRID_BOTTOM_IN),),
           "timecourse": ((1, 2, (WIDTH_IN, 3.8), 1.8),)}
"""The figure layouts (rows, columns, size, legend space) each kind draws on."""

_READY: dict = {}
"""Layout -> empty figures built ahead (:func:`prebuild`), taken by :func:`_figure`."""


def prebuild(kinds) -> None:
    """Build one empty figure (axes, margins) of each layout the ``kinds`` draw on, so
    that drawing them later skips that part (a figure worker does this while it waits
    for the fit). A figure built ahead is the one :func:`_figure` would build: the
    same calls in the same order, so the PNG is the same."""
    for kind in kinds:
        for layout in LAYOUTS.get(kind, ()):
            fig, axes = _new_figure(*layout)
            for ax in axes.flat:
                # a tick is made when an axis is first drawn with it, and making one costs
                # about as much as drawing it: made ahead, the draw reuses them (a tick left
                # over is not drawn)
                ax.xaxis.get_major_ticks(_TICKS_AHEAD)
                ax.yaxis.get_major_ticks(_TICKS_AHEAD)
            _READY.setdefault(layout, []).append((fig, axes))


_TICKS_AHEAD = 9
"""Ticks made ahead per axis: about as many as matplotlib's default locator draws on these
panels (a draw that needs more makes them then)."""


def _figure(rows, cols, size, right, bottom=0.75):
    """A matplotlib Figure on the Agg canvas (no pyplot) with fixed margins; ``right`` and
    ``bottom``: inches kept free for the figure legend (one built ahead, if any)."""
    ready = _READY.get((rows, cols, tuple(size), right, bottom))
    if ready is None and bottom == 0.75:
        ready = _READY.get((rows, cols, tuple(size), right))
    if ready:
        return ready.pop()
    return _new_figure(rows, cols, size, right, bottom)


def _new_figure(rows, cols, size, right, bottom=0.75):
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=size, dpi=_DPI)
    FigureCanvasAgg(fig)
    axes = fig.subplots(rows, cols, squeeze=False)
    for ax in axes.flat:
        ax.tick_params(labelsize=FONT_PT)
    w, h = size
    gap = 1.0 if cols > 2 else 0.85  # inches between panels: tick labels and the y label
    panel_w = (w - 0.85 - right - gap * (cols - 1)) / cols
    panel_h = (h - bottom - 0.4 - _VGAP_IN * (rows - 1)) / rows
    fig.subplots_adjust(left=0.7 / w, right=1.0 - (right + 0.15) / w, bottom=bottom / h,
                        top=1.0 - 0.4 / h, wspace=gap / panel_w if cols > 1 else 0.2,
                        hspace=_VGAP_IN / panel_h if rows > 1 else 0.2)
    return fig, axes


def png_bytes(fig) -> bytes:
    """The figure as PNG file contents."""
    buf = io.BytesIO()
    fig.savefig(buf, dpi=_DPI, format="png", pil_kwargs={"compress_level": 3})
    return buf.getvalue()


def _legend(fig, handles, title=None):
    """The figure's legend at its right, outside every panel."""
    fig.legend(handles=handles, loc="upper right", bbox_to_anchor=(0.995, 0.97),
               fontsize=FONT_PT, title=title, title_fontsize=FONT_PT, frameon=False)


def _legend_below(fig, handles, title=None):
    """The figure's legend under its panels, outside every panel."""
    fig.legend(handles=handles, loc="lower center", bbox_to_anchor=(0.5, 0.005),
               ncol=min(len(handles), 4), fontsize=FONT_PT, title=title,
               title_fontsize=FONT_PT, frameon=False)


def _unit_handles(legend, marker=".", line=True):
    """Legend entries of the coloured units and, if any, the grey rest.

    ``legend``: ``{"units": [(label, colour)], "n_other": int, "word": "subject"}``."""
    from matplotlib.lines import Line2D

    hs = [Line2D([], [], color=c, marker=marker, ms=6, ls="-" if line else "none", lw=1.2,
                 label=label) for label, c in legend["units"]]
    if legend["n_other"] > 0:
        hs.append(Line2D([], [], color=_OTHER, marker=marker, ms=6, ls="none",
                         label=f"other {legend['word']}s ({legend['n_other']})"))
    return hs


def _paper_handle(label="paper's model"):
    from matplotlib.lines import Line2D

    return Line2D([], [], label=label, **_PAPER_STYLE)


def _not_measured(ax):
    ax.text(0.5, 0.5, "not measured\nin this table", ha="center", va="center",
            transform=ax.transAxes, color="0.4", fontsize=FONT_PT)


def _flush(y):
    """A curve with its float residue (|y| < 1e-9 deg, as a share the model leaves at zero
    comes out of a difference of angles) set to zero: drawn raw, a panel whose curves are
    all zero autoscaled to +-4e-15 deg and drew that residue as spikes."""
    y = np.asarray(y, dtype=float)
    return np.where(np.abs(y) < 1e-9, 0.0, y)


def _share(d):
    """``share_yaw.png`` / ``share_pitch.png``."""
    rows, cols = share_grid(len(d["panels"]))
    rows, cols = (2, 2) if len(d["panels"]) in (3, 4) else (rows, cols)
    fig, axes = _figure(rows, cols, d["size"], right=_SHARE_LEGEND_IN)
    grid, axis = d["grid"], d["axis"]
    for ax in axes.flat[len(d["panels"]):]:
        ax.axis("off")
    for ax, p in zip(axes.flat, d["panels"]):
        if not p["measured"]:
            _not_measured(ax)
        # the measured points go over the fitted lines (beneath, the lines hid them where the
        # fit follows the data, as on the head and torso panels): small, half transparent
        for col, y in p["lines"]:
            ax.plot(grid, _flush(y), "-", lw=1.1, color=col, alpha=0.85, zorder=2)
        ax.plot(grid, _flush(p["paper"]), zorder=3, **_PAPER_STYLE)
        for col, xs, ys, coloured in p["points"]:
            # over the lines, large and nearly opaque, with a white rim that parts them
            ax.plot(xs, ys, "o", ms=4.0 if coloured else 2.5, alpha=0.85 if coloured else 0.5,
                    color=col, mec="white" if coloured else "none", mew=0.4,
                    zorder=5 if coloured else 4)
        ax.set_title(p["name"], fontsize=_TITLE_PT, y=_TITLE_Y)
        ax.set_xlabel(f"target {axis} (deg)", fontsize=FONT_PT)
        ax.set_ylabel(f"{p['name']} (deg)", fontsize=FONT_PT)
        ax.grid(alpha=0.3)
    _legend(fig, _unit_handles(d["legend"]) + [_paper_handle()],
            title=f"{d['legend']['word']}: dots measured\n(offsets removed),\nline fitted")
    return fig


def _residuals(d):
    """``residuals.png``."""
    from matplotlib.lines import Line2D

    fig, axes = _figure(2, 4, (WIDTH_IN, 5.8), right=0.0)
    for k, p in enumerate(d["panels"]):
        ax = axes.flat[k]
        for col, xs, ys, coloured in p["points"]:
            ax.plot(xs, ys, "o", ms=2.5 if coloured else 1.8, alpha=0.7 if coloured else 0.4,
                    color=col, mec="none", zorder=2 if coloured else 1)
        ax.axhline(0, color="k", lw=0.8)
        ax.set_title(p["name"], fontsize=_TITLE_PT, y=_TITLE_Y)
        ax.set_xlabel(f"target {p['axis']} (deg)", fontsize=FONT_PT)
        ax.set_ylabel("measured - fit (deg)", fontsize=FONT_PT)
        ax.grid(alpha=0.3)
        if p["ylim"] is not None:
            ax.set_ylim(*p["ylim"])
        else:
            _not_measured(ax)
    legend_ax = axes.flat[-1]
    legend_ax.axis("off")
    hs = _unit_handles(d["legend"], line=False)
    hs.append(Line2D([], [], color="k", lw=0.8, label="zero"))
    legend_ax.legend(handles=hs, loc="center", fontsize=FONT_PT, frameon=False,
                     title=f"{d['legend']['word']}: dots are\nmeasured - fitted,\n"
                     "offsets removed", title_fontsize=FONT_PT)
    return fig


def _style_parameter_axis(ax, k, names, paper):
    """One parameter per panel: the paper's value dashed, one tick per group, y unit."""
    ax.axhline(paper, **_PAPER_STYLE)
    ax.set_xticks(range(len(names)))
    ax.set_xticklabels(names, rotation=30 if len(names) > 2 else 0, fontsize=FONT_PT)
    ax.set_xlim(-0.6, len(names) - 0.4)
    ax.set_title(_TITLES[k], fontsize=FONT_PT, y=_TITLE_Y)
    ax.set_ylabel(_AXIS_LABELS[k], fontsize=FONT_PT)
    ax.set_xlabel("group", fontsize=FONT_PT)
    ax.grid(alpha=0.3)


def _breakpoints(d):
    """``breakpoints.png``: per-subject estimates by group."""
    from matplotlib.lines import Line2D

    fig, axes = _figure(2, 4, _GRID_SIZE, right=0.0, bottom=_GRID_BOTTOM_IN)
    x, col, theta, identified = d["x"], d["colours"], d["theta"], d["identified"]
    any_prior = False
    for k, ax in enumerate(axes.flat):
        ident = identified[:, k]
        # one artist for the bars and one for the points of each panel (cheap to draw)
        # the file's interval (profile likelihood: not always symmetric)
        lo, hi = d["ci_low"][:, k], d["ci_high"][:, k]
        ax.vlines(x[ident], lo[ident], hi[ident], colors=list(col[ident]), lw=0.8)
        ax.scatter(x[ident], theta[ident, k], s=14, c=list(col[ident]), zorder=3)
        if (~ident).any():
            any_prior = True
            ax.plot(x[~ident], theta[~ident, k], "o", ms=4, mfc="none", mec="0.35", mew=0.8)
        _style_parameter_axis(ax, k, d["names"], d["paper"][k])
    hs = _unit_handles(d["legend"], marker="o", line=False)
    hs.append(Line2D([], [], color="0.3", marker="o", ms=4, ls="-", lw=0.8,
                     label="estimate, 95% interval"))
    if any_prior:
        hs.append(Line2D([], [], color="0.35", marker="o", mfc="none", ms=4, ls="none",
                         label="not identified\n(held, or no interval)"))
    hs.append(_paper_handle("paper's value"))
    _legend_below(fig, hs)
    return fig


def _groups(d):
    """``groups.png``: group estimates with their intervals."""
    from matplotlib.lines import Line2D

    fig, axes = _figure(2, 4, _GRID_SIZE, right=0.0, bottom=_GRID_BOTTOM_IN)
    no_ci = False
    for k, ax in enumerate(axes.flat):
        gx, y, lo, hi = d["panels"][k]
        ci = np.isfinite(lo) & np.isfinite(hi)
        ax.vlines(gx[ci], lo[ci], hi[ci], colors="tab:blue", lw=1.0)
        ax.plot(gx[ci], y[ci], "s", ms=5, color="tab:blue", zorder=3)
        if (~ci).any():
            no_ci = True
            ax.plot(gx[~ci], y[~ci], "s", ms=5, mfc="none", mec="tab:blue", zorder=3)
        _style_parameter_axis(ax, k, d["names"], d["paper"][k])
    hs = [Line2D([], [], color="tab:blue", marker="s", ms=5, ls="-", lw=1,
                 label="population mean, 95% interval")]
    if no_ci:
        hs.append(Line2D([], [], color="tab:blue", marker="s", mfc="none", ms=5, ls="none",
                         label="no interval (see groups.csv)"))
    hs.append(_paper_handle("paper's value"))
    _legend_below(fig, hs)
    return fig


def _timecourse(d):
    """``timecourse.png``: one measured gaze shift against the fitted transition model."""
    from matplotlib.lines import Line2D

    ex, unit = d["example"], d["unit"]
    fig, axes = _figure(1, 2, (WIDTH_IN, 3.8), right=1.8)
    names = list(d["channels"])
    for ax, title in ((axes[0, 0], "yaw"), (axes[0, 1], "pitch")):
        chans = [c for c, n in enumerate(names) if n.endswith(f"_{title}_deg")]
        for c in chans:
            joint = d["channels"][c].split("_")[0]
            m = np.isfinite(ex["measured"][:, c])
            if not m.any():
                continue
            ax.plot(ex["times"][m], ex["measured"][m, c], ".", ms=3, alpha=0.5,
                    color=_JOINT_COLOURS[joint])
            ax.plot(ex["times"], ex["model"][:, c], "-", lw=1.4, color=_JOINT_COLOURS[joint])
        gaze = np.nansum(ex["model"][:, chans], axis=1)
        ax.plot(ex["times"], gaze, "k:", lw=1)
        ax.set_title(f"{unit}: target {title} {ex['target'][0 if title == 'yaw' else 1]:.1f} deg",
                     fontsize=_TITLE_PT, y=_TITLE_Y)
        ax.set_xlabel("time from target onset (s)", fontsize=FONT_PT)
        ax.set_ylabel(f"{title} angle (deg)", fontsize=FONT_PT)
        ax.grid(alpha=0.3)
    hs = [Line2D([], [], color=_JOINT_COLOURS[j], marker=".", ms=6, lw=1.4, label=j)
          for j in ("eye", "head", "torso", "root")]
    hs.append(Line2D([], [], color="0.4", marker=".", ls="none", ms=6, label="measured"))
    hs.append(Line2D([], [], color="0.4", lw=1.4, label="fitted model"))
    hs.append(Line2D([], [], color="k", ls=":", lw=1, label="gaze (model sum)"))
    _legend(fig, hs)
    return fig


def _start_colour(cmap, start_deg):
    """The colour of the dots at this eye start, but a mid grey at 0, where the colour
    map's near-white would vanish against the page."""
    return "0.45" if start_deg == 0 else cmap((start_deg + 30) / 60)


def _share_models(d):
    """``share_models.png``: both share models' eye curves over each unit's trials."""
    from matplotlib import colormaps
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure
    from matplotlib.lines import Line2D

    panels = d["panels"]
    n = len(panels)
    cols = min(n, 3)
    rows = -(-n // cols)
    cmap = colormaps["coolwarm"]
    # fixed margins in inches (a constrained layout measured every label at each draw, most
    # of this figure's drawing time): y label and ticks at the left, the colour bar at the
    # right, titles above each panel, x labels and the legend (two columns) below
    legend_in = 0.22 * -(-(len(d["starts"]) + 1) // 2) + 0.1
    left, right, top, bottom, gap_w, gap_h = 0.95, 1.35, 0.35, 0.55 + legend_in, 0.6, 0.6
    panel_h = 2.2
    w, h = WIDTH_IN, rows * panel_h + (rows - 1) * gap_h + top + bottom
    fig = Figure(figsize=(w, h), dpi=_DPI)
    FigureCanvasAgg(fig)
    axes = fig.subplots(rows, cols, squeeze=False, sharex=True)
    panel_w = (w - left - right - (cols - 1) * gap_w) / cols
    fig.subplots_adjust(left=left / w, right=1.0 - right / w, bottom=bottom / h, top=1.0 - top / h,
                        wspace=gap_w / panel_w, hspace=gap_h / panel_h)
    sc = None
    for i, p in enumerate(panels):
        ax = axes[i // cols][i % cols]
        ax.tick_params(labelsize=FONT_PT)
        sc = ax.scatter(p["x"], p["y"], s=10, c=p["toward"], cmap=cmap, vmin=-30, vmax=30,
                        edgecolors="0.3", linewidths=0.3, zorder=1)
        for start, curve in zip(d["starts"], p["curves"]):
            ax.plot(p["grid"], curve, "-", color=_start_colour(cmap, start), lw=1.6, zorder=2)
        ax.plot(p["grid"], p["paper"], "k--", lw=1.2, zorder=3)
        ax.set_title(p["title"], fontsize=FONT_PT)
        ax.grid(alpha=0.3)
    for j in range(n, rows * cols):
        axes[j // cols][j % cols].set_visible(False)
    for c in range(cols):  # the lowest panel drawn in each column: its ticks and label
        low = axes[(n - 1 - c) // cols][c]
        low.tick_params(labelbottom=True)
        low.set_xlabel("|shift| (deg)", fontsize=FONT_PT)
    fig.supylabel("eye change toward the target (deg)", fontsize=FONT_PT, x=0.15 / w)
    span = h - top - bottom
    cax = fig.add_axes([1.0 - (right - 0.25) / w, (bottom + 0.1 * span) / h, 0.14 / w,
                        0.8 * span / h])
    cb = fig.colorbar(sc, cax=cax)
    cb.set_label("eye start toward the target (deg)", fontsize=FONT_PT)
    cb.ax.tick_params(labelsize=FONT_PT)
    handles = [Line2D([], [], color=_start_colour(cmap, st), lw=1.6,
                      label=f"eye-range model, eye start {st:+g} deg") for st in d["starts"]]
    handles.append(Line2D([], [], color="k", ls="--", lw=1.2,
                          label="paper's model (eq. 3-8, no start)"))
    fig.legend(handles=handles, loc="lower center", bbox_to_anchor=(0.5, 0.005), ncols=2,
               frameon=False, fontsize=FONT_PT)
    return fig


KINDS = {"share": _share, "residuals": _residuals, "breakpoints": _breakpoints,
         "groups": _groups, "timecourse": _timecourse, "share_models": _share_models}


def render(kind, data):
    """The matplotlib Figure of one payload (``kind`` one of :data:`KINDS`)."""
    return KINDS[kind](data)
