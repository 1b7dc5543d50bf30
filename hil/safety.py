"""The safety layer: every voltage on its way to a motor passes through here.

Each tick the loop hands `SafetyLayer.apply` the controller's request and the measurement; it
either returns the voltages to send or raises `SafetyFault`. The checks run in this order:

1. a request or a state estimate that is not finite is a fault, never a command;
2. a measurement whose sample time has stopped advancing is a fault (the driver is stale);
3. a payload swing beyond the trip angle is a fault;
4. each voltage is clipped to its limit;
5. each voltage's rate of change is limited;
6. at a pressed limit switch (a real input, or one emulated from the position), a command
   driving further out is zeroed and one backing out passes;
7. the same at the soft position limits.

Step 4 brings each voltage within its limit; steps 5-7 only move it toward the previous
applied voltage (within the limits too) or to 0. So whatever comes in, what goes out is within
the limits. After a fault the layer stays faulted until `reset()`: a run restarts only on
purpose.

Signs: u1 > 0 drives the trolley toward larger x1, u2 > 0 slews toward larger x5, so at an
axis's max end "further out" is a positive voltage and at its min end a negative one.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from drivers.base import LIMIT_SWITCHES

_PAIRS = ("voltage_limit_v", "slew_rate_v_per_s", "trolley_soft_m", "slew_soft_rad", "trolley_switch_m",
          "slew_switch_rad")  # the fields of SafetyLimits that hold (trolley, slew) or (min, max)
_SWING_ANGLES = ((2, "x3 (in-plane swing)"), (6, "x7 (out-of-plane swing)"))  # index in x_hat, name


@dataclass(frozen=True)
class SafetyLimits:
    """What the layer enforces; index 0 of each pair is the trolley (u1), index 1 the slew (u2)."""

    voltage_limit_v: tuple[float, float]  # |u1|, |u2| <= these
    slew_rate_v_per_s: tuple[float, float] | None  # |du/dt| <= these; None: off
    trolley_soft_m: tuple[float, float]  # (min, max) of x1: beyond, outward commands are zeroed
    slew_soft_rad: tuple[float, float]  # (min, max) of x5, likewise
    trolley_switch_m: tuple[float, float] | None  # emulated switches on x1; None: off
    slew_switch_rad: tuple[float, float] | None  # emulated switches on x5; None: off
    switch_hysteresis_m: float  # an emulated switch releases only this far back inside
    switch_hysteresis_rad: float
    swing_trip_rad: float | None  # |x3| or |x7| above this is a fault; None: off
    stale_after_s: float  # sample time not advancing for longer than this is a fault

    def __post_init__(self):
        """Hold every pair as a tuple of floats, and refuse limits the layer could not enforce.

        (A list straight from a config would leave these frozen limits open to change.)
        """
        for name in _PAIRS:
            if getattr(self, name) is None:
                continue
            pair = tuple(float(v) for v in getattr(self, name))
            if len(pair) != 2:
                raise ValueError(f"{name} must have two values: {pair}")
            object.__setattr__(self, name, pair)
        if not all(0.0 < v < math.inf for v in self.voltage_limit_v):
            raise ValueError(f"voltage_limit_v must be positive and finite: {self.voltage_limit_v}")
        if self.slew_rate_v_per_s is not None and not all(r > 0.0 for r in self.slew_rate_v_per_s):
            raise ValueError(f"slew_rate_v_per_s must be positive, or None: {self.slew_rate_v_per_s}")
        for name in ("trolley_soft_m", "slew_soft_rad", "trolley_switch_m", "slew_switch_rad"):
            pair = getattr(self, name)
            if pair is not None and not -math.inf < pair[0] < pair[1] < math.inf:
                raise ValueError(f"{name} must be finite (min, max) with min < max: {pair}")
        for name in ("switch_hysteresis_m", "switch_hysteresis_rad"):
            if not 0.0 <= getattr(self, name) < math.inf:
                raise ValueError(f"{name} must be zero or positive and finite: {getattr(self, name)}")
        if self.swing_trip_rad is not None and not self.swing_trip_rad > 0.0:
            raise ValueError(f"swing_trip_rad must be positive, or None: {self.swing_trip_rad}")
        if not self.stale_after_s > 0.0:
            raise ValueError(f"stale_after_s must be positive: {self.stale_after_s}")


class SafetyEvent(NamedTuple):
    """Something the layer did, for the log: recorded when it starts, not on every tick."""

    t: float  # the loop's clock at the tick it happened, s
    event: str  # "voltage_clamped", "slew_rate_limited", "limit_switch_block", "soft_limit_block", or a fault's event
    detail: str
    fault: bool  # True: the run stops here


class SafetyFault(RuntimeError):
    """A condition that stops the run: motors to zero, cause recorded, controller stopped."""

    def __init__(self, event: str, detail: str):
        super().__init__(event, detail)  # both in args, so the fault survives pickling
        self.event = event
        self.detail = detail

    def __str__(self) -> str:
        return f"{self.event}: {self.detail}"


class SafetyLayer:
    """Between the controller and every driver: `apply` each tick, `zero` to stop, `reset` to restart."""

    def __init__(self, limits: SafetyLimits):
        self.limits = limits
        self._events: list[SafetyEvent] = []
        rates = limits.slew_rate_v_per_s or (None, None)
        self._trolley = _Axis("u1 (trolley)", "x1", "m", LIMIT_SWITCHES[0:2], limits.voltage_limit_v[0],
                              rates[0], limits.trolley_soft_m, limits.trolley_switch_m,
                              limits.switch_hysteresis_m, self._record)
        self._slew = _Axis("u2 (slew)", "x5", "rad", LIMIT_SWITCHES[2:4], limits.voltage_limit_v[1],
                           rates[1], limits.slew_soft_rad, limits.slew_switch_rad,
                           limits.switch_hysteresis_rad, self._record)
        self._applied = np.zeros(2)  # the buffer handed back; the axes keep their own copy
        self.reset()

    @property
    def voltage_limit(self) -> tuple[float, float]:
        return self.limits.voltage_limit_v

    def reset(self) -> None:
        """An explicit restart: forget the fault, the previous voltages, switch latches and sample times."""
        self._fault: str | None = None  # "event: detail" of the fault that tripped the layer
        # Nothing is fresh yet: the first sample time seen counts as an advance.
        self._newest_sample_time = -math.inf
        self._fresh_at_t = -math.inf
        self._trolley.reset()
        self._slew.reset()
        self._applied[:] = 0.0

    def apply(self, t: float, u_requested: np.ndarray, x_hat: np.ndarray,
              limit_switches: tuple[bool, bool, bool, bool], sample_time: float, dt: float) -> np.ndarray:
        """The voltages to send for the controller's request (a buffer, overwritten next call).

        t is the loop's clock and dt the time since the previous tick, both s; sample_time is
        the driver's time stamp of the measurement behind x_hat; limit_switches is in
        `LIMIT_SWITCHES` order. Raises `SafetyFault` instead of returning an unsafe command.
        """
        if self._fault is not None:
            raise SafetyFault("faulted", f"tripped earlier on {self._fault}; reset() to restart")
        u1, u2 = u_requested.tolist()
        x = x_hat.tolist()
        self._check_finite(t, u1, u2, x)
        self._check_fresh(t, sample_time)
        self._check_swing(t, x)
        trolley_min, trolley_max, slew_min, slew_max = limit_switches
        self._applied[0] = self._trolley.command(t, u1, x[0], trolley_min, trolley_max, dt)
        self._applied[1] = self._slew.command(t, u2, x[4], slew_min, slew_max, dt)
        return self._applied

    def zero(self) -> np.ndarray:
        """0 V on every motor, for a stop; the next command ramps up from 0 (works while faulted)."""
        self._trolley.stop()
        self._slew.stop()
        self._applied[:] = 0.0
        return self._applied

    def pop_events(self) -> list[SafetyEvent]:
        """The events since the previous call, oldest first."""
        events, self._events = self._events, []
        return events

    def _check_finite(self, t: float, u1: float, u2: float, x: list[float]) -> None:
        if not (math.isfinite(u1) and math.isfinite(u2)):
            raise self._trip(t, "controller_fault", "controller output is not finite: "
                             + _name_non_finite((u1, u2), "u"))
        if not all(map(math.isfinite, x)):
            raise self._trip(t, "sensor_fault", "state estimate is not finite: " + _name_non_finite(x, "x"))

    def _check_fresh(self, t: float, sample_time: float) -> None:
        """A sample time that stops advancing means the driver keeps handing over an old measurement."""
        if sample_time > self._newest_sample_time:
            self._newest_sample_time = sample_time
            self._fresh_at_t = t
            return
        stuck_for = t - self._fresh_at_t
        if not stuck_for <= self.limits.stale_after_s:  # written so that a NaN clock trips too
            raise self._trip(t, "stale_measurement",
                             f"sample time {sample_time} s has not advanced for {stuck_for:.6g} s "
                             f"(limit {self.limits.stale_after_s} s)")

    def _check_swing(self, t: float, x: list[float]) -> None:
        trip = self.limits.swing_trip_rad
        if trip is None:
            return
        for index, name in _SWING_ANGLES:
            if abs(x[index]) > trip:
                raise self._trip(t, "swing_trip", f"{name} = {x[index]:.6g} rad is beyond {trip} rad")

    def _trip(self, t: float, event: str, detail: str) -> SafetyFault:
        """Record a fault and latch the layer into the faulted state; the caller raises what this returns."""
        self._events.append(SafetyEvent(t, event, detail, True))
        self._fault = f"{event}: {detail}"
        return SafetyFault(event, detail)

    def _record(self, t: float, event: str, detail: str) -> None:
        self._events.append(SafetyEvent(t, event, detail, False))


class _Axis:
    """One motor's steps 4-7 (clip, rate limit, switches, soft limits) and what they remember between ticks."""

    def __init__(self, name: str, position_name: str, unit: str, switch_names: tuple[str, str],
                 voltage_limit: float, rate_limit: float | None, soft: tuple[float, float],
                 switch_positions: tuple[float, float] | None, hysteresis: float, record):
        self.name = name  # "u1 (trolley)"
        self._position_name = position_name  # "x1"
        self._unit = unit
        self._switch_names = switch_names  # (min end, max end), as in LIMIT_SWITCHES
        self._limit = voltage_limit
        self._rate_limit = rate_limit
        self._soft_min, self._soft_max = soft
        self._emulated = None if switch_positions is None else (
            _EmulatedSwitch(switch_positions[0], hysteresis, at_max=False),
            _EmulatedSwitch(switch_positions[1], hysteresis, at_max=True))
        self._record = record
        self._clamping = _Onset()
        self._rate_limiting = _Onset()
        self._switch_blocking = _Onset()
        self._soft_blocking = _Onset()
        self.reset()

    def reset(self) -> None:
        self.stop()
        if self._emulated is not None:
            for switch in self._emulated:
                switch.pressed = False

    def stop(self) -> None:
        """0 V was sent: the rate limit starts from 0 and anything limiting now is a new event."""
        self._previous = 0.0  # the last voltage sent, a float of our own: callers may write into the buffer
        for onset in (self._clamping, self._rate_limiting, self._switch_blocking, self._soft_blocking):
            onset.active = False

    def command(self, t: float, u: float, position: float, real_min: bool, real_max: bool, dt: float) -> float:
        """The voltage to send for a finite request u, given this axis's position and real switch inputs."""
        u = self._clip(t, u)
        u = self._limit_rate(t, u, dt)
        u = self._stop_at_switches(t, u, position, real_min, real_max)
        u = self._stop_at_soft_limits(t, u, position)
        self._previous = u
        return u

    def _clip(self, t: float, u: float) -> float:
        clipped = min(max(u, -self._limit), self._limit)
        if self._clamping.starts(clipped != u):
            self._record(t, "voltage_clamped", f"{self.name} requested {u:.6g} V, limit {self._limit} V")
        return clipped

    def _limit_rate(self, t: float, u: float, dt: float) -> float:
        if self._rate_limit is None:
            return u
        previous = self._previous
        if dt > 0.0:
            most = self._rate_limit * dt
            limited = min(max(u, previous - most), previous + most)
        else:  # no time has passed (or dt is NaN): the voltage may not change at all
            limited = previous
        if self._rate_limiting.starts(limited != u):
            self._record(t, "slew_rate_limited", f"{self.name} from {previous:.6g} V toward {u:.6g} V "
                         f"with dt = {dt:.6g} s, limit {self._rate_limit} V/s")
        return limited

    def _stop_at_switches(self, t: float, u: float, position: float, real_min: bool, real_max: bool) -> float:
        # The latches follow the position every tick, whatever the command, so the hysteresis holds.
        if self._emulated is None:
            emulated_min = emulated_max = False
        else:
            emulated_min = self._emulated[0].update(position)
            emulated_max = self._emulated[1].update(position)
        end, real, emulated = None, False, False  # the end whose switch blocks u (0 min, 1 max), pressed how
        if u > 0.0 and (real_max or emulated_max):
            end, real, emulated = 1, real_max, emulated_max
        elif u < 0.0 and (real_min or emulated_min):
            end, real, emulated = 0, real_min, emulated_min
        if self._switch_blocking.starts(end is not None):
            sources = ["real input"] if real else []
            if emulated:
                sources.append(f"emulated at {self._emulated[end].position} {self._unit}")
            self._record(t, "limit_switch_block", f"{self._switch_names[end]} pressed ({' and '.join(sources)}) "
                         f"at {self._position_name} = {position:.6g} {self._unit}: {self.name} = {u:.6g} V zeroed")
        return u if end is None else 0.0

    def _stop_at_soft_limits(self, t: float, u: float, position: float) -> float:
        limit = None  # the soft limit u would drive further past
        if u > 0.0 and position >= self._soft_max:
            limit = self._soft_max
        elif u < 0.0 and position <= self._soft_min:
            limit = self._soft_min
        if self._soft_blocking.starts(limit is not None):
            self._record(t, "soft_limit_block", f"{self._position_name} = {position:.6g} {self._unit} at or past "
                         f"the soft limit {limit} {self._unit}: {self.name} = {u:.6g} V zeroed")
        return u if limit is None else 0.0


