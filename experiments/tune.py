"""BOTH+'s defaults checked on validation maps: each setting beside its alternatives, map by map.

``python -m experiments.tune --configs n16_d20 n32_d20 n64_d10_free --maps 10 --variation default
--variation perturb=off --variation extend_goal_steps=300 --out docs/results/tuning``

Every variation is BOTH+ as ``ldh_jax.plan --variant BOTH+`` binds it (the safety layer, guidance and
perturbations on) with the settings it names changed: a :class:`ldh_jax.planner.PlannerConfig` field
(``extend_goal_steps=300``, ``perturb_reach=0.4``), one of bind_variant's switches (``perturb=off``,
``guidance=off``, ``safety=off``), ``lookahead=5`` (the guidance's), ``heuristics=analytic`` (the PD
controller and the metric in the heads' slots) or ``batch=4``. The maps are ``--seed``'s (default:
:data:`ldh_jax.generate.VALIDATION_SEED`, which no table reports: choosing a default never looks at the
evaluation's maps), ``--time-limit`` seconds of each map's own share (8 s, the CPU protocol's), one map
per batch unless ``batch`` says otherwise. Each (variation, configuration) is one resumable cell of
``OUT/cells/``; ``OUT/results.csv`` and ``OUT/summary.md`` (solved, the first rollout's and the
search's solutions: :func:`experiments.report.attribution_table`) are rebuilt at the end.
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import sys

from ldh_jax.core.errors import InputError, cli_main
from ldh_jax.core.fileio import atomic_write_text
from ldh_jax.core.settings import guard_settings
from ldh_jax.generate import VALIDATION_SEED
from ldh_jax.instances.results import read_results, write_results

SWITCHES = ("perturb", "guidance", "safety")


def parse_variation(text: str) -> tuple[str, dict]:
    """``"extend_goal_steps=300,perturb=off"`` -> (its name, {setting: value}); ``default``: none changed."""
    from ldh_jax.planner import PlannerConfig

    if text == "default":
        return text, {}
    fields = {f.name: f for f in dataclasses.fields(PlannerConfig)}
    out = {}
    for part in text.split(","):
        key, sep, raw = part.partition("=")
        if not sep:
            raise InputError(None, "--variation", f"expected key=value in {text!r}")
        if key in SWITCHES:
            if raw not in ("on", "off"):
                raise InputError(None, "--variation", f"{key} takes on or off, got {raw!r}")
            out[key] = raw == "on"
        elif key == "heuristics":
            if raw not in ("learned", "analytic"):
                raise InputError(None, "--variation", f"heuristics is learned or analytic, got {raw!r}")
            out[key] = raw
        elif key in ("lookahead", "batch"):
            out[key] = int(raw)
        elif key in fields and key not in ("guidance", "observation"):
            default = fields[key].default
            try:
                out[key] = (raw in ("on", "true", "1")) if isinstance(default, bool) else type(default)(raw)
            except ValueError:
                raise InputError(None, "--variation", f"{key} cannot be {raw!r}") from None
        else:
            raise InputError(None, "--variation", f"unknown setting {key!r} (a PlannerConfig field, "
                                                  f"{', '.join(SWITCHES)}, heuristics, lookahead or batch)")
    return text, out


def binding(settings: dict, heads):
    """BOTH+ with ``settings`` applied: (Binding, batch or None)."""
    from ldh_jax.learned.guidance import GuidanceConfig
    from ldh_jax.planner import PlannerConfig, analytic_heuristics, bind_variant

    settings = dict(settings)
    switches = {k: settings.pop(k) for k in SWITCHES if k in settings}
    steer, dist = analytic_heuristics() if settings.pop("heuristics", "learned") == "analytic" else heads()
    batch = settings.pop("batch", None)
    lookahead = settings.pop("lookahead", None)
    config = PlannerConfig(**settings)
    if lookahead is not None:
        config = config.replace(guidance=GuidanceConfig(lookahead=lookahead))
    return bind_variant("BOTH+", config, steer, dist, **switches), batch


def run(configs: list[str], variations: list[str], maps: int, seed: int, time_limit: float, out: str,
        progress: bool = True, log=print) -> list[dict]:
    from experiments.evaluate import parse_config
    from ldh_jax.generate import generate_maps
    from ldh_jax.learned.checkpoints import load_default_heads
    from ldh_jax.plan import result_rows
    from ldh_jax.planner import PlanOptions, plan_instances

    parsed = [parse_variation(v) for v in variations]
    specs = [parse_config(c) for c in configs]
    guard_settings(out, {"maps": maps, "seed": seed, "time_limit": time_limit}, "tuning cells")
    cache: dict = {}

    def heads():
        if "heads" not in cache:
            cache["heads"] = load_default_heads()
        return cache["heads"]

    rows: list[dict] = []
    for name, settings in parsed:
        for spec in specs:
            path = os.path.join(out, "cells", f"{spec.name}__{name.replace('=', '-').replace(',', '_')}.csv")
            if os.path.exists(path):
                log(f"[skip] {spec.name} {name}: done ({path})")
                rows += read_results(path)
                continue
            insts = generate_maps(spec.robots, spec.density, maps, seed, robot_type=spec.robot_type,
                                  placement=spec.placement, obstacles=spec.obstacles, size=spec.size)
            b, batch = binding(settings, heads)
            res = plan_instances(insts, b.config, PlanOptions(seed=seed, time_limit=time_limit, batch=batch or 1,
                                                              progress=progress, keep_trees=False),
                                 steer_fn=b.steer_fn, distance_fn=b.distance_fn)
            cell = result_rows(insts, res, os.path.join(out, "solutions", name, spec.name), out, variant=name,
                               seed=seed)
            cell = [{**r, "config": spec.name} for r in cell]
            write_results(path, cell)
            log(f"[done] {spec.name} {name}: {sum(int(r['success']) for r in cell)}/{len(cell)} solved")
            rows += read_results(path)
    # The folder's every cell, also those of earlier calls (other configurations or variations).
    import glob

    rows = [r for path in sorted(glob.glob(os.path.join(out, "cells", "*.csv"))) for r in read_results(path)]
    write_results(os.path.join(out, "results.csv"), rows)
    from experiments.report import attribution_table

    seen = list(dict.fromkeys(r["variant"] for r in rows))
    order = [n for n, _ in parsed] + [v for v in seen if v not in {n for n, _ in parsed}]
    text = (f"BOTH+ on {maps} maps per configuration of seed {seed}, {time_limit:g} s of each map's own share "
            "(`python -m experiments.tune`):\n\n" + attribution_table(rows, order))
    atomic_write_text(os.path.join(out, "summary.md"), text)
    return rows


@cli_main(ValueError)
def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m experiments.tune", description=__doc__.split("\n")[0])
    ap.add_argument("--configs", nargs="+", default=["n16_d20", "n32_d20", "n64_d10_free"],
                    help="configurations by name (n16_d20, n64_d10_free, n8_b10_free, n128_d10_w16, ...)")
    ap.add_argument("--variation", action="append", dest="variations", metavar="KEY=VALUE[,KEY=VALUE]",
                    help="a variation of BOTH+'s defaults (repeat the flag; 'default' for none changed)")
    ap.add_argument("--maps", type=int, default=10, help="maps per configuration")
    ap.add_argument("--seed", type=int, default=VALIDATION_SEED,
                    help=f"map and planner seed (default {VALIDATION_SEED}, the validation maps)")
    ap.add_argument("--time-limit", type=float, default=8.0, help="seconds of each map's own share")
    ap.add_argument("--out", metavar="DIR", required=True, help="output folder (resumable)")
    ap.add_argument("--no-progress", action="store_true", help="no progress bars")
    a = ap.parse_args(argv)
    if a.maps < 1 or a.time_limit <= 0:
        raise InputError(None, "--maps/--time-limit", "must be positive")
    rows = run(a.configs, a.variations or ["default"], a.maps, a.seed, a.time_limit, a.out, not a.no_progress)
    with open(os.path.join(a.out, "summary.md")) as fh:
        print(fh.read())
    print(f"wrote {os.path.join(a.out, 'results.csv')} ({len(rows)} rows) and summary.md")
    return 0


if __name__ == "__main__":
    sys.exit(main())
