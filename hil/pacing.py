"""What the loop waits on between ticks, and whose clock it reads.

Every pacer has `start() -> first deadline`, `await wait() -> deadlines expired since the last
wait` (1 on time, more after an overrun: those are skipped, never run back to back), `now()`
and `close()`. Tick n's deadline is first + n * period.

- `LockstepPacer`: no waiting; simulated time advances one period per tick.
- `TimerPacer`: a phase-locked periodic timer (Linux timerfd).
- `DriverPacer`: the driver's read blocks until its next sample (a hardware-clocked board
  read, a CAN sync); the loop only measures, so lateness is not defined.
- `SleepPacer`: absolute-deadline asyncio.sleep, the naive way; kept for the benchmark.
"""
from __future__ import annotations

import asyncio
import time

from drivers.periodic import PeriodicTimer


class LockstepPacer:
    """Simulated time: tick n is at n * period, with no wait and no lateness."""

    measures_lateness = True

    def __init__(self, period_s: float):
        self.period_s = period_s
        self._ticks = -1

    def start(self) -> float:
        self._ticks = -1
        return 0.0

    async def wait(self) -> int:
        self._ticks += 1
        return 1

    def now(self) -> float:
        return self._ticks * self.period_s

    def close(self) -> None:
        pass


class TimerPacer:
    measures_lateness = True

    def __init__(self, period_s: float):
        self.period_s = period_s
        self._timer = PeriodicTimer(period_s)

    def start(self) -> float:
        return self._timer.start()

    async def wait(self) -> int:
        return await self._timer.wait()

    def now(self) -> float:
        return time.monotonic()

    def close(self) -> None:
        self._timer.close()


class DriverPacer:
    """The driver paces: each tick starts as soon as the previous one ends (its read blocks)."""

    measures_lateness = False

    def __init__(self, period_s: float):
        self.period_s = period_s

    def start(self) -> float:
        return time.monotonic()

    async def wait(self) -> int:
        return 1

    def now(self) -> float:
        return time.monotonic()

    def close(self) -> None:
        pass


class SleepPacer:
    """asyncio.sleep to absolute deadlines (asyncio rounds each wait up to whole ms)."""

    measures_lateness = True

    def __init__(self, period_s: float):
        self.period_s = period_s
        self._first = 0.0
        self._index = -1

    def start(self) -> float:
        self._first = time.monotonic() + self.period_s
        self._index = -1
        return self._first

    async def wait(self) -> int:
        now = time.monotonic()
        upcoming = max(self._index + 1, int((now - self._first) // self.period_s) + 1)
        expired, self._index = upcoming - self._index, upcoming
        await asyncio.sleep(self._first + upcoming * self.period_s - now)
        return expired

    def now(self) -> float:
        return time.monotonic()

    def close(self) -> None:
        pass
