"""Calibration figures a researcher can paste: every panel shows its data, one colour per
subject, every axis labelled with one unit style, a legend entry for every marker and line;
the report says what the verdicts mean for synthetic subjects.

One fit of 6 subjects x 300 trials (the shape test_fitting.py compiles: 8 units x 320).
"""

import dataclasses

import numpy as np
import pytest

from gazeshare.data_synthetic import sample_cohort
from gazeshare.fitting import calibrate
from gazeshare.fitting import _draw, _report


@pytest.fixture(scope="module")
def rendered():
    """The fit, through a ``render`` callable that records when it is called (and when
    each PNG is asked for) beside the progress steps: ``(result, calls, render)``."""
    c = sample_cohort(3, 6, 300, endpoints_only=True, yaw_range_deg=(-150, 150))
    calls = []

    def render(name, kind, data):
        calls.append(name)
        return lambda: calls.append("got " + name) or _draw.png_bytes(_draw.render(kind, data))

    # the whole job (group statistics included: groups.png), unpooled: one solve
    result = calibrate(c.endpoints, by="subject", pooling="none", render=render,
                       progress=lambda step: calls.append("step " + step))
    return result, calls, render


@pytest.fixture(scope="module")
def fitted(rendered):
    return dataclasses.replace(rendered[0], started_figures=())


@pytest.fixture(scope="module")
def drawn(fitted, tmp_path_factory):
    """The figures of ``fitted``, drawn once: {file name: matplotlib Figure}."""
    figs = {}

    def keep(name, kind, data):  # a render callable that keeps the Figure, writes no PNG
        return lambda: figs.__setitem__(name, _draw.render(kind, data)) or b""

    figs["names"] = _report.write_figures(fitted, tmp_path_factory.mktemp("figs"),
                                          group_table=fitted.group_stats.figure_table(),
                                          render=keep)
    return figs


def _data_artists(ax):
    return [ln for ln in ax.get_lines() if ln.get_marker() in (".", "o")
            and len(ln.get_xdata())]


def _labels(fig):
    return [t.get_text() for leg in fig.legends for t in leg.get_texts()]


def _check_axes(fig, n_panels):
    axes = [ax for ax in fig.axes if ax.axison]
    assert len(axes) == n_panels
    for ax in axes:
        assert ax.get_xlabel() and ax.get_ylabel(), ax.get_title()
        for label in (ax.get_xlabel(), ax.get_ylabel()):
            assert "[" not in label  # one unit style: "(deg)"
    return axes


def test_share_figures_show_every_subject_on_every_panel(fitted, drawn):
    names = drawn["names"]
    assert {"share_yaw.png", "share_pitch.png", "residuals.png", "breakpoints.png",
            "groups.png"} <= set(names)
    for name, panels in (("share_yaw.png", 4), ("share_pitch.png", 3)):
        fig = drawn[name]
        for ax in _check_axes(fig, panels):
            pts = _data_artists(ax)
            colours = {ln.get_color() for ln in pts}
            assert len(colours) == len(fitted.ids), (name, ax.get_title())  # distinct, all
            assert "(deg)" in ax.get_ylabel()
        labels = _labels(fig)
        assert set(map(str, fitted.ids)) <= set(labels) and "paper's model" in labels
    res = drawn["residuals.png"]
    axes = [ax for ax in res.axes if ax.axison]
    assert len(axes) == 7 and all(_data_artists(ax) for ax in axes)
    # the channel offsets are removed from the measurements, not added: what the figures
    # show sits on the fitted curve
    removed, added = 0.0, 0.0
    for i, u in enumerate(fitted.ids):
        pred = fitted.predict(u, fitted.units.yaw[i], fitted.units.pitch[i],
                              fitted.units.importance[i])
        ok = np.isfinite(fitted.units.obs[i]).sum(axis=0) > 10
        d = fitted.units.obs[i] - pred
        removed += np.abs(np.nanmedian(d - fitted.offsets_deg[i], axis=0)[ok]).sum()
        added += np.abs(np.nanmedian(d + fitted.offsets_deg[i], axis=0)[ok]).sum()
    assert removed < 0.5 * added


