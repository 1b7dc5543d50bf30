"""The whole `crane-hil run` process, as a user starts it from the shell, warm.

    python benchmarks/bench_run.py [REPEATS]   (default 5)

Runs the installed console script `crane-hil run configs/paper.yaml --log run.mcap` and the same
without `--log`, REPEATS times each, interleaved, after one warm-up run of each (the numba
kernels compiled and cached, the imports' bytecode written). Where the environment sets
PYTHONDONTWRITEBYTECODE (so no run would leave the project's own bytecode behind, as a first
run does elsewhere), the project's packages are byte-compiled once first. Prints every wall
time (the process from start to exit), the median and the best, against the goals: with --log
<= 1.5 s, without <= 1.2 s, for 25 s of simulated time.

Then where the time of a run goes: the interpreter's start with the imports of the run's path (a
process that only imports them), one run in this process (its build, ticks and stop) with the
loop's own per-tick timing, and the compiled arithmetic of a tick alone (the controller's step
at the preset's N rules and one plant step, timed call by call): what no Python around them
can take below.
"""
from __future__ import annotations

import compileall
import os
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
GOALS_S = {"with --log": 1.5, "without --log": 1.2}
SIMULATED_S = 25.0


def command() -> list[str]:
    script = Path(sys.executable).parent / "crane-hil"
    return [str(script)] if script.exists() else [sys.executable, "-m", "hil.cli"]


def wall(args: list[str]) -> tuple[float, float]:
    """The process's wall time, and the CPU time (user + system) of it and its children."""
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    start = time.perf_counter()
    subprocess.run(args, cwd=REPO, check=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    elapsed = time.perf_counter() - start
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    return elapsed, (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)


def main() -> None:
    repeats = int(sys.argv[1]) if len(sys.argv) > 1 else 5
    if os.environ.get("PYTHONDONTWRITEBYTECODE"):
        for package in ("hil", "drivers", "controller"):
            compileall.compile_dir(REPO / package, quiet=1)
        print("PYTHONDONTWRITEBYTECODE is set: the project's bytecode was compiled once first")
    with tempfile.TemporaryDirectory() as scratch:
        log = Path(scratch) / "run.mcap"
        runs = {"with --log": [*command(), "run", "configs/paper.yaml", "--log", str(log)],
                "without --log": [*command(), "run", "configs/paper.yaml"]}
        for args in runs.values():  # warm-up
            wall(args)
        walls: dict[str, list[float]] = {label: [] for label in runs}
        cpus: dict[str, list[float]] = {label: [] for label in runs}
        for _ in range(repeats):
            for label, args in runs.items():
                elapsed, cpu = wall(args)
                walls[label].append(elapsed)
                cpus[label].append(cpu)
    print(f"$ {' '.join(runs['with --log']).replace(str(log), 'run.mcap')}   ({SIMULATED_S:g} s simulated)")
    for label, values in walls.items():
        median = statistics.median(values)
        goal = GOALS_S[label]
        print(f"{label:14s} median {median:.2f} s ({SIMULATED_S / median:.0f}x real time), best "
              f"{min(values):.2f} s; runs {', '.join(f'{v:.2f}' for v in values)}; goal <= {goal:g} s: "
              f"{'met' if median <= goal else 'NOT met'}")
        print(f"{'':14s} CPU (user + system, with the writer process): median "
              f"{statistics.median(cpus[label]):.2f} s")
    breakdown(repeats)
    print(f"load average at the end: {', '.join(f'{v:.1f}' for v in os.getloadavg())} "
          f"on {os.cpu_count()} CPUs")


IMPORTS = "import hil.cli.run, hil.runtime, hil.summary, controller.adaptive_fuzzy, drivers.sim.driver"


def _median_us(call, calls: int = 5000) -> float:
    clock = time.perf_counter_ns
    elapsed = []
    for _ in range(calls):
        start = clock()
        call()
        elapsed.append(clock() - start)
    return statistics.median(elapsed) / 1e3


def breakdown(repeats: int) -> None:
    """Where the time of `crane-hil run configs/paper.yaml` (without --log) goes."""
    sys.path.insert(0, str(REPO))
    from controller.base import step
    from hil import build, runtime
    from hil.config import load_config

    imports = statistics.median(wall([sys.executable, "-c", IMPORTS])[0] for _ in range(max(1, repeats)))
    config = load_config(REPO / "configs" / "paper.yaml")
    start = time.perf_counter()
    crane = build.driver(config, realtime=False).crane
    controller = build.controller(config)
    first_build = time.perf_counter() - start
    start = time.perf_counter()
    outcome = runtime.run(config)
    run_s = time.perf_counter() - start
    timing = outcome.result.timing
    tick_us = timing.phases["total"].quantile(0.5) * 1e6
    x_d, xdd_d = build.reference(config)(0.0)
    x = np.asarray(config.plant.initial_state, dtype=float)
    period = config.control_period_s
    controller_us = _median_us(lambda: step(controller, x, x_d, xdd_d, period))
    crane.apply((0.1, 0.1))
    plant_us = _median_us(lambda: crane.advance_to(crane.t + period))
    compiled_s = timing.ticks * (controller_us + plant_us) * 1e-6
    print("where the time of a run without --log goes:")
    print(f"  interpreter start and the run's imports: {imports:.2f} s   (python -c '{IMPORTS}')")
    print(f"  the first build of the plant and the controller: {first_build:.2f} s (numba loads the "
          f"cached kernels, and through numba.np.arraymath imports scipy.linalg)")
    print(f"  the run in this process (build, {timing.ticks} ticks, stop): {run_s:.2f} s, "
          f"{run_s / timing.ticks * 1e6:.1f} us a tick; the loop's read, update and write of a tick: "
          f"median {tick_us:.1f} us")
    print(f"  of a tick, the compiled arithmetic alone: controller step {controller_us:.1f} us "
          f"(N = {controller.basis.n_rules} rules), plant step {plant_us:.1f} us: "
          f"{compiled_s:.2f} s over the run")
    floor = imports + first_build + compiled_s
    print(f"  floor with no Python around the kernels at all: {floor:.2f} s (imports, first build, "
          f"compiled arithmetic), against the goal's {GOALS_S['without --log']:g} s")

if __name__ == "__main__":
    main()
