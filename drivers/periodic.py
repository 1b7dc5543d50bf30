"""A periodic timer for asyncio that keeps its phase: Linux timerfd, read through the event loop.

Measured on these machines: asyncio's own timers round every wait up to a whole millisecond
(the selector takes math.ceil of the timeout), so sleep-paced loops land anywhere in a 1 ms
period; a periodic timerfd registered with `loop.add_reader` fires within about 0.1-0.2 ms and
its read says how many periods expired, which is exactly what a loop needs to count missed
ticks. Python 3.11 has no os.timerfd_create, so the three libc calls go through ctypes.
"""
from __future__ import annotations

import asyncio
import ctypes
import math
import os
import time

_CLOCK_MONOTONIC = 1
_TFD_TIMER_ABSTIME = 1


class _Timespec(ctypes.Structure):
    _fields_ = [("tv_sec", ctypes.c_long), ("tv_nsec", ctypes.c_long)]


class _Itimerspec(ctypes.Structure):
    _fields_ = [("it_interval", _Timespec), ("it_value", _Timespec)]


def _timespec(seconds: float) -> _Timespec:
    whole = math.floor(seconds)
    return _Timespec(whole, int(round((seconds - whole) * 1e9)))


_libc = ctypes.CDLL(None, use_errno=True)


class PeriodicTimer:
    """Fires every `period_s` on CLOCK_MONOTONIC (time.monotonic's clock), phase-locked.

    `await wait()` returns the number of periods that expired since the previous wait: 1 when
    on time, more when the caller overran (those periods are skipped, never replayed).
    """

    def __init__(self, period_s: float):
        self.period_s = period_s
        self._fd = -1
        self._expired = 0
        self._waiter: asyncio.Future | None = None

    def start(self, first_deadline: float | None = None) -> float:
        """Arm the timer; the first expiry at `first_deadline` (monotonic s). Returns it."""
        first = time.monotonic() + self.period_s if first_deadline is None else first_deadline
        fd = _libc.timerfd_create(_CLOCK_MONOTONIC, os.O_NONBLOCK | os.O_CLOEXEC)
        if fd < 0:
            raise OSError(ctypes.get_errno(), "timerfd_create failed")
        spec = _Itimerspec(_timespec(self.period_s), _timespec(first))
        if _libc.timerfd_settime(fd, _TFD_TIMER_ABSTIME, ctypes.byref(spec), None) != 0:
            os.close(fd)
            raise OSError(ctypes.get_errno(), "timerfd_settime failed")
        self._fd = fd
        asyncio.get_running_loop().add_reader(fd, self._on_expiry)
        return first

    def _on_expiry(self) -> None:
        try:
            self._expired += int.from_bytes(os.read(self._fd, 8), "little")
        except BlockingIOError:
            return
        if self._waiter is not None and not self._waiter.done():
            self._waiter.set_result(None)

    async def wait(self) -> int:
        if self._expired == 0:
            self._waiter = asyncio.get_running_loop().create_future()
            await self._waiter
            self._waiter = None
        expired, self._expired = self._expired, 0
        return expired

    def close(self) -> None:
        if self._fd >= 0:
            asyncio.get_running_loop().remove_reader(self._fd)
            os.close(self._fd)
            self._fd = -1
