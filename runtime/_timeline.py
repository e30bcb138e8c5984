"""A timeline figure in the style of the paper's fig. 12 (matplotlib, imported lazily)."""

from __future__ import annotations

import numpy as np

from gazeshare._io import atomic_path

from ._controller import CONVERSATION_STATES, TARGET_KINDS

_STATE_COLOURS = {"idle": "#dddddd", "speaking_start": "#f4a261", "speaking": "#e76f51",
                  "speaking_end": "#f4a261", "listening": "#2a9d8f"}
_KIND_COLOURS = {"user": "#264653", "idle": "#bbbbbb", "motion": "#e9c46a",
                 "joint": "#8ab17d", "aversion": "#b5838d"}
CUE_NAMES = {"speech_onset": "speech onset", "motion": "sudden motion",
             "joint_attention": "joint attention", "mutual_gaze": "mutual-gaze aversion"}
"""The reflexes' cues by the words of the paper's fig. 12 (and the demo's latency.md)."""
_CUE_LANES = {"speech_onset": (2, "v"), "motion": (1, "o"), "joint_attention": (0, "s"),
              "mutual_gaze": (-1, "D")}
_USER_COLOUR, _CHARACTER_COLOUR = "#2a9d8f", "#e76f51"
_FONT_PT = 9


def _runs(values):
    """(start index, end index, value) of runs of equal values."""
    values = np.asarray(values)
    if values.size == 0:
        return []
    cut = np.flatnonzero(values[1:] != values[:-1]) + 1
    starts = np.concatenate([[0], cut])
    ends = np.concatenate([cut, [values.size]])
    return [(int(s), int(e), values[s]) for s, e in zip(starts, ends)]


def _bars(events, start, end, t_end):
    """(start, length) of the spans between ``start`` and ``end`` events (open: to t_end)."""
    out, open_t = [], None
    for te, label, _ in events:
        if label == start:
            open_t = te
        elif label == end and open_t is not None:
            out.append((open_t, te - open_t))
            open_t = None
    if open_t is not None:
        out.append((open_t, t_end - open_t))
    return out


def timeline_figure(path, recorder, events=(), *, title="reactive attention", utterances=None):
    """Draw utterances, conversation state, detected cues, attention state and the
    eye/head/torso yaw of character 0 over time; write a PNG atomically; return the path.

    ``utterances``: the user's lines as ``(start_s, end_s)`` spans on the session clock
    (the recording's truth); given, they are the user's bars, so that runs over the same
    recording draw the same lines. Without them the bars are the controller's
    ``user_speech_start``/``user_speech_end`` events. Every colour has a legend entry,
    right of its panel."""
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt
    from matplotlib.lines import Line2D
    from matplotlib.patches import Patch

    t, conv, att, kind, ang = recorder.arrays()
    dt = float(t[1] - t[0]) if t.size > 1 else 1.0 / 60.0
    fig, axes = plt.subplots(5, 1, figsize=(12, 8.5), sharex=True, constrained_layout=True,
                             gridspec_kw={"height_ratios": [1.2, 0.6, 1.2, 0.6, 2.4]})
    ax_utt, ax_conv, ax_cue, ax_att, ax_ang = axes

    def legend(ax, handles=None):  # right of the panel: it covers nothing
        kw = dict(fontsize=_FONT_PT, loc="upper left", bbox_to_anchor=(1.01, 1.0),
                  borderaxespad=0.0, frameon=False)
        ax.legend(**kw) if handles is None else ax.legend(handles=handles, **kw)

    # utterances: the user's lines and the character's replies, with texts
    t_end = float(t[-1] + dt) if t.size else 1.0
    user = ([(a, b - a) for a, b in utterances] if utterances is not None
            else _bars(events, "user_speech_start", "user_speech_end", t_end))
    ax_utt.broken_barh(user, (1.1, 0.8), color=_USER_COLOUR)
    ax_utt.broken_barh(_bars(events, "character_speech_start", "character_speech_end", t_end),
                       (0.1, 0.8), color=_CHARACTER_COLOUR)
    for te, label, text in events:
        if label in ("asr", "reply"):
            ax_utt.text(te, 1.95 if label == "asr" else 0.95, f"\u201c{text}\u201d",
                        fontsize=_FONT_PT, va="bottom")
    ax_utt.set_yticks([0.5, 1.5], ["character", "user"], fontsize=_FONT_PT)
    ax_utt.set_ylim(0, 2.8)
    ax_utt.set_title(title, fontsize=10)
    legend(ax_utt, [Patch(color=_USER_COLOUR, label="user speaks" + (
                        " (the recording)" if utterances is not None else "")),
                    Patch(color=_CHARACTER_COLOUR, label="character speaks")])

    for s, e, v in _runs(conv):
        name = CONVERSATION_STATES[int(v)]
        ax_conv.axvspan(t[s], t[e - 1] + dt, color=_STATE_COLOURS[name], lw=0)
    ax_conv.set_yticks([])
    ax_conv.set_ylabel("conversation", fontsize=_FONT_PT)
    legend(ax_conv, [Patch(color=c, label="speaking start or end" if k == "speaking_start"
                           else k.replace("_", " "))
                     for k, c in _STATE_COLOURS.items() if k != "speaking_end"])

    for te, label, _ in events:
        lane = _CUE_LANES.get(label)
        if lane is not None:
            ax_cue.plot([te], [lane[0]], lane[1], color="k", ms=5)
    ax_cue.set_yticks([v[0] for v in _CUE_LANES.values()],
                      [CUE_NAMES[k] for k in _CUE_LANES], fontsize=_FONT_PT)
    ax_cue.set_ylim(-1.7, 2.7)
    legend(ax_cue, [Line2D([], [], color="k", marker=m, ls="none", ms=5, label=CUE_NAMES[k])
                    for k, (_, m) in _CUE_LANES.items()])

    for s, e, v in _runs(att * 8 + kind):
        name = TARGET_KINDS[int(v) % 8]
        ax_att.axvspan(t[s], t[e - 1] + dt, ymin=0.5 if v >= 8 else 0.0,
                       ymax=1.0 if v >= 8 else 0.5, color=_KIND_COLOURS[name], lw=0)
    ax_att.set_yticks([0.25, 0.75], ["S_o", "S_u"], fontsize=_FONT_PT)
    ax_att.set_ylim(0, 1)
    ax_att.set_ylabel("attention", fontsize=_FONT_PT)
    legend(ax_att, [Patch(color=c, label=f"target: {k}") for k, c in _KIND_COLOURS.items()])

    for i, (name, style) in enumerate((("eye", "-"), ("head", "-"), ("torso + root", "-"))):
        ax_ang.plot(t, ang[:, i], style, lw=1.2, label=f"{name} yaw")
    ax_ang.plot(t, ang[:, 4], ":", lw=1.0, label="head pitch")
    ax_ang.set_ylabel("angle (deg)", fontsize=_FONT_PT)
    ax_ang.set_xlabel("time (s)", fontsize=_FONT_PT)
    legend(ax_ang)
    ax_ang.grid(alpha=0.3)
    for ax in axes:
        ax.tick_params(labelsize=_FONT_PT)
    with atomic_path(path, suffix=".png") as tmp:
        fig.savefig(tmp, dpi=110, format="png")
    plt.close(fig)
    return path
