"""Train the steer head on expert shards, then evaluate it in closed loop.

``python -m train.steer --data DIR --out W [--config small|paper] [--seed S]``

Resumable: rerunning with the same --out folder continues from the latest checkpoint. The
closed-loop evaluation (policy alone, held-out generated maps, 4 and 8 robots at density
0.1 and 0.2) is written to ``W/eval.json`` and printed as a table.
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import sys
import time

from ldh_jax.core.errors import InputError, cli_main
from ldh_jax.core.fileio import atomic_write_json
from ldh_jax.learned.checkpoints import load_head
from ldh_jax.learned.models import config_for
from train.trainer import robot_ranges
from ldh_jax.learned.policy import RolloutConfig
from train.rollout import EVAL_SEED, closed_loop_eval, format_eval
from train.trainer import CONFIGS, load_dataset, train


def _abspaths(data_dir) -> str | list[str]:
    if isinstance(data_dir, (str, os.PathLike)):
        return os.path.abspath(data_dir)
    return [os.path.abspath(d) for d in data_dir] if len(data_dir) > 1 else os.path.abspath(data_dir[0])


def train_steer(data_dir, workdir: str, config: str = "small", seed: int = 0, *, eval_maps: int = 20,
                stop_after: int | None = None, progress: bool = True, model: dict | None = None,
                init: str | None = None, **overrides) -> dict:
    """Train and evaluate; returns the summary also written to ``workdir/summary.json``.

    ``model`` overrides :class:`ldh_jax.learned.models.ModelConfig` fields (``latent``, ``psi_hidden``, ...).
    ``init`` (a steer head's folder: an export or a training folder) fine-tunes that head: its
    parameters and model configuration replace the seeded initialization and ``model``.
    """
    train_cfg = dataclasses.replace(CONFIGS[config], seed=seed, **overrides)
    data = load_dataset(data_dir)
    info = {"data": _abspaths(data_dir), "points": data.size, "config": config}
    start = None
    if init is not None:
        if model:
            raise InputError(None, "--init", "fine-tuning keeps the head's own sizes; drop --latent/--hidden")
        head = load_head(init, "steer", data.obs_cfg)
        model_cfg, start = head.model_cfg, head.params
        info["init"] = os.path.abspath(init)
    else:
        model = dict(model or {})
        ranges = robot_ranges(data.obs)  # the robots the head learns on, recorded for the planner's warning
        if ranges is not None:
            model.setdefault("robot_ranges", ranges)
        elif model.get("robot_features"):
            raise InputError(None, "--robot-features", "the data holds no robot parameters (shards written before "
                                                       "they were observed); make it again with train.data")
        model_cfg = config_for("steer", data.obs_cfg, **model)
    res = train(data, model_cfg, train_cfg, workdir, stop_after=stop_after, progress=progress, info=info,
                start_params=start)
    summary = {
        "kind": "steer", "config": config, "init": info.get("init"), "model": dataclasses.asdict(model_cfg), "seed": seed, "data": _abspaths(data_dir), "points": data.size, "n_train": res.n_train,
        "n_val": res.n_val, "split": "map" if data.group is not None else "point", "best_epoch": res.best_epoch,
        "best_val_loss": res.best_val_loss,
        "final_train_loss": res.history[-1]["train_loss"] if res.history else None,
        "epochs_done": len(res.history), "train_seconds_this_call": res.train_seconds,
        "train_seconds_total": sum(h["seconds"] for h in res.history),
    }
    if eval_maps and len(res.history) >= train_cfg.epochs:
        head = load_head(workdir, "steer")
        t0 = time.perf_counter()
        rcfg = RolloutConfig(obs=head.obs_cfg)
        table = closed_loop_eval(head.fn, eval_maps, EVAL_SEED, cfg=rcfg)
        summary["closed_loop"] = table
        summary["rollout"] = {"dt": rcfg.dt, "max_steps": rcfg.max_steps}
        summary["closed_loop_seconds"] = time.perf_counter() - t0
        summary["eval_seed"] = EVAL_SEED
    atomic_write_json(os.path.join(workdir, "summary.json"), summary)
    return summary


@cli_main()
def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m train.steer", description="Train the steer head (Deep Sets).")
    ap.add_argument("--data", required=True, nargs="+",
                    help="directories of expert shards (train.data, train.dagger), trained on together")
    ap.add_argument("--out", required=True, metavar="DIR", help="training folder (checkpoints, metrics; a rerun resumes)")
    ap.add_argument("--config", default="small", choices=sorted(CONFIGS), help="model and training preset")
    ap.add_argument("--seed", type=int, default=0, help="initialization and shuffling seed")
    ap.add_argument("--epochs", type=int, default=None, help="override the config's epoch count")
    ap.add_argument("--lr", type=float, default=None, help="override the config's learning rate")
    ap.add_argument("--init", metavar="W", default=None,
                    help="fine-tune this steer head (an export such as ldh_jax/pretrained/steer, or a training folder)")
    ap.add_argument("--eval-maps", type=int, default=20, help="held-out maps per (robots, density); 0 skips")
    ap.add_argument("--latent", type=int, default=None, help="width of the set encodings (default 16)")
    ap.add_argument("--hidden", type=int, default=None, help="width of every hidden layer (default 64)")
    ap.add_argument("--robot-features", action="store_true",
                    help="the head reads each robot's radius, v_max and a_max (own and neighbours'), and bounds its "
                         "output by the robot's own a_max (the data must hold them: shards of today's train.data)")
    ap.add_argument("--no-progress", action="store_true", help="no progress bars")
    args = ap.parse_args(argv)
    over = {} if args.epochs is None else {"epochs": args.epochs}
    if args.lr is not None:
        if not args.lr > 0:
            raise InputError(None, "--lr", f"must be > 0, got {args.lr}")
        over["learning_rate"] = args.lr
    model = {}
    if args.latent is not None:
        model["latent"] = args.latent
    if args.hidden is not None:
        model.update(phi_hidden=(args.hidden,), rho_hidden=(args.hidden,), psi_hidden=(args.hidden,))
    if args.robot_features:
        model["robot_features"] = True
    s = train_steer(args.data, args.out, args.config, args.seed, eval_maps=args.eval_maps, model=model,
                    init=args.init, progress=not args.no_progress, **over)
    print(f"steer: {s['points']} points, best val loss {s['best_val_loss']:.4g} at epoch {s['best_epoch']},"
          f" {s['train_seconds_total']:.0f} s of training")
    if "closed_loop" in s:
        print(format_eval(s["closed_loop"]))
    return 0


if __name__ == "__main__":
    sys.exit(main())
