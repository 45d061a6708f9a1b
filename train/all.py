"""End to end: expert data -> steer -> rollouts -> distance -> evaluation, in one command.

``python -m train.all --out DIR [--data EXISTING] [--robots 4 8] [--density 0.1 0.2]
[--maps N] [--config small|paper] [--export ldh_jax/pretrained]``

``python -m train.all --out X --export ldh_jax/pretrained --export-only STEER_W DISTANCE_W``
exports two finished workdirs without training.

Stages write under DIR and are each resumable, so rerunning the command after an
interrupt continues where it stopped:

* ``DIR/data``: expert shards from ``train.data`` (skipped with ``--data``);
* ``DIR/steer``: steer head + closed-loop evaluation on held-out maps;
* with ``--dagger-rounds R``: ``DIR/dagger<r>`` (expert relabels of the previous steer head's
  states, :mod:`train.dagger`) and ``DIR/steer<r>``, trained on the expert data and every
  round's relabels so far; the last round's head goes on;
* ``DIR/rollouts``: the steer head rolled out on the held-out maps, as solution files;
* ``DIR/distance``: distance head on cost-to-go labels + Spearman on held-out rollouts;
* ``DIR/summary.json``, and with ``--export`` the two heads and their ``CARD.md``.
"""

from __future__ import annotations

import argparse
import os
import sys
import time

from ldh_jax.core.errors import InputError, cli_main
from ldh_jax.core.fileio import atomic_write_json, atomic_write_text, read_json
from ldh_jax.generate import generate_maps
from ldh_jax.learned.checkpoints import export_head
from ldh_jax.instances.problem import save_instance
from train.rollout import EVAL_SEED, format_eval
from train.trainer import CONFIGS


def run_data(out: str, robots, densities, maps: int, seed: int, workers: int, progress: bool = True) -> str:
    try:
        from train import data as data_mod
    except ImportError as err:
        raise InputError(None, "train.data", f"the expert data pipeline is not available ({err}); pass --data DIR") from None
    argv = ["--robots", *map(str, robots), "--density", *map(str, densities), "--maps", str(maps),
            "--out", out, "--seed", str(seed), "--workers", str(workers)] + ([] if progress else ["--no-progress"])
    rc = data_mod.main(argv)
    if rc:
        raise InputError(out, None, f"train.data exited with status {rc}")
    return out


def run_all(out: str, *, data: str | None, robots, densities, maps: int, config: str, seed: int, workers: int,
            eval_maps: int, distance_maps: int, heldout_maps: int, epochs: int | None, export: str | None,
            dagger_rounds: int = 0, dagger_maps: int = 250, progress: bool = True) -> dict:
    from train.distance import train_distance
    from train.rollout import run_files
    from train.steer import train_steer
    from ldh_jax.learned.checkpoints import load_head
    from ldh_jax.learned.policy import RolloutConfig

    os.makedirs(out, exist_ok=True)
    over = {} if epochs is None else {"epochs": epochs}
    timings = {}
    t = time.perf_counter()
    data_dir = data or run_data(os.path.join(out, "data"), robots, densities, maps, seed, workers, progress)
    timings["data"] = time.perf_counter() - t

    t = time.perf_counter()
    steer_w = os.path.join(out, "steer")
    steer = train_steer(data_dir, steer_w, config, seed, eval_maps=eval_maps, progress=progress, **over)
    timings["steer"] = time.perf_counter() - t

    dirs = [data_dir]
    for r in range(1, dagger_rounds + 1):
        from train.dagger import DaggerConfig, build_dagger

        t = time.perf_counter()
        dag = os.path.join(out, f"dagger{r}")
        build_dagger(steer_w, dag, DaggerConfig(robots=tuple(robots), densities=tuple(densities), maps=dagger_maps,
                                                seed=DaggerConfig.seed + r - 1), workers, progress)
        dirs.append(os.path.join(dag, "shards"))
        steer_w = os.path.join(out, f"steer{r}")
        steer = train_steer(dirs, steer_w, config, seed, eval_maps=eval_maps, progress=progress, **over)
        timings[f"dagger{r}"] = time.perf_counter() - t

    t = time.perf_counter()
    maps_dir = os.path.join(out, "eval_maps")
    paths = []
    for n in robots:
        for d in densities:
            for inst in generate_maps(n, d, min(eval_maps, 10), EVAL_SEED):
                path = os.path.join(maps_dir, inst.name + ".yaml")
                save_instance(inst, path)
                paths.append(path)
    head = load_head(steer_w, "steer")
    rows = run_files(paths, os.path.join(out, "rollouts"), steer_w, RolloutConfig(obs=head.obs_cfg), seed)
    timings["rollouts"] = time.perf_counter() - t

    t = time.perf_counter()
    configs = tuple((n, d) for n in robots for d in densities)
    dist = train_distance(steer_w, os.path.join(out, "distance"), config, seed, maps=distance_maps,
                          heldout_maps=heldout_maps, configs=configs, progress=progress, **over)
    timings["distance"] = time.perf_counter() - t

    summary = {
        "steer": {k: v for k, v in steer.items()},
        "rollouts": {"maps": len(rows), "success": sum(bool(r["success"]) for r in rows)},
        "distance": {k: v for k, v in dist.items() if k not in ("train_rollouts", "heldout_rollouts")},
        "seconds": timings,
    }
    atomic_write_json(os.path.join(out, "summary.json"), summary)
    if export:
        export_pretrained(steer_w, os.path.join(out, "distance"), export, steer, dist)
    return summary


