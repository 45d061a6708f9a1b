"""What compilation costs per robot count: kernels, compile seconds and step time, before and after.

``python -m experiments.bench.compile [--robots 4 8 16] [--density 0.1] [--repeats R] --out DIR [--before FILE]``

Each configuration (robot count, variant) runs in a fresh process with the persistent
compilation cache off, so every kernel is compiled by XLA. It plans the same held-out maps
(evaluation seed, ``--density`` obstacles, 10% by default) under an iteration budget, so the trees are the same
whatever the code compiles (the plans do not depend on it). A row gives the compilation
seconds, the number of planner kernels compiled (``run_chunk`` executables), the planning
seconds per iteration (compilation apart) and the largest tree.

One kernel serves every tree size of a capacity (the nearest searches loop over the live
tiles, :mod:`ldh_jax.planner.nearest`), so a cell compiles one kernel per batch size and
nearest-search mode. ``--repeats R`` runs each configuration R times, each in a fresh process, and keeps
the median run (its table cell gives the runs' range): on a shared machine one run's time is one sample, and
runs of the same code at 64 and 128 robots were seen to spread by more than a change's effect.
``--before FILE``: a compile.json of earlier code (written by this benchmark there) whose rows the table sets
beside these, matched by robot count, variant and density.
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import subprocess
import sys
import time

from ldh_jax.core.errors import InputError, cli_main
from ldh_jax.core.fileio import atomic_write_json

VARIANTS = ("NONE", "BOTH")
ITERATIONS = {4: 16_000, 8: 12_000, 16: 8_000,  # trees of several thousand nodes (past 1k, 4k: the old tiers)
              32: 1_000, 64: 200, 128: 100}  # crowds, with policy extensions: an iteration adds up to 800 nodes
SIZE = {128: 16}  # workspace side [m] of a robot count's maps where it is not the paper's 8 m


def measure(n: int, variant: str, maps: int, iterations: int, density: float = 0.1) -> dict:
    """One configuration, in this process (call it in a fresh one: see :func:`run`)."""
    import jax

    from experiments.cells import variant_binding
    from ldh_jax.generate import EVAL_SEED, generate_maps
    from ldh_jax.learned.checkpoints import load_default_heads
    from ldh_jax.planner import PlannerConfig, PlanOptions, plan_instances

    kernels = []

    class Count(logging.Handler):
        def emit(self, record):
            if "Compiling jit(run_chunk)" in record.getMessage():
                kernels.append(1)

    jax.config.update("jax_log_compiles", True)
    logger = logging.getLogger("jax._src.interpreters.pxla")
    logger.addHandler(Count())
    logger.propagate = False  # counted, not printed
    insts = generate_maps(n, density, maps, EVAL_SEED, size=SIZE.get(n))
    b = variant_binding(variant, PlannerConfig.capacity, load_default_heads)
    config = b.config
    from ldh_jax.planner import EngineConfig
    from ldh_jax.planner.engine import padded_obstacles, estimate_memory

    engine = EngineConfig().resolved()
    estimate = estimate_memory(maps, n, padded_obstacles(insts, engine), config, engine)
    t0 = time.perf_counter()
    res = plan_instances(insts, config, PlanOptions(seed=0, max_iterations=iterations, batch=maps, progress=False,
                                                    keep_trees=False), steer_fn=b.steer_fn, distance_fn=b.distance_fn)
    wall = time.perf_counter() - t0
    its = sum(r.iterations for r in res)
    compiled = max(r.compile_seconds for r in res)  # one batch: every map counts the same compilations
    import resource

    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024  # bytes (Linux reports KiB)
    return dict(N=n, variant=variant, density=density, maps=maps, iterations=its, solved=sum(r.success for r in res),
                max_nodes=max(r.nodes for r in res), kernels=len(kernels), compile_s=compiled, wall_s=wall,
                ms_per_iteration=1e3 * sum(r.map_seconds for r in res) / max(its, 1),
                memory_estimate_gb=estimate / 1e9, peak_rss_gb=peak / 1e9)


def median_row(runs: list[dict]) -> dict:
    """One configuration's row from its repeated runs: the run of median ms per iteration (the lower median of an
    even count), with every run's ms per iteration and compile seconds beside it. The runs must have grown the
    same trees (an iteration budget: the same iterations and largest tree), so only their times may differ."""
    trees = {(r["iterations"], r["max_nodes"]) for r in runs}
    if len(trees) != 1:
        raise ValueError(f"repeated runs grew different trees: (iterations, largest tree) {sorted(trees)}")
    ordered = sorted(runs, key=lambda r: r["ms_per_iteration"])
    row = dict(ordered[(len(ordered) - 1) // 2])
    if len(runs) > 1:
        row["ms_per_iteration_runs"] = [r["ms_per_iteration"] for r in runs]
        row["compile_s_runs"] = [r["compile_s"] for r in runs]
    return row


def _ms(row: dict) -> str:
    """A row's ms per iteration, with the range of its repeated runs where it has several."""
    runs = row.get("ms_per_iteration_runs")
    text = f"{row['ms_per_iteration']:.3f}"
    return text if not runs else f"{text} ({min(runs):.3f}–{max(runs):.3f}, {len(runs)} runs)"


