"""crane-hil: run, inspect and compare crane control runs.

Exit status: 0 success, 1 the run stopped on a fault, 2 bad input (config, flags, files).
"""
from __future__ import annotations

import argparse
import json
import sys
import tempfile
from pathlib import Path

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

    run = commands.add_parser("run", help="run the closed loop against the simulated crane")
    run.add_argument("config", type=Path)
    run.add_argument("--log", type=Path, help="write the run to this MCAP file")
    run.add_argument("--controller", choices=["adaptive_fuzzy", "lqr"],
                     help="override the config's controller")
    run.add_argument("--duration", type=_positive_float, help="seconds to run (default: the config's)")
    run.add_argument("--json", action="store_true", help="print the summary as JSON")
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
    from hil.simulation import simulate
    from hil.summary import format_summary, summarize

    config = load_config(args.config)
    kind = args.controller or config.controller
    _print_riccati(config, kind)
    duration = args.duration or config.duration_s
    with tempfile.TemporaryDirectory() as scratch:
        log_path = args.log or Path(scratch) / "run.mcap"
        _check_writable(log_path)
        sim = simulate(config, kind, log_path, duration_s=duration,
                       on_second=lambda t: _progress(t, duration))
        print(file=sys.stderr)
        if sim.result.fault:
            print(f"FAULT at t = {sim.result.t_end:.3f} s: {sim.result.fault}; motors at 0 V",
                  file=sys.stderr)
        run = _read_log(log_path)
        if "/crane/measurement" not in run.topics:
            print("no control tick completed: nothing to summarise", file=sys.stderr)
            return 1
        summary = summarize(run)
    print(json.dumps(summary, indent=2) if args.json else format_summary(summary))
    if args.log:
        print(f"log: {args.log}", file=sys.stderr)
    return 1 if sim.result.fault else 0


def _progress(t: float, duration: float) -> None:
    if int(round(t)) % 5 == 0:
        end = "\r" if sys.stderr.isatty() else "\n"
        print(f"simulating: t = {t:5.1f} / {duration:.1f} s", end=end, file=sys.stderr, flush=True)


def _print_riccati(config, kind: str) -> None:
    if kind != "adaptive_fuzzy":
        return
    from hil.build import riccati_check

    eigenvalues = riccati_check(config.adaptive_fuzzy)
    verdict = ", ".join(f"block {q + 1}: {v:.4g} ({'holds' if v <= 0 else 'violated'})"
                        for q, v in enumerate(eigenvalues))
    print(f"P ({config.adaptive_fuzzy.P}): largest eigenvalue of (47)'s left side per block: {verdict}",
          file=sys.stderr)


def _check_writable(path: Path) -> None:
    if not path.parent.exists():
        raise _InputError(f"--log {path}: directory {path.parent} does not exist")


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
    from hil.simulation import simulate
    from hil.summary import format_comparison, summarize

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
    from hil.simulation import simulate
    from hil.summary import summarize

    sim = simulate(config, kind, log_path)
    return summarize(_read_log(log_path)), sim.result.fault


def _check(args) -> int:
    config = load_config(args.config)
    print(resolved_yaml(config), end="")
    return 0


if __name__ == "__main__":
    sys.exit(main())
