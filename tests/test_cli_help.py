"""Every entry point (``python -m X``) answers ``--help``, every flag has help text, and every
command follows the project's CLI convention (README, "Commands"):

* ``--out DIR``: a folder, never a file (``metavar="DIR"``); no ``--workdir``;
* ``--seed``: 0 for a run's own randomness (planner, training, generated maps), the evaluation
  seed (``EVAL_SEED``) for commands that draw held-out maps, DAgger's map seed for its rollout maps;
* ``--no-progress`` on every command that shows a progress bar;
* ``--safety on|off`` (a list of them where a command compares both);
* lists are space-separated (``nargs``), never comma strings;
* ``main`` is wrapped by :func:`ldh_jax.core.errors.cli_main` (one-line errors, exit 130 on Ctrl-C).
"""

from __future__ import annotations

import argparse
import importlib
import os
import re

import pytest

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
PACKAGES = ("ldh_jax", "train", "experiments")


def entry_points() -> list[str]:
    """Modules with a ``main`` run under ``if __name__ == "__main__":``, found by walking the packages."""
    found = []
    for package in PACKAGES:
        for folder, _, files in os.walk(os.path.join(ROOT, package)):
            for name in files:
                path = os.path.join(folder, name)
                if not name.endswith(".py"):
                    continue
                with open(path) as fh:
                    text = fh.read()
                if re.search(r'^if __name__ == "__main__":', text, re.M) and re.search(r"^def main\(", text, re.M):
                    found.append(os.path.relpath(path, ROOT)[:-3].replace(os.sep, "."))
    return sorted(found)


class _Parser(Exception):
    pass


def parser_of(module: str, monkeypatch) -> argparse.ArgumentParser:
    """The parser ``module.main`` builds, caught as it parses."""
    def grab(self, *args, **kwargs):
        raise _Parser(self)

    monkeypatch.setattr(argparse.ArgumentParser, "parse_args", grab)
    monkeypatch.setattr(argparse.ArgumentParser, "parse_known_args", grab)
    with pytest.raises(_Parser) as got:
        importlib.import_module(module).main([])
    return got.value.args[0]


# Commands that never show a progress bar (fast ones, one batched call, or tables printed row by row).
NO_BAR = {"ldh_jax.validate", "ldh_jax.merge", "ldh_jax.generate", "experiments.claims", "experiments.heads_report",
          "experiments.bench.sharding", "experiments.bench.throughput", "experiments.bench.first_plan",
          "experiments.bench.main_job", "experiments.bench.suite", "experiments.bench.crowds", "experiments.baselines.ompl",
          "train.rollout"}


def test_the_walk_finds_the_documented_commands():
    found = entry_points()
    for module in ("ldh_jax.plan", "ldh_jax.generate", "ldh_jax.validate", "experiments.evaluate", "train.steer",
                   "train.distance", "experiments.bench.compile", "experiments.bench.main_job"):
        assert module in found
    assert len(found) >= 25


@pytest.mark.parametrize("module", entry_points())
def test_help_exits_0_and_every_flag_is_explained(module, monkeypatch, capsys):
    main = importlib.import_module(module).main
    with pytest.raises(SystemExit) as done:
        main(["--help"])
    assert done.value.code == 0
    assert capsys.readouterr().out.startswith("usage: ")

    def grab(self, *args, **kwargs):
        raise _Parser(self)

    monkeypatch.setattr(argparse.ArgumentParser, "parse_args", grab)
    monkeypatch.setattr(argparse.ArgumentParser, "parse_known_args", grab)
    with pytest.raises(_Parser) as got:
        main([])
    parser = got.value.args[0]
    bare = [a.option_strings[0] if a.option_strings else a.dest for a in parser._actions
            if a.help is None and not isinstance(a, argparse._HelpAction)]
    assert not bare, f"{module}: flags without help text: {bare}"


def _seed_defaults() -> set[int]:
    from ldh_jax.generate import EVAL_SEED, VALIDATION_SEED
    from train.dagger import DaggerConfig

    return {0, EVAL_SEED, VALIDATION_SEED, DaggerConfig.seed}


@pytest.mark.parametrize("module", entry_points())
def test_every_command_follows_the_cli_convention(module, monkeypatch):
    from ldh_jax.core.errors import cli_main

    flags = {a.option_strings[0] if a.option_strings else a.dest: a for a in parser_of(module, monkeypatch)._actions}
    assert "--workdir" not in flags and "--steer-safety" not in flags, f"{module}: old flag names"
    if "--out" in flags:
        assert flags["--out"].metavar == "DIR", f"{module}: --out must name a folder (metavar DIR)"
    if "--seed" in flags:  # a default left to a protocol (None) must be named in the help
        seed = flags["--seed"]
        default = seed.default if seed.default is not None else next(
            (s for s in _seed_defaults() if f"default {s}" in (seed.help or "")), None)
        assert default in _seed_defaults(), f"{module}: --seed default {seed.default}, help {seed.help!r}"
    if "--safety" in flags:
        assert set(flags["--safety"].choices or ()) == {"on", "off"}, f"{module}: --safety must take on|off"
    if module not in NO_BAR:
        assert "--no-progress" in flags, f"{module}: shows a progress bar but has no --no-progress"
    comma = [k for k, a in flags.items() if a.help and "comma" in a.help.lower()]
    assert not comma, f"{module}: comma-separated lists in {comma}; use space-separated (nargs)"
    main = importlib.import_module(module).main
    assert getattr(main, cli_main.MARK, False), f"{module}: main is not wrapped by ldh_jax.core.errors.cli_main"
