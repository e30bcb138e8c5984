"""A timeline figure in the style of the paper's fig. 12 (matplotlib, imported lazily)."""

from __future__ import annotations

import numpy as np

from gazeshare._io import atomic_path

from ._controller import CONVERSATION_STATES, TARGET_KINDS

_STATE_COLOURS = {"idle": "#dddddd", "speaking_start": "#f4a261", "speaking": "#e76f51",
                  "speaking_end": "#f4a261", "listening": "#2a9d8f"}
_KIND_COLOURS = {"user": "#264653", "idle": "#bbbbbb", "motion": "#e9c46a",
                 "joint": "#8ab17d", "aversion": "#b5838d"}
_CUE_LANES = {"speech_onset": (2, "speech onset", "v"), "motion": (1, "motion", "o"),
              "joint_attention": (0, "gaze 1 (dwell)", "s"),
              "mutual_gaze": (-1, "gaze 2 (on face)", "D")}


def _runs(values):
    """(start index, end index, value) of runs of equal values."""
    values = np.asarray(values)
    if values.size == 0:
        return []
    cut = np.flatnonzero(values[1:] != values[:-1]) + 1
    starts = np.concatenate([[0], cut])
    ends = np.concatenate([cut, [values.size]])
    return [(int(s), int(e), values[s]) for s, e in zip(starts, ends)]


def timeline_figure(path, recorder, events=(), *, title="reactive attention"):
    """Draw utterances, conversation state, detected cues, attention state and the
    eye/head/torso yaw of character 0 over time; write a PNG atomically; return the path."""
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

    t, conv, att, kind, ang = recorder.arrays()
    dt = float(t[1] - t[0]) if t.size > 1 else 1.0 / 60.0
    fig, axes = plt.subplots(5, 1, figsize=(12, 7.5), sharex=True,
                             gridspec_kw={"height_ratios": [1.2, 0.6, 1.1, 0.6, 2.4]})
    ax_utt, ax_conv, ax_cue, ax_att, ax_ang = axes

    # utterances: user speech (from the level) and character speech, with texts
    open_user = open_char = None
    t_end = float(t[-1] + dt) if t.size else 1.0
    for te, label, text in events:
        if label == "user_speech_start":
            open_user = te
        elif label == "user_speech_end" and open_user is not None:
            ax_utt.broken_barh([(open_user, te - open_user)], (1.1, 0.8), color="#2a9d8f")
            open_user = None
        elif label == "character_speech_start":
            open_char = te
        elif label == "character_speech_end" and open_char is not None:
            ax_utt.broken_barh([(open_char, te - open_char)], (0.1, 0.8), color="#e76f51")
            open_char = None
        elif label == "asr":
            ax_utt.text(te, 1.95, f"\u201c{text}\u201d", fontsize=7, va="bottom")
        elif label == "reply":
            ax_utt.text(te, 0.95, f"\u201c{text}\u201d", fontsize=7, va="bottom")
    if open_user is not None:
        ax_utt.broken_barh([(open_user, t_end - open_user)], (1.1, 0.8), color="#2a9d8f")
    if open_char is not None:
        ax_utt.broken_barh([(open_char, t_end - open_char)], (0.1, 0.8), color="#e76f51")
    ax_utt.set_yticks([0.5, 1.5], ["character", "user"])
    ax_utt.set_ylim(0, 2.6)
    ax_utt.set_title(title, fontsize=10)

    for s, e, v in _runs(conv):
        name = CONVERSATION_STATES[int(v)]
        ax_conv.axvspan(t[s], t[e - 1] + dt, color=_STATE_COLOURS[name], lw=0)
        if (e - s) * dt > 0.12 * len(name):
            ax_conv.text(t[s], 0.5, name, fontsize=7, va="center")
    ax_conv.set_yticks([])
    ax_conv.set_ylabel("conv.", fontsize=8)

    for te, label, _ in events:
        lane = _CUE_LANES.get(label)
        if lane is not None:
            ax_cue.plot([te], [lane[0]], lane[2], color="k", ms=5)
    ax_cue.set_yticks([v[0] for v in _CUE_LANES.values()], [v[1] for v in _CUE_LANES.values()],
                      fontsize=7)
    ax_cue.set_ylim(-1.7, 2.7)

    for s, e, v in _runs(att * 8 + kind):
        name = TARGET_KINDS[int(v) % 8]
        ax_att.axvspan(t[s], t[e - 1] + dt, ymin=0.5 if v >= 8 else 0.0,
                       ymax=1.0 if v >= 8 else 0.5, color=_KIND_COLOURS[name], lw=0)
    ax_att.set_yticks([0.25, 0.75], ["S_o", "S_u"], fontsize=8)
    ax_att.set_ylim(0, 1)
    handles = [matplotlib.patches.Patch(color=c, label=k) for k, c in _KIND_COLOURS.items()]
    ax_att.legend(handles=handles, fontsize=6, ncol=5, loc="upper right",
                  bbox_to_anchor=(1.0, 1.6), frameon=False)

    for i, (name, style) in enumerate((("eye", "-"), ("head", "-"), ("torso + root", "-"))):
        ax_ang.plot(t, ang[:, i], style, lw=1.2, label=f"{name} yaw")
    ax_ang.plot(t, ang[:, 4], ":", lw=1.0, label="head pitch")
    ax_ang.set_ylabel("angle (deg)")
    ax_ang.set_xlabel("time (s)")
    ax_ang.legend(fontsize=7, ncol=4, loc="upper right")
    ax_ang.grid(alpha=0.3)
    fig.tight_layout()
    with atomic_path(path, suffix=".png") as tmp:
        fig.savefig(tmp, dpi=110, format="png")
    plt.close(fig)
    return path