def export_pretrained(steer_w: str, distance_w: str, dest: str, steer: dict, dist: dict) -> None:
    """Write ``dest/steer``, ``dest/distance`` (best steps only, no optimizer state), ``dest/CARD.md``."""
    import shutil

    for kind, w, s in (("steer", steer_w, steer), ("distance", distance_w, dist)):
        target = os.path.join(dest, kind)
        if os.path.exists(target):
            shutil.rmtree(target)
        keep = {k: s[k] for k in ("points", "n_train", "n_val", "split", "best_epoch", "best_val_loss", "config", "seed")
                if k in s}
        for k in ("closed_loop", "spearman", "heldout_points", "spearman_by_config", "safety"):
            if k in s:
                keep[k] = s[k]
        export_head(w, target, {"summary": keep})
    from ldh_jax.learned.checkpoints import load_head

    models = {kind: load_head(os.path.join(dest, kind), kind).model_cfg for kind in ("steer", "distance")}
    atomic_write_text(os.path.join(dest, "CARD.md"), card_text(steer, dist, models))


def _sources(steer: dict) -> str:
    dirs = steer.get("data")
    if not dirs:
        return "`train.data`"
    dirs = [dirs] if isinstance(dirs, str) else dirs
    names = []
    for d in dirs:  # name the dataset folder, not its "shards" subfolder
        head, tail = os.path.split(os.path.normpath(d))
        names.append(os.path.basename(head) if tail == "shards" and head else tail)
    return ", ".join(f"`{n}`" for n in names)


def _architecture(kind: str, m) -> str:
    """One head's layer sizes, e.g. "steer: φ 4→128→32, ρ 32→128→32, Ψ 70→128→2"."""
    z, arrow = m.latent, "→"
    phi = arrow.join(str(v) for v in (4, *m.phi_hidden, z))
    rho = arrow.join(str(v) for v in (z, *m.rho_hidden, z))
    psi = arrow.join(str(v) for v in (2 * z + 6, *m.psi_hidden, m.out_dim))
    return f"{kind}: φ {phi}, ρ {rho}, Ψ {psi}"


def card_text(steer: dict, dist: dict, models: dict | None = None) -> str:
    """The card; ``models`` ({"steer": ModelConfig, "distance": ...}) gives the layer sizes."""
    arch = ("; ".join(_architecture(k, m) for k, m in models.items()) if models
            else "φ 4→64→16, ρ 16→64→16, Ψ 38→64→out")
    lines = [
        "# Shipped heads: steer and distance (Deep Sets, Flax NNX)",
        "",
        f"Loaded by `ldh_jax.load_default_heads()`. Architecture: {arch}",
        "(Ψ reads both set encodings, the goal part and the robot's own velocity), ReLU, masked sums over",
        "≤ 6 neighbours (relative state) and ≤ 6 obstacles (box centre relative to the robot, and half-size;",
        "walls as zero-size boxes at their closest points), r_sense 3 m.",
        "",
        "## Steer",
        f"- Data: {steer['points']} expert (observation, acceleration) pairs from {_sources(steer)}"
        f" ({steer['n_train']} train / {steer['n_val']} validation, split by {steer.get('split', 'point')}).",
        f"- Config: `{steer['config']}`, seed {steer['seed']}; validation MSE"
        f" {steer['best_val_loss']:.4g} at the exported epoch {steer['best_epoch']}; final train MSE {steer['final_train_loss']:.4g};"
        f" {steer['train_seconds_total']:.0f} s of training.",
    ]
    if "closed_loop" in steer:
        ro = steer.get("rollout", {})
        lines += [f"- Closed-loop success of the steer policy alone (dt {ro.get('dt', '?')} s, horizon"
                  f" {ro.get('max_steps', '?')} steps, per-robot goal, exact collision checks) on held-out generated maps (seed {steer.get('eval_seed', EVAL_SEED)}):", "",
                  format_eval(steer["closed_loop"]), ""]
    ok = sum(v["success"] for v in dist["train_rollouts"].values())
    tot = sum(v["maps"] for v in dist["train_rollouts"].values())
    arr = sum(v.get("robots_arrived", 0) for v in dist["train_rollouts"].values())
    rob = sum(v.get("robot_runs", 0) for v in dist["train_rollouts"].values())
    lines += [
        "",
        "## Distance",
        f"- Data: {dist['points']} cost-to-go points (Σ‖u‖²Δt to the robot's arrival in its goal region) from"
        f" {arr}/{rob} robots that arrived in steer rollouts on {tot} training maps ({ok} rollouts succeeded"
        " for every robot); robots that never arrived are dropped.",
        f"- Config: `{dist['config']}`, output unit {dist['distance_scale']}; validation MSE"
        f" {dist['best_val_loss']:.4g} at the exported epoch {dist['best_epoch']}.",
    ]
    if dist.get("safety"):
        lines.append("- The steer rollouts ran behind the safety layer (`ldh_jax.learned.safety`), as H_s does in the planner"
                     " with `--safety on`.")
    if "spearman" in dist:
        lines.append(f"- Spearman rank correlation on {dist['heldout_points']} held-out rollout points:"
                     f" {dist['spearman']:.3f}.")
    if "spearman_by_config" in dist:
        lines += ["", "| held-out rollouts | points | Spearman |", "|---|---|---|"]
        for name, v in sorted(dist["spearman_by_config"].items()):
            lines.append(f"| {name} | {v['points']} | {v['spearman']:.3f} |")
    lines += [
        "",
        "## Data, training and closed-loop results",
        "",
        "How the heads were made and what they do alone, generated by `python -m experiments.claims --docs` from",
        "`docs/results/heads/` and `docs/results/closed_loop/` (the expert, the data, the training and the commands:",
        "[`docs/heads.md`](../../docs/heads.md)):",
        "",
        "<!-- heads:begin -->",
        "<!-- heads:end -->",
    ]
    return "\n".join(lines) + "\n"


