"""From encoder counts to the controller's state estimate x_hat.

The rig has encoders only, so positions are counts over resolution and velocities come from a
discrete differentiator through a first-order low-pass (a "dirty derivative", s / (tau s + 1)
with tau = 1 / (2 pi f_c)), stepped with the loop's measured dt.
"""
from __future__ import annotations

import math

import numpy as np

# Encoder channel (ENCODER_CHANNELS order) of each position x1, x3, x5, x7.
_POSITION_CHANNELS = (0, 3, 1, 4)  # trolley, in-plane swing, slew, out-of-plane swing


class Sensing:
    def __init__(self, counts_per_unit, velocity_cutoff_hz: float):
        self._units_per_count = [1.0 / counts_per_unit[c] for c in _POSITION_CHANNELS]
        self._tau = 1.0 / (2.0 * math.pi * velocity_cutoff_hz)
        self.x_hat = np.zeros(8)
        self.reset()

    def reset(self) -> None:
        self._positions: list[float] | None = None
        self._rates = [0.0] * 4
        self.x_hat[:] = 0.0

    def update(self, counts, dt: float) -> np.ndarray:
        """x_hat for new counts, dt seconds after the previous ones (a buffer, overwritten)."""
        # Four channels: plain floats are several times cheaper here than numpy calls.
        positions = [counts[c] * k for c, k in zip(_POSITION_CHANNELS, self._units_per_count)]
        if self._positions is not None and dt > 0.0:
            blend = dt / (self._tau + dt)
            self._rates = [v + blend * ((p - p0) / dt - v)
                           for v, p, p0 in zip(self._rates, positions, self._positions)]
        self._positions = positions
        self.x_hat[0::2] = positions
        self.x_hat[1::2] = self._rates
        return self.x_hat