def run(robots, variants=VARIANTS, maps: int = 3, progress: bool = True, density: float = 0.1,
        repeats: int = 1) -> list[dict]:
    rows = []
    env = {k: v for k, v in os.environ.items() if k != "JAX_COMPILATION_CACHE_DIR"}
    env["LDH_JAX_COMPILE_CACHE"] = "off"  # every kernel compiled by XLA
    print(f"{'N':>3} {'variant':>8} {'kernels':>7} {'compile s':>9} {'ms/iteration':>12} {'max nodes':>9} {'solved':>6} "
          f"{'peak GB':>7}", flush=True)
    for n in robots:
        for variant in variants:
            arg = json.dumps(dict(n=n, variant=variant, maps=maps, iterations=ITERATIONS.get(n, 8000), density=density))
            runs = []
            for _ in range(repeats):  # each in a fresh process: one run's time is one sample of a noisy machine
                done = subprocess.run([sys.executable, "-m", "experiments.bench.compile", "--worker", arg], env=env,
                                      capture_output=True, text=True)
                if done.returncode != 0:
                    raise RuntimeError(f"worker {arg} failed: {done.stderr.strip().splitlines()[-1:]}")
                runs.append(json.loads(done.stdout.strip().splitlines()[-1]))
            row = median_row(runs)
            rows.append(row)
            print(f"{n:>3} {variant:>8} {row['kernels']:>7} {row['compile_s']:>9.1f} {row['ms_per_iteration']:>12.3f} "
                  f"{row['max_nodes']:>9} {row['solved']:>3}/{row['maps']} {row.get('peak_rss_gb', 0):>7.2f}", flush=True)
    return rows


def _before_rows(before: dict) -> dict:
    """{(N, variant, density): row} of an earlier compile.json (of its default tier growth, 4, where it has several)."""
    out = {}
    for r in before["rows"]:
        if r.get("growth", 4) == 4:
            out[(r["N"], r["variant"], r.get("density", 0.1))] = r
    return out


