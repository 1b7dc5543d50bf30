"""Reference trajectories: the paper's step and the quintic point-to-point profile."""
from __future__ import annotations

import numpy as np
import pytest

from controller.reference import QuinticReference, StepReference
from hil.build import reference

TARGETS = np.array([0.06, 0.0, 0.593, 0.0])


def sample(ref, t):
    x_d, xdd_d = ref(t)
    return x_d.copy(), xdd_d.copy()


def test_step_reference_is_the_targets_from_the_start():
    ref = StepReference(TARGETS)
    for t in (0.0, 0.001, 3.0, 25.0):
        x_d, xdd_d = sample(ref, t)
        np.testing.assert_array_equal(x_d, [0.06, 0.0, 0.0, 0.0, 0.593, 0.0, 0.0, 0.0])
        np.testing.assert_array_equal(xdd_d, np.zeros(4))


def test_paper_preset_uses_the_step(paper_config):
    ref = reference(paper_config)
    assert isinstance(ref, StepReference)
    np.testing.assert_array_equal(sample(ref, 1.0)[0], [0.06, 0, 0, 0, 0.593, 0, 0, 0])


START = np.array([0.01, -0.02, 0.1, 0.03])
TARGETS_Q = np.array([0.06, 0.0, 0.593, -0.01])
DURATION = 4.0


@pytest.fixture
def quintic():
    return QuinticReference(START, TARGETS_Q, DURATION)


def test_quintic_starts_at_start_and_ends_at_target_at_rest(quintic):
    for t in (-1.0, 0.0):
        x_d, xdd_d = sample(quintic, t)
        np.testing.assert_allclose(x_d[0::2], START, rtol=0, atol=1e-15)
        np.testing.assert_allclose(x_d[1::2], 0.0, atol=1e-15)
        np.testing.assert_allclose(xdd_d, 0.0, atol=1e-15)
    for t in (DURATION, DURATION + 0.5, 100.0):
        x_d, xdd_d = sample(quintic, t)
        np.testing.assert_allclose(x_d[0::2], TARGETS_Q, rtol=0, atol=1e-15)
        np.testing.assert_allclose(x_d[1::2], 0.0, atol=1e-15)
        np.testing.assert_allclose(xdd_d, 0.0, atol=1e-15)


def test_quintic_midpoint_is_halfway(quintic):
    x_d, xdd_d = sample(quintic, DURATION / 2)
    np.testing.assert_allclose(x_d[0::2], 0.5 * (START + TARGETS_Q), rtol=1e-14)
    # Peak speed of 10 r^3 - 15 r^4 + 6 r^5 is 15/8 of the mean speed, at r = 1/2.
    np.testing.assert_allclose(x_d[1::2], 1.875 * (TARGETS_Q - START) / DURATION, rtol=1e-14)
    np.testing.assert_allclose(xdd_d, 0.0, atol=1e-15)


def test_quintic_rate_and_acceleration_are_its_derivatives(quintic):
    h = 1e-5
    for t in np.linspace(0.05, DURATION - 0.05, 23):
        x_d, xdd_d = sample(quintic, t)
        ahead, back = sample(quintic, t + h)[0], sample(quintic, t - h)[0]
        rate_fd = (ahead[0::2] - back[0::2]) / (2 * h)
        np.testing.assert_allclose(x_d[1::2], rate_fd, rtol=0, atol=1e-8)
        accel_fd = (ahead[1::2] - back[1::2]) / (2 * h)
        np.testing.assert_allclose(xdd_d, accel_fd, rtol=0, atol=1e-8)
        accel_fd2 = (ahead[0::2] - 2 * x_d[0::2] + back[0::2]) / h**2
        np.testing.assert_allclose(xdd_d, accel_fd2, rtol=0, atol=1e-4)


def test_quintic_from_config_starts_at_the_initial_state(config_with):
    config = config_with({"reference.kind": "quintic", "reference.duration_s": 5.0,
                          "plant.initial_state": [0.02, 0, 0, 0, -0.1, 0, 0, 0]})
    ref = reference(config)
    assert isinstance(ref, QuinticReference)
    np.testing.assert_allclose(sample(ref, 0.0)[0][0::2], [0.02, 0.0, -0.1, 0.0], atol=1e-15)
    np.testing.assert_allclose(sample(ref, 5.0)[0][0::2], [0.06, 0.0, 0.593, 0.0], atol=1e-15)
    assert 0.02 < sample(ref, 2.5)[0][0] < 0.06
