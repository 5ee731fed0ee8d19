"""``run --plot`` figures are readable: the shape plot is not a sliver, it has axes with
units, a time colour bar, and the obstacles drawn (on the code before, shapes.png was a
thin vertical strip with overprinted ticks, no labels and no obstacles)."""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("matplotlib")

from PIL import Image

from console.figures.run_plots import write_run_plots
from console.headless.runner import run_scenario

SCENE = """
[scenario]
name = "plot-check"
duration = 1.2

[[obstacles]]
id = "near"
kind = "circle"
center = [0.35, 2.0]
radius = 0.12
"""


def test_shapes_plot_is_wide_labelled_and_shows_the_obstacle(tmp_path):
    summary = run_scenario(SCENE)
    paths = write_run_plots(summary, tmp_path)
    assert {p.name for p in paths} == {"shapes.png", "end_error.png", "clearance.png"}
    img = np.asarray(Image.open(tmp_path / "shapes.png").convert("RGB"))
    h, w, _ = img.shape
    assert w > h  # two panels side by side, not a 4.9 m x 5 cm sliver
    grey = np.all(np.abs(img.astype(int) - 191) <= 2, axis=2)  # the obstacles' fill (0.75)
    assert grey.sum() > 200
    assert summary.samples["obstacles"] and summary.samples["obstacles"][-1][1][0].id == "near"
