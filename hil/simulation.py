"""Lockstep simulation: the paper's scenario against the simulated crane, as fast as it computes."""
from __future__ import annotations

import asyncio
import platform
from dataclasses import dataclass
from importlib import metadata as package_metadata
from pathlib import Path

from threadpoolctl import threadpool_limits

from drivers.sim import SimulatedDriver
from hil import build
from hil.config import Config, resolved_yaml
from hil.loop import ControlLoop, RunResult
from hil.mcap_log import McapLog

_PACKAGES = ("crane-hil", "numpy", "scipy", "mcap", "orjson", "pydantic", "python-can", "pyyaml")


def versions() -> dict[str, str]:
    found = {"python": platform.python_version()}
    for name in _PACKAGES:
        try:
            found[name] = package_metadata.version(name)
        except package_metadata.PackageNotFoundError:
            found[name] = "not installed"
    return found


def run_metadata(config: Config, controller_kind: str) -> dict[str, dict[str, str]]:
    """The MCAP metadata records of a run: the resolved config, versions, the P check."""
    records = {
        "config": {"yaml": resolved_yaml(config), "controller": controller_kind},
        "versions": versions(),
    }
    if controller_kind == "adaptive_fuzzy":
        eigenvalues = build.riccati_check(config.adaptive_fuzzy)
        records["riccati"] = {
            "P": config.adaptive_fuzzy.P,
            "max_eigenvalue_per_block": " ".join(f"{v:.6g}" for v in eigenvalues),
            "holds_per_block": " ".join(str(v <= 0.0).lower() for v in eigenvalues),
        }
    return records


@dataclass
class Simulation:
    result: RunResult
    log_path: Path | None


def simulate(config: Config, controller_kind: str | None = None, log_path: str | Path | None = None,
             duration_s: float | None = None, on_second=None) -> Simulation:
    """Run the closed loop in lockstep for the config's duration (or duration_s)."""
    kind = controller_kind or config.controller
    period = config.control_period_s
    driver = SimulatedDriver(build.plant_config(config), period)
    log = McapLog(log_path, metadata=run_metadata(config, kind)) if log_path else None
    loop = ControlLoop(driver, build.sensing(config), build.reference(config),
                       build.controller(config, kind), build.safety(config), period, log=log)
    try:
        # One BLAS thread: the step's products are small, and a second thread spinning on the
        # other core costs more than it saves (measured: 4x slower rank-1 updates).
        with threadpool_limits(limits=1):
            result = asyncio.run(loop.run_lockstep(duration_s or config.duration_s, on_second))
    finally:
        if log is not None:
            log.close()
    return Simulation(result, Path(log_path) if log_path else None)
