"""The adapter for Quanser's own HIL API, against a fake `quanser.hardware`.

Quanser's Python API is not on PyPI, so these tests inject a module with the real API's class
and method names and argument shapes (numpy arrays of channel numbers, numpy buffers of the
types the API takes). They show what the driver asks of the API, not that a real card answers.
"""
from __future__ import annotations

import asyncio
import sys
import types

import numpy as np
import pytest

from drivers.base import DriverContext, DriverError, DriverOptionError
from drivers.registry import driver_class
from hil import build
from hil.loop import ControlLoop
from hil.pacing import LockstepPacer

CHANNELS = 8  # a Q8-USB: 8 encoder inputs, 8 analog outputs, 8 digital inputs


class FakeHILError(Exception):
    def __init__(self, message: str):
        super().__init__(message)
        self._message = message

    def get_error_message(self) -> str:
        return self._message


class FakeHIL:
    """The calls the driver makes, checked for the shapes the real API takes."""

    opened: list[FakeHIL] = []

    def __init__(self):
        self.card = None
        self.counts = np.zeros(CHANNELS, dtype=np.int32)
        self.digital = np.zeros(CHANNELS, dtype=np.int8)
        self.analog = np.full(CHANNELS, np.nan)  # never written
        self.expiration = np.full(CHANNELS, np.nan)
        self.analog_writes: list[dict[int, float]] = []
        self.watchdog_timeout = None  # None: stopped
        self.expired = False
        self.fail_writes = False

    def open(self, card_type: str, card_identifier: str) -> None:
        assert isinstance(card_type, str) and isinstance(card_identifier, str)
        self.card = (card_type, card_identifier)
        FakeHIL.opened.append(self)

    def close(self) -> None:
        self.card = None

    def read_encoder(self, channels, num_channels, buffer) -> None:
        _check(channels, num_channels, buffer, np.int32)
        buffer[:] = self.counts[channels]

    def read_digital(self, channels, num_channels, buffer) -> None:
        _check(channels, num_channels, buffer, np.int8)
        buffer[:] = self.digital[channels]

    def write_analog(self, channels, num_channels, buffer) -> None:
        _check(channels, num_channels, buffer, np.float64)
        if self.fail_writes:
            raise FakeHILError("the card is unplugged")
        if self.expired:
            raise FakeHILError("the watchdog has expired")
        self.analog[channels] = buffer
        self.analog_writes.append(dict(zip(channels.tolist(), buffer.tolist())))

    def watchdog_set_analog_expiration_state(self, channels, num_channels, buffer) -> None:
        _check(channels, num_channels, buffer, np.float64)
        self.expiration[channels] = buffer

    def watchdog_start(self, timeout: float) -> None:
        if self.expired:
            raise FakeHILError("the watchdog has expired")
        self.watchdog_timeout = timeout

    def watchdog_reload(self) -> bool:
        return not self.expired

    def watchdog_stop(self) -> None:
        self.watchdog_timeout = None

    def watchdog_clear(self) -> None:
        self.expired = False
        self.watchdog_timeout = None

    def watchdog_is_expired(self) -> bool:
        return self.expired

    def expire(self) -> None:
        """What the card does when nobody reloads the watchdog in time."""
        self.expired = True
        self.analog[:] = np.where(np.isnan(self.expiration), self.analog, self.expiration)


def _check(channels, num_channels, buffer, dtype) -> None:
    assert isinstance(channels, np.ndarray) and channels.dtype == np.uint32
    assert isinstance(buffer, np.ndarray) and buffer.dtype == dtype
    assert num_channels == len(channels) == len(buffer)


@pytest.fixture
def quanser(monkeypatch):
    """`quanser.hardware` as the fake; yields the list of cards opened."""
    package, hardware = types.ModuleType("quanser"), types.ModuleType("quanser.hardware")
    hardware.HIL, hardware.HILError = FakeHIL, FakeHILError
    package.hardware = hardware
    monkeypatch.setitem(sys.modules, "quanser", package)
    monkeypatch.setitem(sys.modules, "quanser.hardware", hardware)
    FakeHIL.opened = []
    return FakeHIL.opened


REWIRED = {"encoder_channels": [7, 6, 5, 4, 3], "analog_channels": [5, 2],
           "digital_channels": [0, 2, 4, 6], "amplifier_gain": [2.0, 4.0]}


