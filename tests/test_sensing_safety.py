"""Sensing (counts -> x_hat) and the safety layer (limits, non-finite outputs)."""
from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from hil.build import safety, sensing
from hil.safety import SafetyFault, SafetyLayer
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


# --- SafetyLayer --------------------------------------------------------------------------------


def test_clips_to_the_limits():
    layer = SafetyLayer([10.0, 5.0])
    np.testing.assert_array_equal(layer.apply(np.array([20.0, -7.0])), [10.0, -5.0])
    np.testing.assert_array_equal(layer.apply(np.array([-10.5, 5.5])), [-10.0, 5.0])
    np.testing.assert_array_equal(layer.apply(np.array([3.25, -4.5])), [3.25, -4.5])
    np.testing.assert_array_equal(layer.zero(), [0.0, 0.0])


def test_build_uses_the_configs_limits(config_with):
    layer = safety(config_with({"safety.voltage_limit_v": [1.5, 0.25]}))
    np.testing.assert_array_equal(layer.apply(np.array([3.0, -3.0])), [1.5, -0.25])


@pytest.mark.parametrize("u, named", [
    ([math.nan, 0.0], "nan"), ([0.0, math.nan], "nan"),
    ([math.inf, 1.0], "inf"), ([1.0, -math.inf], "-inf"),
])
def test_non_finite_output_is_a_fault_naming_it(u, named):
    layer = SafetyLayer([10.0, 10.0])
    with pytest.raises(SafetyFault, match="not finite") as raised:
        layer.apply(np.array(u))
    assert named in str(raised.value)


@given(st.floats(allow_nan=True, allow_infinity=True), st.floats(allow_nan=True, allow_infinity=True),
       st.floats(min_value=1e-3, max_value=1e3), st.floats(min_value=1e-3, max_value=1e3))
def test_applied_voltage_is_never_above_the_limit(u1, u2, limit1, limit2):
    layer = SafetyLayer([limit1, limit2])
    try:
        applied = layer.apply(np.array([u1, u2]))
    except SafetyFault:
        assert not (math.isfinite(u1) and math.isfinite(u2))
        return
    assert math.isfinite(u1) and math.isfinite(u2)
    assert abs(applied[0]) <= limit1 and abs(applied[1]) <= limit2
    # Inside the limits the request passes unchanged.
    if abs(u1) <= limit1:
        assert applied[0] == u1
    if abs(u2) <= limit2:
        assert applied[1] == u2
