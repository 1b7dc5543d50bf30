"""The real-time loop at 1 kHz against the simulated driver, beside a naive loop and cyclictest.

    python benchmarks/bench_loop.py [SECONDS]   (default 20)

Runs, one after another in this process: the loop paced by timerfd with the log off and on,
the same loop paced by absolute-deadline asyncio.sleep (the naive way), and, where Debian's
rt-tests is installed, `cyclictest` at the same period as this machine's floor. For each it
prints lateness (how late each tick started after its deadline) median and p99, and missed
deadlines (for cyclictest: wake-ups later than a whole period). The gap fault is off here:
this VM's host pauses it for 30-190 ms at times, and the point is to count, not to stop.
"""
from __future__ import annotations

import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from hil import runtime  # noqa: E402
from hil.config import load_config  # noqa: E402


def loop_lateness(config, pacing: str, seconds: float, log_path) -> dict:
    config = config.model_copy(update={"runtime": config.runtime.model_copy(
        update={"pacing": pacing, "gap_limit_s": 3600.0})})
    outcome = runtime.run(config, log_path=log_path, duration_s=seconds, realtime=True)
    timing = outcome.result.timing.summary()
    return {"median": timing["lateness"]["median"], "p99": timing["lateness"]["p99"],
            "missed": timing["missed"], "ticks": timing["ticks"], "dropped": outcome.dropped_messages}


def cyclictest_lateness(period_s: float, seconds: float) -> dict | None:
    if shutil.which("cyclictest") is None:
        return None
    loops = int(seconds / period_s)
    output = subprocess.run(
        ["cyclictest", "-t1", "-m", "-q", f"-i{int(period_s * 1e6)}", f"-l{loops}", "-h20000"],
        capture_output=True, text=True, check=True).stdout
    histogram = []
    for line in output.splitlines():
        if line and not line.startswith("#"):
            microseconds, count = line.split()[:2]
            histogram.append((int(microseconds), int(count)))
    total = sum(count for _, count in histogram)

    def quantile(q):
        seen = 0
        for microseconds, count in histogram:
            seen += count
            if seen >= q * total:
                return microseconds * 1e-6
        return float("nan")

    late = sum(count for microseconds, count in histogram if microseconds >= period_s * 1e6)
    overflows = next((int(line.split(":")[1]) for line in output.splitlines()
                      if line.startswith("# Histogram Overflows")), 0)
    return {"median": quantile(0.5), "p99": quantile(0.99), "missed": late + overflows,
            "ticks": total + overflows, "dropped": 0}


def main() -> None:
    seconds = float(sys.argv[1]) if len(sys.argv) > 1 else 20.0
    config = load_config("configs/paper.yaml")
    period = config.control_period_s
    results = {}
    with tempfile.TemporaryDirectory() as scratch:
        results["timerfd loop, log off"] = loop_lateness(config, "timer", seconds, None)
        results["timerfd loop, log on"] = loop_lateness(config, "timer", seconds, Path(scratch) / "on.mcap")
        results["naive sleep loop, log off"] = loop_lateness(config, "sleep", seconds, None)
    floor = cyclictest_lateness(period, seconds)
    if floor is not None:
        results["cyclictest (machine floor)"] = floor

    print(f"{1 / period:g} Hz for {seconds:g} s each, simulated driver, this machine")
    print(f"{'':28s} {'median':>9s} {'p99':>9s} {'missed':>7s} {'ticks':>7s} {'dropped':>8s}")
    for label, r in results.items():
        print(f"{label:28s} {r['median'] * 1e6:7.0f}us {r['p99'] * 1e6:7.0f}us {r['missed']:7d} "
              f"{r['ticks']:7d} {r['dropped']:8d}")
    timer = results["timerfd loop, log off"]
    naive = results["naive sleep loop, log off"]
    logged = results["timerfd loop, log on"]
    print(f"naive / timerfd median lateness: {naive['median'] / timer['median']:.1f}x")
    if floor is not None:
        print(f"timerfd / cyclictest median lateness: {timer['median'] / floor['median']:.2f}x")
    print(f"missed deadlines, log on / log off: {logged['missed']} / {timer['missed']}"
          f" = {logged['missed'] / max(timer['missed'], 1):.2f}x")


if __name__ == "__main__":
    main()