def test_parameter_figures_have_units_and_legends(fitted, drawn):
    for name in ("breakpoints.png", "groups.png"):
        fig = drawn[name]
        axes = _check_axes(fig, 8)
        assert [ax.get_ylabel() for ax in axes][:2] == ["b1 (deg)", "b2 (deg)"]
        assert all(ax.get_lines() for ax in axes)  # the paper's value, dashed
        assert "paper's value" in _labels(fig)
    assert set(map(str, fitted.ids)) <= set(_labels(drawn["breakpoints.png"]))


def test_report_says_what_to_expect(fitted, tmp_path):
    from gazeshare.fitting import validate_against_paper

    v = validate_against_paper(fitted)
    text = _report.report_markdown(fitted, v, [])
    assert "What to expect: *Differs* compares a unit with the paper's values" in text
    folder = tmp_path / "cohort"
    folder.mkdir()
    (folder / "manifest.json").write_text('{"format": "gazeshare.synthetic_cohort"}')
    text = _report.report_markdown(
        dataclasses.replace(fitted, inputs=[str(folder / "endpoints.csv")]), v, [])
    assert "These subjects are synthetic (written by gazeshare synth in" in text
    assert "drawn around the paper's values" in text


def test_render_gets_the_share_fit_figures_before_the_timing(rendered, fitted, tmp_path):
    """calibrate(render=...) hands the share fit's figures over once that fit is done,
    and the share-model figure once the model selection is made, before the group
    statistics and the timing; writing the figures hands over the rest and writes what the
    returned callables give: the bytes of the in-process drawing."""
    result, calls, render = rendered
    fit = ["share_yaw.png", "share_pitch.png", "residuals.png", "breakpoints.png",
           "share_models.png"]
    assert calls == ["step loaded", *fit, "step shares"]
    assert [name for name, _ in result.started_figures] == fit
    calls.clear()
    groups = fitted.group_stats.figure_table()
    names = _report.write_figures(result, tmp_path / "a", group_table=groups, render=render)
    assert calls == ["groups.png", *("got " + n for n in (*fit[:4], "groups.png", fit[4]))]
    assert _report.write_figures(fitted, tmp_path / "b", group_table=groups) == names
    for name in names:
        assert (tmp_path / "a" / name).read_bytes() == (tmp_path / "b" / name).read_bytes(), \
            name


def test_figure_worker_draws_the_same_files(fitted, tmp_path):
    """The CLI's figure worker (a forked process, cli/_figure_worker.py) writes PNGs
    byte-identical to the in-process drawing; a payload it cannot draw is drawn again
    in-process, so the error is the one the in-process drawing raises."""
    import pickle
    import subprocess
    import sys

    from gazeshare.cli import _figure_worker

    assert _figure_worker.start() is None  # this process has imported JAX: no fork
    payloads = _report.figure_payloads(fitted, group_table=fitted.group_stats.figure_table())
    assert [n for n, _, _ in payloads] == ["share_yaw.png", "share_pitch.png",
                                           "residuals.png", "breakpoints.png", "groups.png",
                                           "share_models.png"]
    (tmp_path / "payloads.pkl").write_bytes(pickle.dumps(payloads))
    code = (
        "import pickle, sys\n"
        "from pathlib import Path\n"
        "from gazeshare.cli._figure_worker import start\n"
        "out = Path(sys.argv[1])\n"
        "w = start()\n"
        "assert w is not None and 'jax' not in sys.modules\n"
        "payloads = pickle.loads((out / 'payloads.pkl').read_bytes())\n"
        "for name, kind, data in payloads:\n"
        "    w.submit(name, kind, data)\n"
        "w.submit('broken.png', 'share', {'panels': []})\n"
        "for name, _, _ in payloads:\n"
        "    (out / name).write_bytes(w.fetch(name))\n"
        "try:\n"
        "    w.fetch('broken.png')\n"
        "except KeyError as exc:\n"
        "    print('in-process error', exc)\n"
        "w.close()\n"
        "assert not w._proc.is_alive()\n")
    run = subprocess.run([sys.executable, "-c", code, str(tmp_path)], capture_output=True,
                         text=True, timeout=300)
    assert run.returncode == 0, run.stderr
    assert "in-process error 'size'" in run.stdout
    for name, kind, data in payloads:
        assert (tmp_path / name).read_bytes() == _draw.png_bytes(_draw.render(kind, data)), name