def _summary(workdir: str) -> dict:
    return read_json(os.path.join(workdir, "summary.json"), "training summary")


@cli_main()
def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m train.all", description=__doc__.split("\n")[0])
    ap.add_argument("--out", metavar="DIR", required=True, help="output folder of every stage (resumable)")
    ap.add_argument("--data", default=None, help="existing expert shards (skips the data stage)")
    ap.add_argument("--robots", type=int, nargs="+", default=[4, 8], help="robot counts of the data")
    ap.add_argument("--density", type=float, nargs="+", default=[0.1, 0.2], help="obstacle densities of the data")
    ap.add_argument("--maps", type=int, default=50, help="expert maps per (robots, density)")
    ap.add_argument("--workers", type=int, default=1, help="expert worker processes")
    ap.add_argument("--config", default="small", choices=sorted(CONFIGS), help="model and training preset")
    ap.add_argument("--seed", type=int, default=0, help="seed of the data and training")
    ap.add_argument("--epochs", type=int, default=None, help="override both heads' epoch counts")
    ap.add_argument("--eval-maps", type=int, default=20, help="held-out maps per config for closed loop")
    ap.add_argument("--distance-maps", type=int, default=200, help="rollout maps per config for distance labels")
    ap.add_argument("--heldout-maps", type=int, default=40,
                    help="held-out maps per configuration of the final evaluation")
    ap.add_argument("--dagger-rounds", type=int, default=0, help="DAgger rounds after the first steer head")
    ap.add_argument("--dagger-maps", type=int, default=250, help="policy rollout maps per config per round")
    ap.add_argument("--export", default=None, help="write the heads and CARD.md here (e.g. ldh_jax/pretrained)")
    ap.add_argument("--export-only", nargs=2, metavar=("STEER_W", "DISTANCE_W"), default=None,
                    help="only export two finished workdirs (train.steer / train.distance) to --export")
    ap.add_argument("--no-progress", action="store_true", help="no progress bars")
    args = ap.parse_args(argv)
    if args.export_only:
        if not args.export:
            raise InputError(None, "--export", "required with --export-only")
        steer_w, dist_w = args.export_only
        export_pretrained(steer_w, dist_w, args.export, _summary(steer_w), _summary(dist_w))
        print(f"exported heads and CARD.md to {args.export}")
        return 0
    s = run_all(args.out, data=args.data, robots=args.robots, densities=args.density, maps=args.maps,
                config=args.config, seed=args.seed, workers=args.workers, eval_maps=args.eval_maps,
                distance_maps=args.distance_maps, heldout_maps=args.heldout_maps, epochs=args.epochs,
                export=args.export, dagger_rounds=args.dagger_rounds, dagger_maps=args.dagger_maps,
                progress=not args.no_progress)
    st, di = s["steer"], s["distance"]
    print(f"steer: {st['points']} points, val MSE {st['best_val_loss']:.4g}")
    if "closed_loop" in st:
        print(format_eval(st["closed_loop"]))
    print(f"rollouts: {s['rollouts']['success']}/{s['rollouts']['maps']} held-out maps solved by steer alone")
    print(f"distance: {di['points']} points, val MSE {di['best_val_loss']:.4g}, Spearman {di.get('spearman', float('nan')):.3f}")
    print(f"wrote {args.out}/summary.json")
    return 0


if __name__ == "__main__":
    sys.exit(main())
