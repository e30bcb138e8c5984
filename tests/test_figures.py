"""`gazeshare figures` and the fig. 5/6 drawing."""

import numpy as np
import pytest

from gazeshare.cli.main import main


def test_figures_cli_writes_pngs(tmp_path, capsys):
    assert main(["figures", "-o", str(tmp_path / "figs")]) == 0
    for name in ("fig5_yaw_components.png", "fig6_pitch_components.png", "share_curves.png"):
        data = (tmp_path / "figs" / name).read_bytes()
        assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 10_000
    # no temporaries left; the one hidden file is the record of what gazeshare wrote
    assert [p.name for p in (tmp_path / "figs").iterdir() if p.name.startswith(".")] == [
        ".gazeshare-written.json"]


def test_figures_cli_refuses_a_file_as_folder(tmp_path, capsys):
    target = tmp_path / "file"
    target.write_text("x")
    assert main(["figures", "-o", str(target)]) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "not a folder" in err[0]


def test_plotted_curves_are_the_model():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from gazeshare.model import share_angles
    from gazeshare.model._figures import plot_share_curves

    fig, ax = plt.subplots()
    plot_share_curves(ax, axis="yaw")
    lines = {line.get_label(): line for line in ax.get_lines() if not line.get_label().startswith("_")}
    x, y = lines["head"].get_data()
    np.testing.assert_allclose(y, share_angles(x, 0.0).head_yaw_deg)
    plt.close(fig)
    with pytest.raises(ValueError, match="axis"):
        plot_share_curves(None, axis="roll")


def test_legends_cover_no_curve_and_fig7_labels_time_once(tmp_path, monkeypatch):
    """With --compare-paper ten legend entries sit beside the panel, not on the curves; fig. 7
    names its time axis once, under the velocity panel."""
    from gazeshare.model import _figures, _transition_figure

    figs = []
    monkeypatch.setattr(_figures, "save_png", lambda fig, path: figs.append(fig) or path)
    monkeypatch.setattr(_transition_figure, "save_png", lambda fig, path: figs.append(fig) or path)
    from gazeshare.model import ShareParams, Params

    params = Params(share=ShareParams(alpha=0.9, beta=0.9))
    _figures.share_axis_figure(tmp_path / "a.png", params, compare_paper=True)
    _figures.share_curves_figure(tmp_path / "b.png", params, compare_paper=True)
    _transition_figure.transition_figure(tmp_path / "c.png")
    for fig in figs:
        fig.canvas.draw()
        panels = [ax.get_window_extent() for ax in fig.axes]
        legends = [ax.get_legend() for ax in fig.axes if ax.get_legend()] + list(fig.legends)
        assert legends
        for leg in legends:
            assert not any(leg.get_window_extent().overlaps(p) for p in panels)
    top, bottom = figs[2].axes
    assert top.get_xlabel() == "" and bottom.get_xlabel() == "time (s)"
