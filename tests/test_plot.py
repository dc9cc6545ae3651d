"""The mission chart (runtime/plot.py): its metres, its scale bar, its corners' coordinates and
the header that wraps, checked against the pixels and an independent geodesy."""

import math

import cv2
import numpy as np
import pytest

from runtime.plot import Chart, mission_chart, wrap


def test_the_grid_step_gives_four_to_ten_lines():
    for span, step in ((20.0, 2), (35.0, 5), (100.0, 10), (190.0, 20), (900.0, 100)):
        ch = Chart(np.array([[0.0, 0.0], [span - 16.0, 0.0]]))      # pad 8 m each side: the span is ``span``
        assert ch.grid() == step, span


def test_the_scale_bar_is_as_long_as_its_label_says():
    ch = Chart(np.array([[0.0, 0.0], [84.0, 84.0]]))               # 100 m across 700 px: 7 px per metre
    assert ch.scale == pytest.approx(7.0)
    ch.scale_bar(10.0)
    row = ch.image[ch.image.shape[0] - 16]
    black = np.flatnonzero((row < 50).all(axis=1))
    assert black.max() - black.min() == pytest.approx(70, abs=2)   # 10 m × 7 px/m, end ticks included


def test_header_lines_wrap_to_the_width_and_keep_every_word():
    text = "closest approach (surface to own-ship centre, truth): " + ", ".join(f"O{k} {k}.25 m" for k in range(30))
    lines = wrap(text, 776)
    assert len(lines) > 1 and " ".join(lines).split() == text.split()
    assert all(cv2.getTextSize(ln, cv2.FONT_HERSHEY_SIMPLEX, 0.45, 1)[0][0] <= 776 for ln in lines)


def test_corner_coordinates_agree_with_a_sphere():
    """The chart's NW corner against small-offset formulas on a sphere (R = 6,371 km): WGS-84's
    radii differ from it by under 1 %, so within 1 % of the offset."""
    track = [(0.0, 0.0, "goal"), (60.0, 60.0, "goal")]
    ch = mission_chart(track, [], (0.0, 0.0), origin=(22.25, 113.53))
    from runtime.conventions import enu_to_geodetic
    x, y = ch.lo[0], ch.hi[1]
    lat, lon = enu_to_geodetic(float(x), float(y), 22.25, 113.53)
    r = 6_371_000.0
    dlat, dlon = math.degrees(y / r), math.degrees(x / (r * math.cos(math.radians(22.25))))
    assert float(lat) - 22.25 == pytest.approx(dlat, rel=0.01)
    assert float(lon) - 113.53 == pytest.approx(dlon, rel=0.01)
