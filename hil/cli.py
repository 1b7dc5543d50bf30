"""crane-hil: run, inspect and compare crane control runs.

Exit status: 0 success, 1 the run stopped on a fault, 2 bad input (config, flags, files).
"""
from __future__ import annotations

import argparse
import json
import logging
import logging.handlers
import queue
import sys
import tempfile
import time
from contextlib import contextmanager
from pathlib import Path

from drivers.base import DriverOptionError

from hil.config import ConfigError, load_config, resolved_yaml

# What the paper reports for Figs. 4-9 (Section IV), read off its text and figures.
PAPER_REPORTS = {
    "settle_x1_s": "about 20",
    "settle_x5_s": "about 8",
    "max_abs_x3": "about 0.04",
    "max_abs_x7": "about 0.15",
    "max_abs_u1": "about 0.2",
    "min_u2": "about -1",
    "max_u2": "about 1.5",
}


def main(argv: list[str] | None = None) -> int:
    parser = _parser()
    args = parser.parse_args(argv)
    try:
        return args.handler(args)
    except KeyboardInterrupt:  # outside a run (whose own handler zeroes the motors first)
        print("crane-hil: interrupted", file=sys.stderr)
        return 130
    except ConfigError as error:
        print(f"crane-hil: config error: {error}", file=sys.stderr)
        return 2
    except _InputError as error:
        print(f"crane-hil: {error}", file=sys.stderr)
        return 2


class _InputError(Exception):
    """A bad file or flag found after parsing."""


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="crane-hil", description=__doc__.splitlines()[0])
    commands = parser.add_subparsers(dest="command", required=True)

    run = commands.add_parser("run", help="run the closed loop (lockstep simulation, or --realtime)")
    run.add_argument("config", type=Path)
    run.add_argument("--log", type=Path, help="write the run to this MCAP file")
    run.add_argument("--controller", choices=["adaptive_fuzzy", "lqr"],
                     help="override the config's controller")
    run.add_argument("--duration", type=_positive_float, help="seconds to run (default: the config's)")
    run.add_argument("--realtime", action="store_true",
                     help="pace the loop in real time (timer or driver, per the config's "
                          "runtime.pacing); implied for every driver but the simulated crane")
    run.add_argument("--json", action="store_true", help="print the summary as JSON")
    run.add_argument("--interface", help="CAN interface of a bus driver (replaces driver.options.interface)")
    run.add_argument("--channel", help="CAN channel of a bus driver (replaces driver.options.channel)")
    run.add_argument("--port", help="serial port or pyserial URL of a board driver (replaces driver.options.port)")
    run.set_defaults(handler=_run)

    summary = commands.add_parser("summary", help="metrics of a logged run")
    summary.add_argument("log", type=Path)
    summary.add_argument("--json", action="store_true")
    summary.add_argument("--source", choices=["auto", "truth", "measurement"], default="auto")
    summary.set_defaults(handler=_summary)

    plot = commands.add_parser("plot", help="figures in the style of the paper's Figs. 4-9")
    plot.add_argument("log", type=Path)
    plot.add_argument("-o", "--outdir", type=Path, required=True)
    plot.set_defaults(handler=_plot)

    compare = commands.add_parser("compare", help="the paper's controller (printed and solved P) "
                                                  "beside the LQR baseline")
    compare.add_argument("config", type=Path)
    compare.add_argument("--log-dir", type=Path, help="keep the runs' MCAP files here")
    compare.add_argument("--json", action="store_true")
    compare.set_defaults(handler=_compare)

    emulate = commands.add_parser("emulate", help="stand in for the rig on a CAN bus (the crane "
                                                  "emulator node, drivers/can_emulator.py)")
    emulate.add_argument("config", type=Path, nargs="?", default=Path("configs/vcan.yaml"),
                         help="the crane to simulate (its plant section); default configs/vcan.yaml")
    emulate.add_argument("--channel", default=None, help="CAN channel (default: the config's, e.g. vcan0)")
    emulate.add_argument("--interface", default=None, help="python-can interface (default: the config's)")
    emulate.add_argument("--log", type=Path, help="write the emulator's ground truth to this MCAP file")
    emulate.add_argument("--duration", type=_positive_float, help="stop after this many seconds")
    emulate.set_defaults(handler=_emulate)

    board = commands.add_parser("emulate-board", help="stand in for a Quanser-style DAQ board on a "
                                                      "serial port (drivers/daq_board_emulator.py)")
    board.add_argument("config", type=Path, nargs="?", default=Path("configs/serial.yaml"),
                       help="the crane to simulate (its plant section); default configs/serial.yaml")
    where = board.add_mutually_exclusive_group(required=True)
    where.add_argument("--port", help="serial port or pyserial URL to answer on")
    where.add_argument("--pty", action="store_true",
                       help="create a pseudo-terminal pair and print the path the runtime should open")
    board.add_argument("--log", type=Path, help="write the emulator's ground truth to this MCAP file")
    board.add_argument("--duration", type=_positive_float, help="stop after this many seconds")
    board.set_defaults(handler=_emulate_board)

    drivers = commands.add_parser("drivers", help="list the drivers that can be named in a config")
    drivers.set_defaults(handler=_drivers)

    check = commands.add_parser("check", help="validate a config and print the resolved values")
    check.add_argument("config", type=Path)
    check.set_defaults(handler=_check)
    return parser


