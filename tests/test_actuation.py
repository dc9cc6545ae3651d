"""Rudder filter (runtime/actuation.py) against the exact first-order step response."""

import math

import numpy as np
import pytest

from runtime.actuation import RudderFilter


def test_step_response_is_exact():
    f = RudderFilter(0.6, 0.2)
    out = [f(1.0) for _ in range(3)]
    # after k periods: 1 − e^(−k·0.2/0.6)
    assert out == pytest.approx([1 - math.exp(-k * 0.2 / 0.6) for k in (1, 2, 3)])


def test_zero_time_constant_passes_through_and_arrays_work():
    f = RudderFilter(0.0, 0.2)
    assert f(0.7) == pytest.approx(0.7) and f(-0.3) == pytest.approx(-0.3)
    g = RudderFilter(0.2, 0.2, np.zeros(3))
    np.testing.assert_allclose(g(np.array([1.0, -1.0, 0.0])), [1 - math.exp(-1), -(1 - math.exp(-1)), 0.0])
    g.reset(0.0, mask=np.array([True, False, False]))
    assert g.state[0] == 0.0 and g.state[1] != 0.0


def test_bad_parameters():
    with pytest.raises(ValueError):
        RudderFilter(-1.0, 0.2)
    with pytest.raises(ValueError):
        RudderFilter(0.5, 0.0)
