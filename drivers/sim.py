"""The simulated driver: the crane plant behind the `Driver` protocol, no hardware needed.

In lockstep mode each write advances the plant by one control period, so a 25 s run takes as
long as the arithmetic does. `ground_truth()` gives the exact state for the log; the loop never
hands it to the controller.
"""
from __future__ import annotations

import numpy as np

from drivers.base import Measurement
from drivers.plant import PlantConfig, SimulatedCrane


class SimulatedDriver:
    def __init__(self, plant: PlantConfig, period_s: float):
        self.crane = SimulatedCrane(plant)
        self.period_s = period_s

    async def open(self) -> None:
        self.crane.reset()

    async def read(self) -> Measurement:
        crane = self.crane
        return Measurement(crane.t, crane.encoder_counts(), crane.limit_switches())

    async def write(self, voltages: np.ndarray) -> None:
        self.crane.apply(voltages)
        self.crane.advance_to(self.crane.t + self.period_s)

    async def close(self) -> None:
        self.crane.apply((0.0, 0.0))

    def ground_truth(self) -> np.ndarray:
        return self.crane.truth()
