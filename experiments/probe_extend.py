"""A quick probe of BOTH behind the safety layer with policy extensions on a few held-out maps.

``python -m experiments.probe_extend --robots 16 --density 0.2 --maps 8 --extend-steps 30 --extend-goal-steps 800``

Plans the first maps of ``--seed`` (default: the validation seed, so that choosing settings never
looks at the held-out maps) one at a time (B = 1) with ``--time-limit`` seconds of
each map's own share and prints one line per map (name, solved, iterations, nodes, map
seconds, compile seconds, whether both validators accept the plan). It is how the defaults
of the "+" variants were chosen (``docs/notes/2026-12-19-policy-extensions.md``); the
evaluation (``experiments.evaluate``) is what reports them.
"""

from __future__ import annotations

import argparse
import sys

from ldh_jax.core.errors import cli_main


@cli_main()
def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m experiments.probe_extend", description=__doc__.split("\n")[0])
    ap.add_argument("--robots", type=int, default=16, help="robots per map")
    ap.add_argument("--density", type=float, default=0.2, help="share of obstacle cells")
    ap.add_argument("--maps", type=int, default=8, help="the first maps of --seed")
    ap.add_argument("--seed", type=int, default=7921, help="map seed (default 7921, VALIDATION_SEED: not held out)")
    ap.add_argument("--extend-steps", type=int, default=30, help="L, toward a random target")
    ap.add_argument("--extend-goal-steps", type=int, default=800, help="L_g, toward the goal")
    ap.add_argument("--capacity", type=int, default=50_000, help="tree nodes per map")
    ap.add_argument("--time-limit", type=float, default=8.0, help="seconds of each map's own share")
    ap.add_argument("--safety", default="on", choices=("on", "off"), help="H_s behind the safety layer")
    a = ap.parse_args(argv)
    from ldh_jax.generate import generate_maps
    from ldh_jax.learned.checkpoints import load_default_heads
    from ldh_jax.planner import PlannerConfig, PlanOptions, bind_variant, plan_instances
    from ldh_jax.learned.safety import with_safety
    from ldh_jax.exact.validator import validate

    insts = generate_maps(a.robots, a.density, a.maps, a.seed)
    steer, dist = load_default_heads()
    steer = with_safety(steer) if a.safety == "on" else steer
    config = PlannerConfig(extend_steps=a.extend_steps, extend_goal_steps=a.extend_goal_steps,
                           capacity=a.capacity)
    b = bind_variant("BOTH", config, steer, dist)
    res = plan_instances(insts, b.config, PlanOptions(seed=0, time_limit=a.time_limit, progress=False, batch=1),
                         steer_fn=b.steer_fn, distance_fn=b.distance_fn)
    for inst, r in zip(insts, res):
        ok = validate(inst, r.solution).valid if r.solution else None
        print(r.name, r.success, r.iterations, r.nodes, round(r.map_seconds, 2), round(r.compile_seconds, 1), ok)
    print("solved", sum(r.success for r in res), "/", len(res))
    return 0


if __name__ == "__main__":
    sys.exit(main())
