"""``qfsitl.analysis.plots.plot_run``: x, y and z are drawn on one figure in turn (its ticks
made once); each PNG must be the one a figure of its own gives, pixel for pixel."""

from __future__ import annotations

import numpy as np
import pytest
from PIL import Image, ImageChops

from qfsitl.analysis import plots
from tests.conftest import flown


@pytest.mark.parametrize("name", ["y", "z"])
def test_an_output_drawn_after_another_is_the_one_drawn_alone(name, tmp_path, monkeypatch):
    cols = flown("steps").columns
    plots.plot_run(cols, tmp_path / "all", title="steps", overview=False)
    alone = tuple(o for o in plots.OUTPUTS if o[0] == name)
    monkeypatch.setattr(plots, "OUTPUTS", alone)
    plots.plot_run(cols, tmp_path / "alone", title="steps", overview=False)
    a = Image.open(tmp_path / "all" / f"{name}.png").convert("RGB")
    b = Image.open(tmp_path / "alone" / f"{name}.png").convert("RGB")
    assert a.size == b.size
    assert ImageChops.difference(a, b).getbbox() is None  # no pixel differs


def test_the_figures_differ_from_output_to_output(tmp_path):
    """The comparison above can fail: two outputs' PNGs are not the same picture."""
    cols = flown("steps").columns
    plots.plot_run(cols, tmp_path, title="steps", overview=False)
    x = np.asarray(Image.open(tmp_path / "x.png").convert("RGB"))
    y = np.asarray(Image.open(tmp_path / "y.png").convert("RGB"))
    assert x.shape == y.shape and (x != y).any()
