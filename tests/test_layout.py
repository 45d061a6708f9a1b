"""The import graph is one-way: no cycles, library layers import only the layers below them, and
nothing in ``ldh_jax`` imports ``train`` or ``experiments`` (nor ``train`` ``experiments``).

Read from the source with :mod:`ast`, every import counted, including the ones inside functions
(a local import is still a dependency: it only moves the cycle to run time).
"""

from __future__ import annotations

import ast
import os

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
PACKAGES = ("ldh_jax", "train", "experiments")
# ldh_jax's layers, lowest first; a module imports only its own subpackage and lower layers.
LAYERS = ("ldh_jax.core", "ldh_jax.instances", "ldh_jax.exact", "ldh_jax.learned", "ldh_jax.planner",
          "ldh_jax.expert")
COMMANDS = ("ldh_jax.plan", "ldh_jax.generate", "ldh_jax.validate", "ldh_jax.merge")  # and the package's API


def modules() -> dict[str, str]:
    found = {}
    for package in PACKAGES:
        for folder, _, files in os.walk(os.path.join(ROOT, package)):
            for name in files:
                if name.endswith(".py"):
                    path = os.path.join(folder, name)
                    mod = os.path.relpath(path, ROOT)[:-3].replace(os.sep, ".")
                    found[mod[: -len(".__init__")] if mod.endswith(".__init__") else mod] = path
    return found


def graph() -> dict[str, set[str]]:
    """module -> the project modules it imports (``from pkg import name`` counts pkg.name when that is a module)."""
    mods = modules()
    out = {}
    for mod, path in mods.items():
        deps = set()
        with open(path) as fh:
            tree = ast.parse(fh.read(), path)
        for node in ast.walk(tree):
            if isinstance(node, ast.Import):
                deps.update(a.name for a in node.names)
            elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
                subs = {f"{node.module}.{a.name}" for a in node.names} & mods.keys()
                # `from pkg import module` depends on the module; `from pkg import name` on pkg itself.
                deps.update(subs or {node.module})
                if len(subs) < len(node.names):
                    deps.add(node.module)
        out[mod] = {d for d in deps if d in mods and d != mod}
    return out


def layer_of(mod: str) -> int:
    """0.. for the library layers, len(LAYERS) for the commands and the package's API."""
    for rank, name in enumerate(LAYERS):
        if mod == name or mod.startswith(name + "."):
            return rank
    return len(LAYERS)


def cycles(g: dict[str, set[str]]) -> list[list[str]]:
    """The strongly connected components of more than one module (Tarjan)."""
    index, low, stack, on, out, counter = {}, {}, [], set(), [], [0]

    def visit(v):
        index[v] = low[v] = counter[0]
        counter[0] += 1
        stack.append(v)
        on.add(v)
        for w in sorted(g[v]):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                out.append(sorted(comp))

    for v in sorted(g):
        if v not in index:
            visit(v)
    return out


def test_the_import_graph_has_no_cycle():
    assert cycles(graph()) == []


def test_the_cycle_finder_finds_one():
    assert cycles({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == [["a", "b", "c"]]


def test_library_layers_import_only_downward():
    upward = []
    for mod, deps in graph().items():
        if not mod.startswith("ldh_jax.") or mod in COMMANDS:
            continue
        rank = layer_of(mod)
        for dep in deps:
            same = rank < len(LAYERS) and dep.startswith(LAYERS[rank])
            if not same and layer_of(dep) >= rank:
                upward.append(f"{mod} -> {dep}")
    assert upward == []


def test_ldh_jax_imports_neither_train_nor_experiments_and_train_not_experiments():
    bad = [f"{m} -> {d}" for m, deps in graph().items() for d in deps
           if (m.startswith("ldh_jax") and not d.startswith("ldh_jax"))
           or (m.startswith("train") and d.startswith("experiments"))]
    assert bad == []


def test_every_flat_module_of_ldh_jax_is_a_command():
    flat = sorted(m for m in modules() if m.count(".") == 1 and m.startswith("ldh_jax.")
                  and not os.path.isdir(os.path.join(ROOT, *m.split("."))))
    assert flat == sorted(COMMANDS)


# Modules of experiments/ that are no command: the tables' and the benchmarks' shared helpers.
EXPERIMENT_HELPERS = {"experiments", "experiments.cells", "experiments.report", "experiments.tables",
                      "experiments.baselines", "experiments.bench", "experiments.bench.report", "experiments.bench.cold_warm",
                      "experiments.bench.extend", "experiments.bench.guided"}


def _is_command(path: str) -> bool:
    import re

    with open(path) as fh:
        text = fh.read()
    return bool(re.search(r'^if __name__ == "__main__":', text, re.M) and re.search(r"^def main\(", text, re.M))


def test_experiments_hold_commands_and_named_helpers_and_the_timing_scripts_live_in_bench():
    mods = {m: p for m, p in modules().items() if m == "experiments" or m.startswith("experiments.")}
    orphans = sorted(m for m, p in mods.items() if not _is_command(p) and m not in EXPERIMENT_HELPERS)
    assert orphans == [], f"neither a command nor a named helper: {orphans}"
    timing = sorted(m for m in mods if ("bench" in m.split(".")[-1] or m.endswith("cold_warm"))
                    and not m.startswith("experiments.bench"))
    assert timing == [], f"timing scripts outside experiments/bench/: {timing}"


def test_every_command_a_user_runs_is_in_the_readme():
    with open(os.path.join(ROOT, "README.md")) as fh:
        readme = fh.read()
    commands = sorted(m for m, p in modules().items() if _is_command(p) and not m.startswith("tests"))
    missing = [m for m in commands if f"python -m {m}" not in readme]
    assert missing == [], f"commands the README does not list: {missing}"
