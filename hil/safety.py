"""The safety layer: every voltage on its way to a motor passes through here.

A controller output that is not finite is a fault, never a command; finite outputs are clipped
to the configured voltage limits.
"""
from __future__ import annotations

import math

import numpy as np


class SafetyFault(RuntimeError):
    """A condition that stops the run: motors to zero, cause recorded, controller stopped."""


class SafetyLayer:
    def __init__(self, voltage_limit_v):
        self.voltage_limit = [float(v) for v in voltage_limit_v]
        self._applied = np.zeros(len(self.voltage_limit))

    def apply(self, u_requested: np.ndarray) -> np.ndarray:
        """The voltages to send for the controller's request (a buffer, overwritten)."""
        requested = u_requested.tolist()
        if not all(map(math.isfinite, requested)):
            raise SafetyFault(f"controller output is not finite: {requested}")
        self._applied[:] = [min(max(u, -limit), limit) for u, limit in zip(requested, self.voltage_limit)]
        return self._applied

    def zero(self) -> np.ndarray:
        """The command for a safe stop: 0 V on every motor."""
        self._applied[:] = 0.0
        return self._applied