def quanser_driver(**options):
    context = DriverContext(period_s=0.001, pacing="timer", realtime=True)
    return driver_class("quanser")(context, **{"card_type": "q8_usb", **options})


def test_the_channel_map_and_scaling_are_the_serial_boards(quanser):
    driver = quanser_driver(**REWIRED)

    async def scenario():
        await driver.open()
        card = quanser[0]
        assert card.card == ("q8_usb", "0")
        card.counts[:] = np.arange(CHANNELS) * 100
        card.digital[[2, 6]] = 1
        await driver.configure()
        np.testing.assert_array_equal(card.expiration[[5, 2]], [0.0, 0.0])
        await driver.activate()
        assert card.watchdog_timeout == 0.1
        measurement = await driver.read()
        assert measurement.counts == (700, 600, 500, 400, 300)
        assert measurement.limit_switches == (False, True, False, True)
        await driver.write(np.array([3.0, -2.0]))
        assert card.analog_writes[-1] == {5: 1.5, 2: -0.5}  # over the gains, on the mapped outputs
        await driver.write(np.array([30.0, 0.0]))
        assert card.analog_writes[-1] == {5: 10.0, 2: 0.0}  # clipped to the output range
        await driver.deactivate()
        assert card.analog_writes[-1] == {5: 0.0, 2: 0.0} and card.watchdog_timeout is None
        await driver.close()
        assert card.card is None

    asyncio.run(scenario())


def test_an_expired_watchdog_is_a_driver_error_and_the_card_stays_protected(quanser):
    driver = quanser_driver()

    async def scenario():
        await driver.open()
        await driver.configure()
        await driver.activate()
        await driver.write(np.array([1.0, 1.0]))
        card = quanser[0]
        card.expire()
        with pytest.raises(DriverError, match="board watchdog expired"):
            await driver.write(np.array([1.0, 1.0]))
        np.testing.assert_array_equal(card.analog[[0, 1]], [0.0, 0.0])
        await driver.write(np.array([0.0, 0.0]))  # at 0 V already: nothing to refuse
        await driver.safe_state()
        await driver.deactivate()
        assert card.expired  # for the next configure to clear
        await driver.configure()
        assert not card.expired
        await driver.close()

    asyncio.run(scenario())


def test_hil_errors_become_driver_errors_and_safe_state_never_raises(quanser):
    driver = quanser_driver()

    async def scenario():
        await driver.open()
        await driver.configure()
        await driver.activate()
        quanser[0].fail_writes = True
        with pytest.raises(DriverError, match="HIL write failed: the card is unplugged"):
            await driver.write(np.array([1.0, 1.0]))
        await driver.safe_state()
        await driver.close()

    asyncio.run(scenario())


def test_the_runtime_loop_drives_the_card(quanser, tuned_config):
    """A short closed loop through the runtime's safety layer: every write within range, 0 V last."""
    driver = quanser_driver()
    loop = ControlLoop(driver, build.sensing(tuned_config), build.reference(tuned_config),
                       build.controller(tuned_config), build.safety(tuned_config),
                       LockstepPacer(tuned_config.control_period_s), gap_limit_s=float("inf"))
    result = asyncio.run(loop.run(0.1))
    assert result.fault is None, result.fault
    writes = np.array([[write[0], write[1]] for write in quanser[0].analog_writes])
    assert len(writes) > 100 and np.abs(writes).max() <= 10.0
    assert np.abs(writes).max() > 0.0
    np.testing.assert_array_equal(writes[-1], [0.0, 0.0])


def test_without_quanser_the_driver_is_a_config_error_saying_why(monkeypatch):
    monkeypatch.setitem(sys.modules, "quanser", None)  # import quanser fails
    with pytest.raises(DriverOptionError, match="not from PyPI"):
        quanser_driver()


@pytest.mark.parametrize("options, message", [
    ({"card_type": None}, "card_type"),
    ({"card_identifier": 0}, "card_identifier"),
    ({"watchdog_s": 0}, "watchdog_s"),
    ({"analog_channels": [1]}, "analog_channels"),
    ({"port": "/dev/ttyUSB0"}, "unknown option"),
])
def test_the_driver_refuses_bad_options_by_name(quanser, options, message):
    with pytest.raises(DriverOptionError, match=message):
        quanser_driver(**options)
