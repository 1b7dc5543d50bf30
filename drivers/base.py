"""The `Driver` protocol: what the control loop needs from any hardware backend.

A driver reads encoders and limit switches and writes motor voltages. It never computes
control and never imports the runtime; the loop owns timing and calls it once per tick:
read -> (sensing, controller, safety in `hil/`) -> write.
"""
from __future__ import annotations

from typing import NamedTuple, Protocol, runtime_checkable

import numpy as np

from drivers.plant import ENCODER_CHANNELS, LIMIT_SWITCHES

__all__ = ["Driver", "DriverError", "Measurement", "ENCODER_CHANNELS", "LIMIT_SWITCHES"]


class DriverError(RuntimeError):
    """The hardware (or its stand-in) failed; the runtime takes its fault path."""


class Measurement(NamedTuple):
    """One sample of the rig's sensors (a tuple: one is made every tick)."""

    t: float  # the driver's sample time, s from open()
    counts: tuple[int, int, int, int, int]  # encoder counts, in ENCODER_CHANNELS order
    limit_switches: tuple[bool, bool, bool, bool]  # pressed, in LIMIT_SWITCHES order


@runtime_checkable
class Driver(Protocol):
    """One hardware backend. All calls are coroutines so a bus or a port never blocks the loop."""

    async def open(self) -> None:
        """Connect; the motors start at 0 V."""

    async def read(self) -> Measurement:
        """The newest sample."""

    async def write(self, voltages: np.ndarray) -> None:
        """Command [trolley, slew] motor voltages (V), already through the safety layer."""

    async def close(self) -> None:
        """Motors to 0 V and disconnect; safe to call more than once."""
