"""What a newcomer meets first on the command line: help for every argument, --version, and a
word when the first run compiles the kernels."""
from __future__ import annotations

import argparse
import importlib.metadata
import os
import subprocess
import sys

import pytest

from conftest import PAPER_YAML, REPO
from hil import cli


def parsers(parser: argparse.ArgumentParser, name: str = "crane-hil"):
    """(name, parser) of crane-hil and of each subcommand."""
    yield name, parser
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for command, subparser in action.choices.items():
                yield from parsers(subparser, f"{name} {command}")


def test_every_argument_of_every_subcommand_has_help_text():
    parser = cli.build_parser()
    missing = [f"{name}: {action.option_strings or action.dest}"
               for name, command in parsers(parser) for action in command._actions
               if not isinstance(action, argparse._SubParsersAction)
               and not (action.help and action.help.strip())]
    assert missing == []
    assert {name for name, _ in parsers(parser)} >= {
        "crane-hil run", "crane-hil summary", "crane-hil plot", "crane-hil compare",
        "crane-hil emulate", "crane-hil emulate-board", "crane-hil check", "crane-hil drivers"}


def test_version_prints_the_installed_version():
    result = subprocess.run([sys.executable, "-m", "hil.cli", "--version"], cwd=REPO,
                            capture_output=True, text=True, timeout=120)
    assert result.returncode == 0, result.stderr
    assert result.stdout == f"crane-hil {importlib.metadata.version('crane-hil')}\n"


def test_kernels_with_nothing_cached_are_named_and_a_warm_cache_names_none(tmp_path):
    """kernels_to_compile() reads numba's own cache index: with an empty cache directory every
    kernel is to be compiled; in the project's cache (warm once any test has built a run) none."""
    probe = ("import hil.build; from hil.runtime import kernels_to_compile; "
             "print(sorted(kernels_to_compile()))")
    cold = subprocess.run([sys.executable, "-c", probe], cwd=REPO, capture_output=True, text=True,
                          timeout=120, env={**os.environ, "NUMBA_CACHE_DIR": str(tmp_path)})
    assert cold.returncode == 0, cold.stderr
    assert "controller.adaptive_fuzzy._command" in cold.stdout
    assert "drivers.sim.plant.plant_step" in cold.stdout
    warm_up = subprocess.run([sys.executable, "-m", "hil.cli", "run", PAPER_YAML, "--duration", "0.01"],
                             cwd=REPO, capture_output=True, text=True, timeout=600)
    assert warm_up.returncode == 0, warm_up.stderr
    warm = subprocess.run([sys.executable, "-c", probe], cwd=REPO, capture_output=True, text=True,
                          timeout=120)
    assert warm.stdout == "[]\n", warm.stdout
    assert "compiling" not in subprocess.run(
        [sys.executable, "-m", "hil.cli", "run", PAPER_YAML, "--duration", "0.01"], cwd=REPO,
        capture_output=True, text=True, timeout=600).stderr


@pytest.mark.slow
def test_the_first_run_after_an_install_says_it_compiles(tmp_path):
    result = subprocess.run([sys.executable, "-m", "hil.cli", "run", PAPER_YAML, "--duration", "0.01"],
                            cwd=REPO, capture_output=True, text=True, timeout=900,
                            env={**os.environ, "NUMBA_CACHE_DIR": str(tmp_path)})
    assert result.returncode == 0, result.stderr
    assert "compiling the controller's and the plant's numba kernels" in result.stderr