def compile_markdown(result: dict) -> str:
    """The README table of the benchmark JSON ``result`` (with its ``before`` rows beside, where recorded)."""
    rows, before = result["rows"], _before_rows(result["before"]) if result.get("before") else {}
    maps = rows[0]["maps"]
    density = f"{100 * rows[0].get('density', 0.1):.0f}%"
    head = (f"{maps} held-out map{'s' if maps != 1 else ''} per row ({density} obstacles; 16 m maps at 128 robots), one batch, the "
            f"iteration budget of each robot count, the persistent cache off; {result['machine']}.")
    if not before:
        mem = all("peak_rss_gb" in r for r in rows)
        lines = [head, "", "| robots | variant | kernels compiled | compile [s] | ms per iteration | largest tree |"
                 + (" memory estimate [GB] | peak RSS [GB] |" if mem else ""),
                 "|---|---|---|---|---|---|" + ("---|---|" if mem else "")]
        lines += [f"| {r['N']} | {r['variant']} | {r['kernels']} | {r['compile_s']:.1f} | {_ms(r)} | "
                  f"{r['max_nodes']} |" + (f" {r['memory_estimate_gb']:.2f} | {r['peak_rss_gb']:.2f} |" if mem else "")
                  for r in rows]
        return "\n".join(lines) + "\n"
    lines = [head + f" Before: {result['before']['code']}, the same machine and maps.", "",
             "| robots | variant | kernels before | kernels | compile before [s] | compile [s] | "
             "ms per iteration before | ms per iteration | largest tree |", "|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        b = before.get((r["N"], r["variant"], r.get("density", 0.1)))
        if b is None or b["max_nodes"] != r["max_nodes"]:
            raise ValueError(f"the before rows have no run of {r['N']} robots, {r['variant']} on the same trees")
        lines.append(f"| {r['N']} | {r['variant']} | {b['kernels']} | {r['kernels']} | {b['compile_s']:.1f} | "
                     f"{r['compile_s']:.1f} | {_ms(b)} | {_ms(r)} | "
                     f"{r['max_nodes']} |")
    return "\n".join(lines) + "\n"


@cli_main()
def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m experiments.bench.compile", description=__doc__.split("\n")[0])
    ap.add_argument("--robots", type=int, nargs="+", default=[4, 8, 16], help="robot counts")
    ap.add_argument("--variants", nargs="+", default=list(VARIANTS), help="planner variants (learned heads)")
    ap.add_argument("--maps", type=int, default=3, help="maps per configuration (one batch)")
    ap.add_argument("--density", type=float, default=0.1, help="obstacle density of the maps (0.1 or 0.2)")
    ap.add_argument("--repeats", type=int, default=1,
                    help="runs of each configuration, each in a fresh process; the row is the median run's")
    ap.add_argument("--before", default=None, metavar="FILE",
                    help="a compile.json of earlier code, kept in the output beside these rows")
    ap.add_argument("--before-code", default=None, metavar="TEXT",
                    help="what --before measured (e.g. a commit and what it compiled), as the table names it")
    ap.add_argument("--out", default=None, metavar="DIR",
                    help="folder for compile.json (e.g. docs/results/bench); none: print only")
    ap.add_argument("--no-progress", action="store_true", help="no progress bar")
    ap.add_argument("--worker", default=None, help=argparse.SUPPRESS)
    a = ap.parse_args(argv)
    if a.worker is not None:
        kw = json.loads(a.worker)
        print(json.dumps(measure(kw["n"], kw["variant"], kw["maps"], kw["iterations"], kw.get("density", 0.1))))
        return 0
    if a.maps < 1:
        raise InputError(None, "--maps", "need maps >= 1")
    if a.repeats < 1:
        raise InputError(None, "--repeats", "need repeats >= 1")
    if not 0.0 <= a.density < 1.0:
        raise InputError(None, "--density", "must lie in [0, 1)")
    before = None
    if a.before is not None:
        if not a.before_code:
            raise InputError(a.before, "--before-code", "say what the earlier file measured")
        try:
            with open(a.before) as fh:
                before = dict(json.load(fh), code=a.before_code)
            _before_rows(before)
        except (OSError, ValueError, KeyError, TypeError) as e:
            raise InputError(a.before, "rows", f"not a compile.json of this benchmark ({e})") from e
    rows = run(a.robots, tuple(a.variants), a.maps, progress=not a.no_progress, density=a.density, repeats=a.repeats)
    if a.out:
        import jax

        from ldh_jax.core.machine import label

        machine = f"{label()}, jax {jax.__version__}"
        path = os.path.join(a.out, "compile.json")
        out = {"machine": machine, "rows": rows}
        if before is not None:
            out["before"] = before
        atomic_write_json(path, out)
        print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
