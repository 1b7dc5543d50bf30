"""Which way the rig's signals run: each encoder's sign, each motor's sign, each limit switch's
active level, so that a rig is configured, not rewired.

An encoder mounted the other way round counts down where the crane model counts up; a motor
with its leads swapped drives the trolley the other way for the same voltage; a limit switch
wired normally closed to a pulled-up input (a common, fail-safe wiring: a broken wire reads as
pressed) reads low when pressed. The options, with defaults that change nothing:

    encoder_sign: [1, 1, 1, 1, 1]   # +1 or -1: trolley, slew, cable, swing_in_plane, swing_out_of_plane
    motor_sign: [1, 1]              # +1 or -1: trolley, slew (-1: the voltage sent is inverted)
    limit_switch_active: high       # a pressed switch's level, high or low: one for all four, or
                                    # a list for trolley_min, trolley_max, slew_min, slew_max

Every conversion is its own inverse (a sign flip, an exclusive or), so one call maps the rig's
raw signals to the model's and back: a driver applies it to what it reads and what it writes,
an emulator to what its rig presents and what its motors receive.

Any driver can take these options in three lines, its options model subclassing
`drivers.options.PolarityOptions` (the board drivers get them through drivers/daq/channel_map.py):

    self.polarity = Polarity.from_options(self.options)      # in __init__, once the options are parsed
    return Measurement(t, self.polarity.counts(counts), self.polarity.limit_switches(levels))  # in read
    trolley, slew = self.polarity.voltages(voltages)                          # in write
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, ClassVar, Sequence

import numpy as np

from drivers.base import ENCODER_CHANNELS, LIMIT_SWITCHES
from drivers.options import MOTORS, PolarityOptions


@dataclass(frozen=True)
class Polarity:
    encoder_sign: tuple[int, ...] = (1,) * len(ENCODER_CHANNELS)
    motor_sign: tuple[int, ...] = (1,) * len(MOTORS)
    switch_active_low: tuple[bool, ...] = (False,) * len(LIMIT_SWITCHES)
    # The defaults, as most rigs are wired: counts pass as they are (a read every tick).
    _counts_as_wired: bool = field(init=False, repr=False, compare=False)

    OPTIONS: ClassVar[tuple[str, ...]] = tuple(PolarityOptions.model_fields)

    @classmethod
    def from_options(cls, options: dict[str, Any] | PolarityOptions) -> Polarity:
        """The polarity given by the keys of OPTIONS in `options` (others are left to the caller),
        or by validated options; DriverOptionError names a bad one."""
        if not isinstance(options, PolarityOptions):
            options = PolarityOptions.parse(options, ignore_others=True)
        active = options.limit_switch_active
        levels = [active] * len(LIMIT_SWITCHES) if isinstance(active, str) else active
        return cls(encoder_sign=tuple(options.encoder_sign), motor_sign=tuple(options.motor_sign),
                   switch_active_low=tuple(level == "low" for level in levels))

    def __post_init__(self):
        object.__setattr__(self, "_counts_as_wired", all(sign == 1 for sign in self.encoder_sign))

    def counts(self, counts: Sequence[int]) -> tuple[int, ...]:
        """ENCODER_CHANNELS-ordered counts with each encoder's sign applied (raw <-> model)."""
        if self._counts_as_wired and len(counts) == len(self.encoder_sign):
            return tuple(counts)
        return tuple([count * sign for count, sign in zip(counts, self.encoder_sign, strict=True)])

    def limit_switches(self, states: Sequence[int]) -> tuple[bool, ...]:
        """Input levels -> pressed, or pressed -> input levels (LIMIT_SWITCHES order; bools or 0/1)."""
        return tuple([bool(state) != low
                      for state, low in zip(states, self.switch_active_low, strict=True)])

    def voltages(self, volts: Sequence[float] | np.ndarray) -> list[float]:
        """[trolley, slew] volts with each motor's sign applied (model <-> what its amplifier gets)."""
        trolley, slew = volts
        trolley_sign, slew_sign = self.motor_sign
        return [float(trolley) * trolley_sign, float(slew) * slew_sign]