def _positive_float(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number: {text!r}") from None
    if not value > 0:
        raise argparse.ArgumentTypeError(f"must be positive: {text!r}")
    return value


def _run(args) -> int:
    from hil import runtime
    from hil.mcap_log import LogError
    from hil.summary import format_summary, summarize

    config = _with_bus_flags(load_config(args.config), args)
    kind = args.controller or config.controller
    _print_riccati(config, kind)
    duration = args.duration or config.duration_s
    with tempfile.TemporaryDirectory() as scratch, _stderr_logging():
        log_path = args.log or Path(scratch) / "run.mcap"
        # Hardware only runs in real time: --realtime is implied for any driver but a simulation.
        realtime = args.realtime or not _driver_runs_lockstep(args.config, config)
        status = _Status(duration, realtime)
        try:
            outcome = runtime.run(config, kind, log_path, duration_s=duration, realtime=realtime,
                                  on_second=status.update, handle_signals=True)
        except DriverOptionError as error:
            raise ConfigError(f"{args.config}: driver.options: {error}") from None
        except LookupError as error:
            raise ConfigError(f"{args.config}: driver.name: {error}") from None
        except LogError as error:
            raise _InputError(f"--log: {error}") from None
        status.finish()
        result = outcome.result
        if result.fault:
            print(f"FAULT at t = {result.t_end:.3f} s: {result.fault}; motors at 0 V", file=sys.stderr)
        elif result.stop_reason != "duration":
            print(f"stopped at t = {result.t_end:.3f} s by {result.stop_reason}; motors at 0 V",
                  file=sys.stderr)
        if realtime and result.timing.ticks:
            print(result.timing.format(), file=sys.stderr)
            print(f"scheduling: {outcome.scheduling}", file=sys.stderr)
        if outcome.dropped_messages:
            print(f"log: {outcome.dropped_messages} messages dropped (queue full)", file=sys.stderr)
        run = _read_log(log_path)
        if "/crane/measurement" not in run.topics:
            print("no control tick completed: nothing to summarise", file=sys.stderr)
            return 1
        summary = summarize(run)
    print(json.dumps(summary, indent=2) if args.json else format_summary(summary))
    if args.log:
        print(f"log: {args.log}", file=sys.stderr)
    return 1 if result.fault else 0


def _with_bus_flags(config, args):
    """The config with --interface, --channel and --port, where given, in place of driver.options'."""
    flags = {name: getattr(args, name) for name in ("interface", "channel", "port") if getattr(args, name)}
    if not flags:
        return config
    driver = config.driver.model_copy(update={"options": {**config.driver.options, **flags}})
    return config.model_copy(update={"driver": driver})


def _driver_runs_lockstep(path: Path, config) -> bool:
    from drivers.registry import driver_class

    try:
        return driver_class(config.driver.name).lockstep
    except LookupError as error:
        raise ConfigError(f"{path}: driver.name: {error}") from None


class _Status:
    """Once a second: a live line on a terminal, a plain line otherwise (through the log queue)."""

    def __init__(self, duration: float, realtime: bool):
        self.duration = duration
        self.realtime = realtime
        self._ticks = 0
        self._wall = time.monotonic()

    def update(self, loop) -> None:
        if not self.realtime and round(loop.t) % 5:
            return  # lockstep runs a simulated second in tens of ms: every 5 s is plenty
        now = time.monotonic()
        rate = (loop.timing.ticks - self._ticks) / max(now - self._wall, 1e-9)
        self._ticks, self._wall = loop.timing.ticks, now
        text = f"t = {loop.t:6.1f} / {self.duration:g} s"
        if self.realtime:
            lateness = loop.timing.phases["lateness"]
            text += (f" | {rate:6.0f} Hz | lateness max {lateness.maximum * 1e3:6.2f} ms"
                     f" | missed {loop.timing.missed} | running")
        _status_log.info(text, extra={"status_line": True})

    def finish(self) -> None:
        _status_log.info("", extra={"status_line": False, "end_status": True})


_status_log = logging.getLogger("crane_hil.status")


class _StderrHandler(logging.Handler):
    """Status lines overwrite each other on a terminal; everything else gets its own line."""

    def __init__(self):
        super().__init__()
        self._tty = sys.stderr.isatty()
        self._in_status = False

    def emit(self, record: logging.LogRecord) -> None:
        message = record.getMessage()
        if getattr(record, "end_status", False):
            if self._in_status:
                sys.stderr.write("\n")
            self._in_status = False
        elif getattr(record, "status_line", False) and self._tty:
            sys.stderr.write("\r" + message + "\x1b[K")
            self._in_status = True
        else:
            if self._in_status:
                sys.stderr.write("\n")
                self._in_status = False
            sys.stderr.write(message + "\n")
        sys.stderr.flush()


@contextmanager
def _stderr_logging():
    """The runtime's log records go through a queue to a thread that writes stderr, so a slow
    terminal or pipe never blocks the control loop."""
    records: queue.SimpleQueue = queue.SimpleQueue()
    listener = logging.handlers.QueueListener(records, _StderrHandler())
    root = logging.getLogger("crane_hil")
    handler = logging.handlers.QueueHandler(records)
    root.addHandler(handler)
    root.setLevel(logging.INFO)
    root.propagate = False
    listener.start()
    try:
        yield
    finally:
        listener.stop()
        root.removeHandler(handler)


def _print_riccati(config, kind: str) -> None:
    if kind != "adaptive_fuzzy":
        return
    from controller.riccati import holds
    from hil.build import riccati_check

    eigenvalues = riccati_check(config.adaptive_fuzzy)
    verdict = ", ".join(f"block {q + 1}: {v:.4g} ({'holds' if holds(v) else 'violated'})"
                        for q, v in enumerate(eigenvalues))
    print(f"P ({config.adaptive_fuzzy.P}): largest eigenvalue of (47)'s left side per block: {verdict}",
          file=sys.stderr)


def _read_log(path: Path):
    from hil.mcap_log import LogError, read_run

    if not path.exists():
        raise _InputError(f"{path}: no such file")
    try:
        return read_run(path)
    except LogError as error:
        raise _InputError(str(error)) from None


def _summary(args) -> int:
    from hil.summary import format_summary, summarize

    run = _read_log(args.log)
    try:
        summary = summarize(run, source=args.source)
    except KeyError as error:
        raise _InputError(f"{args.log}: {error.args[0]}") from None
    print(json.dumps(summary, indent=2) if args.json else format_summary(summary))
    return 0


def _plot(args) -> int:
    from hil.plot import plot_run

    run = _read_log(args.log)
    for path in plot_run(run, args.outdir):
        print(path)
    return 0


def _compare(args) -> int:
    from hil.build import riccati_check
    from hil.summary import format_comparison

    config = load_config(args.config)
    other_p = "solved" if config.adaptive_fuzzy.P == "printed" else "printed"
    variants = {
        f"fuzzy, P {config.adaptive_fuzzy.P}": config,
        f"fuzzy, P {other_p}": config.model_copy(update={
            "adaptive_fuzzy": config.adaptive_fuzzy.model_copy(update={"P": other_p})}),
    }
    summaries, faults = {}, {}
    with tempfile.TemporaryDirectory() as scratch:
        log_dir = args.log_dir or Path(scratch)
        log_dir.mkdir(parents=True, exist_ok=True)
        for label, variant in variants.items():
            eigenvalues = riccati_check(variant.adaptive_fuzzy)
            print(f"{label}: (47) largest eigenvalue per block: "
                  + ", ".join(f"{v:.4g}" for v in eigenvalues), file=sys.stderr)
            summaries[label], faults[label] = _simulated_summary(
                variant, "adaptive_fuzzy", log_dir / f"{config.name}-fuzzy-P-{variant.adaptive_fuzzy.P}.mcap")
        summaries["LQR baseline"], faults["LQR baseline"] = _simulated_summary(
            config, "lqr", log_dir / f"{config.name}-lqr.mcap")
    if args.json:
        print(json.dumps({"runs": summaries, "faults": faults, "paper_reports": PAPER_REPORTS}, indent=2))
    else:
        print(format_comparison(summaries))
        print("\npaper reports (Figs. 4-9): " + ", ".join(f"{k} {v}" for k, v in PAPER_REPORTS.items()))
        for label, fault in faults.items():
            if fault:
                print(f"{label}: FAULT {fault}")
    return 0


def _simulated_summary(config, kind: str, log_path: Path):
    from hil import runtime
    from hil.summary import summarize

    outcome = runtime.run(config, kind, log_path)
    return summarize(_read_log(log_path)), outcome.result.fault


def _emulate(args) -> int:
    from drivers import can_emulator

    return _run_emulator(args, can_emulator.run)


def _emulate_board(args) -> int:
    from drivers import daq_board_emulator

    return _run_emulator(args, daq_board_emulator.run)


def _run_emulator(args, run) -> int:
    """An emulator owns a plant and speaks the wire protocol from the rig's side; the CLI gives
    it the crane to simulate, its options and (on request) a log for its ground truth."""
    from hil.build import plant_config
    from hil.mcap_log import McapLog

    config = load_config(args.config)
    log = McapLog(args.log, metadata={"config": {"yaml": resolved_yaml(config), "role": args.command}}) \
        if args.log else None
    try:
        with _stderr_logging():
            return run(plant_config(config), config.control_period_s, config.driver.options, args, log)
    finally:
        if log is not None:
            log.close()


def _drivers(args) -> int:
    from drivers.registry import available

    for name in available():
        print(name)
    return 0


def _check(args) -> int:
    config = load_config(args.config)
    print(resolved_yaml(config), end="")
    return 0


if __name__ == "__main__":
    sys.exit(main())
