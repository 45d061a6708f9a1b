"""Every entry point (``python -m X``) answers ``--help``, and every one of its flags has help text."""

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


def test_the_walk_finds_the_documented_commands():
    found = entry_points()
    for module in ("ldh_jax.plan", "ldh_jax.generate", "ldh_jax.validate", "experiments.evaluate", "train.steer",
                   "train.distance", "experiments.bench_compile", "experiments.bench_main_job"):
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
