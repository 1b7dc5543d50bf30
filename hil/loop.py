"""The control loop: read -> sense -> reference -> control -> safety -> write -> log, per tick.

The loop owns time: it measures dt and hands it to whoever integrates (the velocity filter,
the controller's adaptation). In lockstep simulation the driver advances its plant by one
period per write and there is no timer, so a run goes as fast as the arithmetic.

Every failure takes one path: the cause is recorded, 0 V is written, the controller stops.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from drivers.base import ENCODER_CHANNELS, LIMIT_SWITCHES
from hil.safety import SafetyLayer


@dataclass
class RunResult:
    steps: int
    t_end: float  # s of run time at the last tick
    fault: str | None  # why the run stopped early, or None


class ControlLoop:
    def __init__(self, driver, sensing, reference, controller, safety: SafetyLayer, period_s: float,
                 log=None):
        self.driver = driver
        self.sensing = sensing
        self.reference = reference
        self.controller = controller
        self.safety = safety
        self.period_s = period_s
        self.log = log
        self._ground_truth = getattr(driver, "ground_truth", None)
        self._adaptive = hasattr(controller, "vartheta")

    async def run_lockstep(self, duration_s: float, on_second=None) -> RunResult:
        """Run for duration_s of simulated time, one plant period per tick."""
        steps = int(round(duration_s / self.period_s))
        ticks_per_second = max(1, int(round(1.0 / self.period_s)))
        fault = None
        k = 0
        t = 0.0
        self.sensing.reset()
        self.controller.reset()
        await self.driver.open()
        try:
            for k in range(steps):
                t = k * self.period_s
                await self._tick(t, self.period_s)
                if on_second is not None and k % ticks_per_second == 0:
                    on_second(t)
            k = steps
        except Exception as error:  # one fault path for every cause, see module docstring
            fault = f"{type(error).__name__}: {error}"
        finally:
            await self._stop(t)
        return RunResult(steps=k, t_end=t, fault=fault)

    async def _tick(self, t: float, dt: float) -> None:
        measurement = await self.driver.read()
        # The truth of the same instant as the measurement: the write below advances the plant.
        truth = self._ground_truth() if self.log is not None and self._ground_truth else None
        x_hat = self.sensing.update(measurement.counts, dt)
        x_d, xdd_d = self.reference(t)
        u_requested = self.controller.step(x_hat, x_d, xdd_d, dt)
        u_applied = self.safety.apply(u_requested)
        await self.driver.write(u_applied)
        if self.log is not None:
            self._record(t, truth, measurement, x_hat, x_d, xdd_d, u_requested, u_applied)

    async def _stop(self, t: float) -> None:
        """0 V to the motors, logged as the last command, then release the driver."""
        zero = self.safety.zero()
        try:
            await self.driver.write(zero)
        finally:
            await self.driver.close()
        if self.log is not None:
            self.log.write("/crane/command", t, {"t": t, "u_requested": zero, "u_applied": zero})

    def _record(self, t, truth, measurement, x_hat, x_d, xdd_d, u_requested, u_applied) -> None:
        log = self.log
        if truth is not None:
            log.write("/plant/truth", t, {"t": t, "x": truth})
        log.write("/crane/measurement", t, {
            "t": t,
            "counts": dict(zip(ENCODER_CHANNELS, measurement.counts)),
            "x": x_hat,
            "limit_switches": dict(zip(LIMIT_SWITCHES, measurement.limit_switches)),
        })
        log.write("/crane/reference", t, {"t": t, "x_d": x_d, "xdd_d": xdd_d})
        log.write("/crane/command", t, {"t": t, "u_requested": u_requested, "u_applied": u_applied})
        if self._adaptive:
            c = self.controller
            log.write("/controller/adaptation", t, {
                "t": t,
                "norm_theta_f": c.norm_theta_f(),
                "norm_theta_g": c.norm_theta_g(),
                "vartheta": c.vartheta,
                "G_hat": c.G_hat,
            })
