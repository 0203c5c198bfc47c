"""The report's PNG plots: decodable, and drawn in the colours the legend names."""

from __future__ import annotations

import cv2
import numpy as np

from espace_live.learn import plots


def test_plot_draws_series_in_their_colours() -> None:
    x = np.arange(50, dtype=float)
    png = plots.plot([("a", x, x), ("b", x, 50 - x)], title="t", xlabel="x", ylabel="y")
    img = cv2.imdecode(np.frombuffer(png, np.uint8), cv2.IMREAD_COLOR)[:, :, ::-1]  # RGB
    assert img.shape == (400, 640, 3)
    colours = {tuple(c) for c in img.reshape(-1, 3)}
    assert plots.COLOURS[0] in colours and plots.COLOURS[1] in colours


def test_log_axis_and_points() -> None:
    png = plots.plot([("s", np.arange(1, 9), 10.0 ** -np.arange(8))], title="t", xlabel="k",
                     ylabel="v", logy=True, points=True)
    assert png[:8] == b"\x89PNG\r\n\x1a\n"