class _EmulatedSwitch:
    """A limit switch made from the position estimate, for rigs and drivers that have none.

    It presses when the position reaches the switch and releases only once the position is
    `hysteresis` back inside, so encoder noise at the switch cannot toggle it every tick.
    """

    def __init__(self, position: float, hysteresis: float, at_max: bool):
        self.position = position
        self._outward = 1.0 if at_max else -1.0  # at the min end, "further out" is smaller positions
        self._press_at = self._outward * position
        self._release_at = self._press_at - hysteresis
        self.pressed = False

    def update(self, position: float) -> bool:
        """Whether the switch is pressed, now the axis is at this position."""
        distance_out = self._outward * position
        if distance_out >= self._press_at:
            self.pressed = True
        elif distance_out <= self._release_at:
            self.pressed = False
        return self.pressed


class _Onset:
    """Whether a condition held on the previous tick, so it is logged when it starts, not every tick."""

    __slots__ = ("active",)

    def __init__(self):
        self.active = False

    def starts(self, active: bool) -> bool:
        """Note whether the condition holds now; True if it did not on the previous tick."""
        started = active and not self.active
        self.active = active
        return started


def _name_non_finite(values, prefix: str) -> str:
    """The entries that are not finite, numbered from 1 as in the paper: "x3 = nan, x7 = inf"."""
    return ", ".join(f"{prefix}{i} = {v}" for i, v in enumerate(values, start=1) if not math.isfinite(v))
