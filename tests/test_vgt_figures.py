"""Figs. 6-7 colour the legs by stroke usage with the console's colours, and say so."""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("matplotlib")


def test_the_usage_colours_match_the_console_and_the_figures_have_a_colour_bar(tmp_path):
    import matplotlib.pyplot as plt

    from console.figures import vgt_figures
    from console.view.geometry import USAGE_STOPS, usage_colors

    cmap = vgt_figures.usage_cmap()
    for u in (0.0, 0.25, 0.5, 0.8, 1.0):
        rgb = np.rint(255 * np.asarray(cmap(u)[:3]))
        np.testing.assert_allclose(rgb, usage_colors([u])[0], atol=1.0)
    assert np.rint(255 * np.asarray(cmap(1.0)[:3])).tolist() == list(USAGE_STOPS[2])
    bars = []
    real = plt.Figure.colorbar

    def spy(self, mappable, *args, **kwargs):
        bar = real(self, mappable, *args, **kwargs)
        bars.append(bar)
        return bar

    plt.Figure.colorbar = spy
    try:
        paths = vgt_figures.write_vgt_figures(tmp_path)
    finally:
        plt.Figure.colorbar = real
    assert [p.name for p in paths] == ["fig6_vgt_straight.png", "fig7_vgt_deformed.png"]
    assert all(p.stat().st_size > 0 for p in paths)
    assert len(bars) == 2
    assert all("stroke usage" in b.ax.get_ylabel() for b in bars)
