"""Sensing: encoder counts -> x_hat. (The safety layer's tests are in test_safety.py.)"""
from __future__ import annotations

import math

import numpy as np
import pytest

from hil.build import sensing
from hil.sensing import Sensing

# All different, so a channel read with another's resolution shows.
CPU = (20000.0, 1303.8, 15000.0, 651.9, 500.0)  # trolley, slew, cable, in-plane, out-of-plane
DT = 1e-3


def test_positions_are_counts_over_resolution_in_their_slots():
    x_hat = Sensing(CPU, 10.0).update((246, 595, 6750, -21, 39), DT)
    np.testing.assert_allclose(x_hat[0], 246 / 20000.0, rtol=1e-15)  # x1 trolley, channel 0
    np.testing.assert_allclose(x_hat[2], -21 / 651.9, rtol=1e-15)  # x3 in-plane, channel 3
    np.testing.assert_allclose(x_hat[4], 595 / 1303.8, rtol=1e-15)  # x5 slew, channel 1
    np.testing.assert_allclose(x_hat[6], 39 / 500.0, rtol=1e-15)  # x7 out-of-plane, channel 4


def test_the_first_update_gives_zero_velocity():
    s = Sensing(CPU, 10.0)
    x_hat = s.update((1000, 2000, 0, 300, -400), DT)
    np.testing.assert_array_equal(x_hat[1::2], 0.0)
    assert x_hat[0] != 0.0
    s.update((1010, 2000, 0, 300, -400), DT)
    assert s.x_hat[1] > 0.0
    s.reset()  # a restart forgets the previous counts
    np.testing.assert_array_equal(s.update((5000, 0, 0, 0, 0), DT)[1::2], 0.0)


def test_velocity_of_a_ramp_converges_to_its_slope():
    s = Sensing(CPU, 10.0)
    steps = [3, -2, 0, 5, 7]  # counts per tick, per channel
    for k in range(2000):
        x_hat = s.update(tuple(k * c for c in steps), DT)
    expected = [3 / CPU[0] / DT, 5 / CPU[3] / DT, -2 / CPU[1] / DT, 7 / CPU[4] / DT]
    np.testing.assert_allclose(x_hat[1::2], expected, rtol=1e-9)


def test_velocity_filter_lags_like_a_first_order_low_pass():
    """After one time constant tau = 1 / (2 pi f_c) of a ramp, the estimate is about 1 - 1/e of the slope."""
    f_c = 5.0
    tau = 1.0 / (2 * math.pi * f_c)
    s = Sensing(CPU, f_c)
    ticks = int(round(tau / DT))
    for k in range(ticks + 1):
        x_hat = s.update((100 * k, 0, 0, 0, 0), DT)
    slope = 100 / CPU[0] / DT
    assert x_hat[1] / slope == pytest.approx(1 - math.exp(-1), abs=0.02)


def test_build_wires_sensing_to_the_configs_encoders(config_with):
    config = config_with({"encoders": dict(zip(
        ["trolley", "slew", "cable", "swing_in_plane", "swing_out_of_plane"], CPU))})
    x_hat = sensing(config).update((246, 595, 6750, -21, 39), DT)
    np.testing.assert_allclose(x_hat[0::2], [246 / CPU[0], -21 / CPU[3], 595 / CPU[1], 39 / CPU[4]], rtol=1e-15)