def test_share_panel_of_zeros_is_flat_not_float_residue():
    # a torso share the model leaves at zero comes out of a difference of angles as
    # +-4e-15 deg; drawn raw, its unmeasured panel autoscaled to that and showed spikes
    grid = np.linspace(-30.0, 30.0, 61)
    rng = np.random.default_rng(0)
    residue = rng.choice([-3.6e-15, 0.0, 3.6e-15], size=grid.size)
    panel = {"name": "torso yaw", "measured": False, "lines": [("C0", residue)],
             "paper": -residue, "points": []}
    d = {"panels": [panel], "size": _draw.share_size(1), "grid": grid, "axis": "yaw",
         "legend": {"units": [("s1", "C0")], "n_other": 0, "word": "subject"}}
    fig = _draw.render("share", d)
    ax = fig.axes[0]
    lo, hi = ax.get_ylim()
    assert hi - lo > 1e-3, (lo, hi)
    for ln in ax.get_lines():
        assert np.all(np.asarray(ln.get_ydata()) == 0.0)


def _texts(fig):
    from matplotlib.text import Text

    return [t for t in fig.findobj(Text) if t.get_visible() and t.get_text().strip()]


def test_figures_publish_at_print_size(drawn):
    """Drawn at their print size (9 in wide), every text at 9 pt or more; the parameter
    figures as 2 x 4 small multiples with one group order; legends outside every panel."""
    for name in drawn["names"]:
        fig = drawn[name]
        assert fig.get_size_inches()[0] == pytest.approx(_draw.WIDTH_IN), name
        small = [(t.get_text(), t.get_fontsize()) for t in _texts(fig) if t.get_fontsize() < 9]
        assert not small, (name, small[:3])
        fig.canvas.draw()
        boxes = [ax.get_window_extent() for ax in fig.axes if ax.axison]
        for leg in fig.legends:
            lb = leg.get_window_extent()
            assert not any(lb.overlaps(b) for b in boxes), name
    orders = []
    for name in ("breakpoints.png", "groups.png"):
        axes = [ax for ax in drawn[name].axes if ax.axison]
        assert {ax.get_subplotspec().get_gridspec().get_geometry() for ax in axes} == {(2, 4)}
        orders.append([t.get_text() for t in axes[0].get_xticklabels()])
    assert orders[0] == orders[1] and len(orders[0]) > 1


def test_report_reads(fitted):
    """A summary of at most 10 lines opens the report; no sentence runs over 35 words."""
    import re

    from gazeshare.fitting import validate_against_paper

    text = _report.report_markdown(fitted, validate_against_paper(fitted), [],
                                   group_stats=fitted.group_stats)
    lines = text.splitlines()
    start = lines.index("## Summary")
    end = next(i for i in range(start + 1, len(lines)) if lines[i].startswith("## "))
    summary = [ln for ln in lines[start + 1:end] if ln.strip()]
    assert 3 <= len(summary) <= 10
    assert "Timing not fitted: the input has no time courses" in text
    long = []
    for line in lines:
        if line.startswith(("|", "![")):
            continue
        for sentence in re.split(r"(?<=[.!?])\s+(?=[A-Z*`(])", line.lstrip("-# ")):
            if len(sentence.split()) > 35:
                long.append(sentence)
    assert not long, long[:2]
    # one row per parameter, with the paper's value, median, range and counts
    table = lines[lines.index("## Parameters") + 3]
    assert table.startswith("| parameter | paper | median fit | range over units |")
