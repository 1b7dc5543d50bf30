"""The simulated crane: eqs (22)-(26) with delayed states, integrated by fixed-step RK4.

`SimulatedCrane` behaves toward the rest of the system as the rig does: it takes motor voltages
and reports encoder counts and limit-switch states. Its exact state (`truth`) exists for logs
and tests; no controller is ever fed it. The simulated driver and the hardware emulators share
this one class.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Sequence

import numba
import numpy as np

from drivers.crane_model import CraneParameters, drift_and_gain

ENCODER_CHANNELS = ("trolley", "slew", "cable", "swing_in_plane", "swing_out_of_plane")
LIMIT_SWITCHES = ("trolley_min", "trolley_max", "slew_min", "slew_max")


@dataclass(frozen=True)
class Wave:
    """a * wave(omega t) * exp(-decay t): the shape of the paper's h_q(t) and d_q(t), Section IV."""

    amplitude: float = 0.0
    omega: float = 1.0
    wave: str = "sin"  # "sin" or "cos"
    decay: float = 0.0


class Waves:
    """h_1..h_4 and d_1..d_4 at any time, evaluated by a compiled kernel in a fraction of a
    microsecond: nothing is tabulated ahead, so no step pays for the steps to come."""

    def __init__(self, delay_gains: Sequence[Wave], disturbances: Sequence[Wave]):
        waves = tuple(delay_gains) + tuple(disturbances)
        self._parameters = np.array([[w.amplitude, w.omega, w.wave == "cos", w.decay]
                                     for w in waves])
        self._values = np.empty(len(waves))

    def at(self, t: float) -> list[float]:
        """[h_1..h_4, d_1..d_4] at t."""
        evaluate_waves(self._parameters, t, self._values)
        return self._values.tolist()


@numba.njit(cache=True)
def evaluate_waves(parameters, t, out):
    """out[i] = a_i * (cos if cosine_i else sin)(omega_i t) * exp(-decay_i t), one row of
    parameters = (a, omega, cosine, decay) per wave."""
    for i in range(parameters.shape[0]):
        amplitude, omega, cosine, decay = parameters[i]
        carrier = math.cos(omega * t) if cosine else math.sin(omega * t)
        out[i] = amplitude * carrier * math.exp(-decay * t)


class DelayedPositions:
    """x_{2q-1}(t - tau_q) of the four subsystems, from a ring buffer of past positions.

    Positions are stored once per step (t = k h) and read at RK4 stage times (t = i h/2) by
    linear interpolation. Before t = 0 the history is phi(t) = 0, the paper's initial function;
    a read a hair past the newest sample (tau = 0, or rounding) holds the newest.
    """

    def __init__(self, tau: Sequence[float], step: float):
        self.tau = tuple(tau)
        self.step = step
        self._size = int(math.ceil(max(self.tau) / step)) + 2
        self._ring: list[Sequence[float]] = [(0.0, 0.0, 0.0, 0.0)] * self._size
        self._newest = -1  # k of the newest stored sample x(k h)

    def push(self, positions: Sequence[float]) -> None:
        """Store [x1, x3, x5, x7] at the next grid time (k h, k = 0, 1, ...)."""
        self._newest += 1
        self._ring[self._newest % self._size] = positions

    def at(self, t: float) -> list[float]:
        """[x1(t - tau_1), x3(t - tau_2), x5(t - tau_3), x7(t - tau_4)]."""
        ring, size, newest = self._ring, self._size, self._newest
        delayed = []
        for q, tau in enumerate(self.tau):
            when = (t - tau) / self.step
            if when < 0.0:
                delayed.append(0.0)
                continue
            k = int(when)
            if k >= newest:
                delayed.append(ring[newest % size][q])
                continue
            a = ring[k % size][q]
            delayed.append(a + (when - k) * (ring[(k + 1) % size][q] - a))
        return delayed


@dataclass(frozen=True)
class PlantConfig:
    """Everything the simulated crane needs, in plain values (built from the YAML by `hil`)."""

    parameters: CraneParameters
    tau: Sequence[float]  # delay of subsystem q's own position, s (eq 28)
    delay_gains: Sequence[Wave]  # h_q(t)
    disturbances: Sequence[Wave]  # d_q(t)
    step: float  # RK4 step, s
    counts_per_unit: Sequence[float]  # per ENCODER_CHANNELS entry: counts per m or per rad
    trolley_switches: tuple[float, float]  # positions (m) where the trolley's switches trip
    slew_switches: tuple[float, float]  # angles (rad) where the slew switches trip
    initial_state: Sequence[float] = (0.0,) * 8
    disturbance_noise_std: float = 0.0  # white noise added to every d_q, m/s^2 or rad/s^2
    seed: int = 0


