"""Wall time of the 25 s paper scenario in lockstep, without and with the MCAP log.

    python benchmarks/bench_simulation.py [CONFIG] [REPEATS]

Each variant runs REPEATS times (default 5) in this process, interleaved, and prints every
wall time, the median and the best. A first, separate run pays what a process pays once (the
numba kernels loaded from their cache, lazy imports); its wall time is printed on its own line.
"""
from __future__ import annotations

import statistics
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from hil.config import load_config  # noqa: E402
from hil import runtime  # noqa: E402


def main() -> None:
    config = load_config(sys.argv[1] if len(sys.argv) > 1 else "configs/paper.yaml")
    repeats = int(sys.argv[2]) if len(sys.argv) > 2 else 5
    start = time.perf_counter()
    runtime.run(config)
    first = time.perf_counter() - start
    walls = {"no log": [], "MCAP log": []}
    with tempfile.TemporaryDirectory() as scratch:
        for k in range(repeats):
            for label in walls:
                log = Path(scratch) / f"run{k}.mcap" if label == "MCAP log" else None
                start = time.perf_counter()
                sim = runtime.run(config, log_path=log)
                walls[label].append(time.perf_counter() - start)
                assert sim.result.fault is None, sim.result.fault
    ticks = sim.result.steps
    print(f"config {config.name}: {config.duration_s:g} s simulated, {ticks} ticks at "
          f"{config.control_rate_hz:g} Hz, lockstep")
    print(f"first run in this process, no log: {first:.2f} s")
    for label, values in walls.items():
        median = statistics.median(values)
        print(f"{label:9s} wall: median {median:.2f} s ({median / ticks * 1e6:.0f} us/tick), "
              f"best {min(values):.2f} s; runs " + ", ".join(f"{v:.2f}" for v in values))


if __name__ == "__main__":
    main()
