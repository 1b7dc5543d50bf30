"""The real-time loop at 1 kHz against the simulated driver, beside a naive loop and cyclictest.

    python benchmarks/bench_loop.py [SECONDS]   (default 20)

Runs in this process: the loop paced by timerfd with the log off and on, the same loop paced by
absolute-deadline asyncio.sleep (the naive way), and, where Debian's rt-tests is installed,
`cyclictest` at the same period as this machine's floor. The three loops take turns in 2 s
segments, so the host's pauses (which come and go over minutes) fall on all of them alike. For each it
prints lateness (how late each tick started after its deadline) median and p99, and missed
deadlines (for cyclictest: wake-ups later than a whole period). The gap fault is off here:
this VM's host pauses it for 30-190 ms at times, and the point is to count, not to stop.
"""
from __future__ import annotations

import logging
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from hil import runtime  # noqa: E402
from hil.config import load_config  # noqa: E402


SEGMENT_S = 2.0


def loop_lateness(config, pacing: str, seconds: float, log_dir: Path | None) -> list:
    """Run `seconds` of real-time loop in SEGMENT_S pieces; yields one segment at a time."""
    config = config.model_copy(update={"runtime": config.runtime.model_copy(
        update={"pacing": pacing, "gap_limit_s": 3600.0})})
    for k in range(max(1, round(seconds / SEGMENT_S))):
        log_path = log_dir / f"{pacing}-{k}.mcap" if log_dir else None
        outcome = runtime.run(config, log_path=log_path, duration_s=SEGMENT_S, realtime=True)
        yield outcome.result.timing, outcome.dropped_messages


def merged(segments) -> dict:
    """Lateness median and p99 over every tick of every segment, and the totals."""
    from hil.timing import Histogram

    lateness, missed, ticks, dropped = Histogram(), 0, 0, 0
    for timing, segment_dropped in segments:
        h = timing.phases["lateness"]
        lateness.merge(h)
        missed += timing.missed
        ticks += timing.ticks
        dropped += segment_dropped
    return {"median": lateness.quantile(0.5), "p99": lateness.quantile(0.99), "missed": missed,
            "ticks": ticks, "dropped": dropped}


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
    logging.getLogger("crane_hil").setLevel(logging.ERROR)  # no overrun warnings in the table
    segments = {"timerfd loop, log off": [], "timerfd loop, log on": [], "naive sleep loop, log off": []}
    with tempfile.TemporaryDirectory() as scratch:
        runs = zip(loop_lateness(config, "timer", seconds, None),
                   loop_lateness(config, "timer", seconds, Path(scratch)),
                   loop_lateness(config, "sleep", seconds, None))
        for off, on, naive in runs:  # the generators run their segments in turn
            for label, segment in zip(segments, (off, on, naive)):
                segments[label].append(segment)
    results = {label: merged(parts) for label, parts in segments.items()}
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
