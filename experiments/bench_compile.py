"""What compilation costs per robot count, and what coarser prefix tiers save.

``python -m experiments.bench_compile [--robots 4 8 16] [--growth 2 4] --out DIR``

Each configuration (robot count, variant, tier growth) runs in a fresh process with the
persistent compilation cache off, so every kernel is compiled by XLA. It plans the same
held-out maps (evaluation seed, 10% obstacles) under an iteration budget, so the trees,
and with them the prefix tiers reached, are the same for every growth (the plans do not
depend on the tiers). A row gives the compilation seconds, the number of planner kernels
compiled (``run_chunk`` executables: one per batch size and prefix tier), the planning
seconds per iteration (compilation apart) and the largest tree.

``PlannerConfig.tier_growth`` g sets the tiers 1k, g·1k, g²·1k, ... then the capacity: a
larger g compiles fewer kernels, and each step scans up to g times the live nodes.
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import platform
import subprocess
import sys
import time

from ldh_jax.core.errors import InputError, cli_main
from ldh_jax.core.fileio import atomic_write_json

VARIANTS = ("NONE", "BOTH")
ITERATIONS = {4: 16_000, 8: 12_000, 16: 8_000}  # trees of several thousand nodes: several tiers each


def measure(n: int, variant: str, growth: int, maps: int, iterations: int) -> dict:
    """One configuration, in this process (call it in a fresh one: see :func:`run`)."""
    import jax

    from experiments.evaluate import variant_binding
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
    insts = generate_maps(n, 0.1, maps, EVAL_SEED)
    b = variant_binding(variant, PlannerConfig.capacity, load_default_heads)
    config = b.config.replace(tier_growth=growth)
    t0 = time.perf_counter()
    res = plan_instances(insts, config, PlanOptions(seed=0, max_iterations=iterations, batch=maps, progress=False,
                                                    keep_trees=False), steer_fn=b.steer_fn, distance_fn=b.distance_fn)
    wall = time.perf_counter() - t0
    its = sum(r.iterations for r in res)
    compiled = max(r.compile_seconds for r in res)  # one batch: every map counts the same compilations
    return dict(N=n, variant=variant, growth=growth, maps=maps, iterations=its, solved=sum(r.success for r in res),
                max_nodes=max(r.nodes for r in res), kernels=len(kernels), compile_s=compiled, wall_s=wall,
                ms_per_iteration=1e3 * sum(r.map_seconds for r in res) / max(its, 1))


def run(robots, growths, variants=VARIANTS, maps: int = 3, progress: bool = True) -> list[dict]:
    rows = []
    env = {k: v for k, v in os.environ.items() if k != "JAX_COMPILATION_CACHE_DIR"}
    env["LDH_JAX_COMPILE_CACHE"] = "off"  # every kernel compiled by XLA
    print(f"{'N':>3} {'variant':>8} {'growth':>6} {'kernels':>7} {'compile s':>9} {'ms/iteration':>12} "
          f"{'max nodes':>9} {'solved':>6}", flush=True)
    for n in robots:
        for variant in variants:
            for g in growths:
                arg = json.dumps(dict(n=n, variant=variant, growth=g, maps=maps, iterations=ITERATIONS.get(n, 8000)))
                done = subprocess.run([sys.executable, "-m", "experiments.bench_compile", "--worker", arg], env=env,
                                      capture_output=True, text=True)
                if done.returncode != 0:
                    raise RuntimeError(f"worker {arg} failed: {done.stderr.strip().splitlines()[-1:]}")
                row = json.loads(done.stdout.strip().splitlines()[-1])
                rows.append(row)
                print(f"{n:>3} {variant:>8} {g:>6} {row['kernels']:>7} {row['compile_s']:>9.1f} "
                      f"{row['ms_per_iteration']:>12.3f} {row['max_nodes']:>9} {row['solved']:>3}/{row['maps']}",
                      flush=True)
    return rows


def compile_markdown(result: dict) -> str:
    """The README table of the benchmark JSON ``result``."""
    rows = result["rows"]
    lines = [f"{rows[0]['maps']} held-out maps per row (10% obstacles), one batch, the iteration budget of each "
             f"robot count, the persistent cache off; {result['machine']}.", "",
             "| robots | variant | tier growth | kernels compiled | compile [s] | ms per iteration | largest tree |",
             "|---|---|---|---|---|---|---|"]
    for r in rows:
        lines.append(f"| {r['N']} | {r['variant']} | {r['growth']} | {r['kernels']} | {r['compile_s']:.1f} | "
                     f"{r['ms_per_iteration']:.3f} | {r['max_nodes']} |")
    return "\n".join(lines) + "\n"


@cli_main()
def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m experiments.bench_compile", description=__doc__.split("\n")[0])
    ap.add_argument("--robots", type=int, nargs="+", default=[4, 8, 16], help="robot counts")
    ap.add_argument("--growth", type=int, nargs="+", default=[2, 4], help="tier growths to compare")
    ap.add_argument("--variants", nargs="+", default=list(VARIANTS), help="planner variants (learned heads)")
    ap.add_argument("--maps", type=int, default=3, help="maps per configuration (one batch)")
    ap.add_argument("--out", default=None, metavar="DIR",
                    help="folder for compile.json (e.g. docs/results/bench); none: print only")
    ap.add_argument("--no-progress", action="store_true", help="no progress bar")
    ap.add_argument("--worker", default=None, help=argparse.SUPPRESS)
    a = ap.parse_args(argv)
    if a.worker is not None:
        kw = json.loads(a.worker)
        print(json.dumps(measure(kw["n"], kw["variant"], kw["growth"], kw["maps"], kw["iterations"])))
        return 0
    if min(a.growth) < 2 or a.maps < 1:
        raise InputError(None, "--growth/--maps", "need growths >= 2 and maps >= 1")
    rows = run(a.robots, a.growth, tuple(a.variants), a.maps, progress=not a.no_progress)
    if a.out:
        import jax

        machine = f"{platform.machine()}, {os.cpu_count()} cores, {jax.devices()[0].device_kind}"
        path = os.path.join(a.out, "compile.json")
        atomic_write_json(path, {"machine": machine, "rows": rows})
        print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