class SimulatedCrane:
    """The nonlinear delayed crane of eqs (22)-(26) in the matrix form (28).

    Voltages are held constant across a step (zero-order hold, as a DAC does). Delayed positions
    x_{2q-1}(t - tau_q) come from `DelayedPositions`.
    """

    def __init__(self, config: PlantConfig):
        for tau in config.tau:
            if 0.0 < tau < config.step:
                raise ValueError(f"delay {tau} s is shorter than the plant step {config.step} s")
        self.config = config
        self._parameters = config.parameters
        self.reset()
        # Compile the step (or load it from numba's cache) now, not in a real-time loop's tick.
        rk4_step(self.x.copy(), self._u, self._w, self._parameters, config.step)

    def reset(self) -> None:
        c = self.config
        self.t = 0.0
        self._steps = 0
        self.x = np.array(c.initial_state, dtype=float)
        self.voltages = [0.0, 0.0]
        self._u = np.zeros(2)
        self._history = DelayedPositions(c.tau, c.step)
        self._waves = Waves(c.delay_gains, c.disturbances)
        self._rng = np.random.default_rng(c.seed)
        self._store_history()
        self._w_now = self._exogenous(0)
        self._w = np.zeros((3, 4))  # the exogenous terms at t, t + h/2 and t + h of a step

    def _store_history(self) -> None:
        self._history.push(self.x[0::2].tolist())

    def apply(self, voltages) -> None:
        """Set the motor voltages (V) held from now on: [trolley, slew]."""
        self.voltages = [float(voltages[0]), float(voltages[1])]
        self._u[:] = self.voltages

    def advance_to(self, t: float) -> None:
        """Integrate up to time t (the last whole step at or before it; a remainder waits)."""
        end_step = int(t / self.config.step + 1e-9)
        while self._steps < end_step:
            self._rk4_step()

    def _rk4_step(self) -> None:
        k = self._steps
        # Exogenous terms at t, t + h/2 (for k2 and k3) and t + h. With tau >= h the delayed
        # positions they read are in the history already, so t + h's serve the next step too.
        w = self._w
        w[0] = self._w_now
        w[1] = self._exogenous(2 * k + 1)
        self._w_now = self._exogenous(2 * k + 2)
        w[2] = self._w_now
        if self.config.disturbance_noise_std > 0.0:
            w += self._rng.normal(0.0, self.config.disturbance_noise_std, 4)
        rk4_step(self.x, self._u, w, self._parameters, self.config.step)
        self._steps += 1
        self.t = self._steps * self.config.step
        self._store_history()

    def _exogenous(self, half_steps: int) -> list[float]:
        """h_q(t) x_{2q-1}(t - tau_q) + d_q(t), q = 1..4, at t = half_steps * h/2."""
        t = half_steps * 0.5 * self.config.step
        waves = self._waves.at(t)
        delayed = self._history.at(t)
        return [waves[q] * delayed[q] + waves[4 + q] for q in range(4)]

    def truth(self) -> np.ndarray:
        """The exact state, for logging and tests only."""
        return self.x.copy()

    def encoder_counts(self) -> tuple[int, int, int, int, int]:
        """Counts on (trolley, slew, cable, in-plane swing, out-of-plane swing)."""
        cpu = self.config.counts_per_unit
        x = self.x.tolist()
        positions = (x[0], x[4], self.config.parameters.L, x[2], x[6])
        return tuple([round(v * k) for v, k in zip(positions, cpu)])

    def limit_switches(self) -> tuple[bool, bool, bool, bool]:
        """(trolley_min, trolley_max, slew_min, slew_max): a switch is pressed at or past its position."""
        lo_t, hi_t = self.config.trolley_switches
        lo_s, hi_s = self.config.slew_switches
        x1, x5 = float(self.x[0]), float(self.x[4])
        return (x1 <= lo_t, x1 >= hi_t, x5 <= lo_s, x5 >= hi_s)


@numba.njit(cache=True)
def rk4_step(x, u, w, p, h):
    """One classical RK4 step of eqs (22)-(26) over h, in place on x (8,), compiled.

    u (2,) is held over the step; w (3, 4) holds the exogenous terms of the four subsystems
    at t, t + h/2 and t + h.
    """
    k1 = _derivative(x, u, w[0], p)
    k2 = _derivative(x + 0.5 * h * k1, u, w[1], p)
    k3 = _derivative(x + 0.5 * h * k2, u, w[1], p)
    k4 = _derivative(x + h * k3, u, w[2], p)
    x += h / 6.0 * (k1 + 2.0 * (k2 + k3) + k4)


@numba.njit(cache=True)
def _derivative(x, u, w, p):
    """x' of eqs (22)-(26): x_{2q}' = f_q + g_q u + w_q, w_q the exogenous terms (and noise)."""
    f1, f2, f3, f4, g11, g21, g22, g32, g42 = drift_and_gain(p, x[0], x[2], x[6])
    return np.array([
        x[1], f1 + g11 * u[0] + w[0],
        x[3], f2 + g21 * u[0] + g22 * u[1] + w[1],
        x[5], f3 + g32 * u[1] + w[2],
        x[7], f4 + g42 * u[1] + w[3],
    ])
