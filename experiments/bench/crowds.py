"""What one closed-loop step costs per robot count: the observation's neighbour search, the head, the safety
layer and the exact joint edge check, at 16 to 128 robots.

``python -m experiments.bench.crowds [--robots 16 32 64 128] [--densities 0.1 0.2] --out DIR``

A policy extension in the planner is this step repeated (``ldh_jax.planner.extend``), so its cost per
robot tells whether crowds cost what their robots do or more. Each part runs alone, jitted, on one held-out
map of the robot count and obstacle density (the paper's 8 m maps up to 64 robots, 16 m maps at 128), its
compilation apart, the median of ``--repeats`` timed calls of ``--steps`` steps each (a ``lax.scan``, so the
host is out of the loop). The observation's neighbour search and the edge check's pairs are all-pairs
(N² distances), the head and the layer per robot: the table's per-robot column shows which part grows
faster than the robots. Two edge checks: every box measured (an ApproxSteer edge's, the validator's), and
the step check (``edge_check(..., screen=STEP_SCREEN)``: the nearest boxes of each robot measured, as the
closed loop and the policy extensions check their steps). The closed-loop step is the closed loop's: the
step check's verdict keeps or stops the step.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import time

from ldh_jax.core.errors import InputError, cli_main
from ldh_jax.core.fileio import atomic_write_json

PARTS = ("observation", "head", "safety layer", "edge check", "step check", "closed-loop step")


def measure(n: int, steps: int, repeats: int, density: float = 0.1) -> dict:
    import jax
    import jax.numpy as jnp
    import numpy as np

    from ldh_jax.exact.dynamics import STEP_SCREEN, edge_check
    from ldh_jax.generate import EVAL_SEED, generate_maps
    from ldh_jax.instances.problem import to_problem
    from ldh_jax.learned.checkpoints import load_steer
    from ldh_jax.learned.guidance import GuidanceConfig, with_fields
    from ldh_jax.learned.observation import ObservationConfig, observe
    from ldh_jax.learned.policy import safe_control
    from ldh_jax.learned.safety import SafetyConfig, safe_action
    from ldh_jax.instances.problem import stack_problems

    inst = generate_maps(n, density, 1, EVAL_SEED, size=16 if n > 64 else None)[0]
    problem = jax.tree.map(lambda a: a[0], with_fields(stack_problems([inst]), GuidanceConfig()))
    problem = jax.device_put(problem)
    steer, obs_cfg, layer = load_steer(), ObservationConfig(), SafetyConfig()
    x0 = jnp.asarray(to_problem(inst).start)

    def scan(body):
        @jax.jit
        def run(x):
            def step(x, _):
                return body(x), None
            return jax.lax.scan(step, x, None, length=steps)[0]
        return run

    def obs_of(x):
        return observe(x, problem.goal, problem, obs_cfg)

    def nudge(x, u):  # a state that depends on the part's output, so nothing is optimised away
        return x.at[:, 2:].add(1e-6 * jnp.tanh(u))

    bodies = {
        "observation": lambda x: nudge(x, obs_of(x).neighbors[:, 0, :2]),
        "head": lambda x: nudge(x, steer(jax.lax.stop_gradient(obs_of(x)))),
        "safety layer": lambda x: nudge(x, safe_action(obs_of(x), jnp.zeros_like(x[:, :2]), layer)),
        "edge check": lambda x: nudge(x, jnp.where(edge_check(x, jnp.zeros_like(x[:, :2]), 0.1, problem)[1],
                                                   1.0, 0.0) * jnp.ones_like(x[:, :2])),
        "step check": lambda x: nudge(x, jnp.where(edge_check(x, jnp.zeros_like(x[:, :2]), 0.1, problem,
                                                              screen=STEP_SCREEN)[1], 1.0, 0.0) * jnp.ones_like(x[:, :2])),
        "closed-loop step": lambda x: closed_loop_step(x),
    }

    def closed_loop_step(x):
        u = safe_control(x, safe_action(obs_of(x), steer(obs_of(x)), layer), 0.1, problem)
        x1, ok = edge_check(x, u, 0.1, problem, screen=STEP_SCREEN)
        return jnp.where(ok, x1, nudge(x, u))  # the verdict is used, so the check is not optimised away

    row = {"N": n, "density": density, "boxes": int(inst.box_lo.shape[0]), "steps": steps}
    for part, body in bodies.items():
        run = scan(body)
        t0 = time.perf_counter()
        jax.block_until_ready(run(x0))
        row[f"{part} compile_s"] = time.perf_counter() - t0
        times = []
        for _ in range(repeats):
            t0 = time.perf_counter()
            jax.block_until_ready(run(x0))
            times.append(time.perf_counter() - t0)
        row[f"{part} ms_per_step"] = 1e3 * float(np.median(times)) / steps
    return row


def crowds_markdown(result: dict) -> str:
    """The table of the benchmark's JSON: milliseconds per step and microseconds per robot of each part."""
    rows = result["rows"]
    head = "| robots | " + " | ".join(f"{p} [ms]" for p in PARTS) + " | closed-loop step per robot [µs] |"
    lines = [f"One held-out map per robot count and density (16 m at 128 robots), the median of "
             f"{result['repeats']} calls of {rows[0]['steps']} steps; {result['machine']}.", "",
             head.replace("| robots |", "| robots | obstacles | boxes |"), "|---|---|---|" + "---|" * (len(PARTS) + 1)]
    for r in rows:
        cells = " | ".join(f"{r[f'{p} ms_per_step']:.3f}" if f"{p} ms_per_step" in r else "–" for p in PARTS)
        per = 1e3 * r["closed-loop step ms_per_step"] / r["N"]
        density = f"{100 * r['density']:.0f}%" if "density" in r else "10%"
        lines.append(f"| {r['N']} | {density} | {r.get('boxes', '–')} | {cells} | {per:.1f} |")
    return "\n".join(lines) + "\n"


@cli_main()
def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m experiments.bench.crowds", description=__doc__.split("\n")[0])
    ap.add_argument("--robots", type=int, nargs="+", default=[16, 32, 64, 128], help="robot counts")
    ap.add_argument("--densities", type=float, nargs="+", default=[0.1, 0.2], help="obstacle densities")
    ap.add_argument("--steps", type=int, default=50, help="steps per timed call")
    ap.add_argument("--repeats", type=int, default=5, help="timed calls per part (their median is reported)")
    ap.add_argument("--out", default=None, metavar="DIR", help="folder for crowds.json (default: print only)")
    a = ap.parse_args(argv)
    if a.steps < 1 or a.repeats < 1 or min(a.robots) < 1:
        raise InputError(None, "--steps/--repeats/--robots", "must be positive")
    if not all(0 <= d < 1 for d in a.densities):
        raise InputError(None, "--densities", "must lie in [0, 1)")
    from ldh_jax.core.machine import machine

    m = machine()
    rows = []
    for n, density in ((n, d) for n in a.robots for d in a.densities):
        rows.append(measure(n, a.steps, a.repeats, density))
        print(json.dumps({k: round(v, 4) if isinstance(v, float) else v for k, v in rows[-1].items()}), flush=True)
    result = {"rows": rows, "repeats": a.repeats, "python": platform.python_version(),
              "machine": f"{m['machine']}, {m['cpu_count']} cores ({m['cpu_model']}), jax {m['jax']}"}
    print(crowds_markdown(result))
    if a.out:
        os.makedirs(a.out, exist_ok=True)
        atomic_write_json(os.path.join(a.out, "crowds.json"), result)
    return 0


if __name__ == "__main__":
    sys.exit(main())
