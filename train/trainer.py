"""Shared supervised training loop for the steer and distance heads.

``train(data, model_cfg, train_cfg, workdir)`` fits a :class:`ldh_jax.learned.models.DeepSets`
head with MSE, Adam (lr 1e-3) scaled by optax's reduce-on-plateau on the validation loss,
one ``lax.scan`` per epoch. Every epoch it saves an Orbax checkpoint (latest and best by
validation loss are kept) and appends a line to ``workdir/metrics.jsonl``.

Resuming is exact: the split, each epoch's shuffle and the initial parameters are pure
functions of the seed (``fold_in(key, epoch)``), and the checkpoint holds parameters,
Adam and plateau state, so a run interrupted after epoch k and restarted gives the same
parameters as an uninterrupted run.
"""

from __future__ import annotations

import dataclasses
import functools
import json
import os
import time
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import optax
import orbax.checkpoint as ocp
from tqdm import tqdm

from ldh_jax.core.errors import InputError
from ldh_jax.core.fileio import atomic_save_figure, atomic_write_text, deferred_interrupt
from ldh_jax.learned.checkpoints import CHECKPOINT_SUBDIR, META, PARAMS, TRAIN, best_step, head_meta, make_manager, read_meta
from ldh_jax.learned.models import ModelConfig, apply_params, init_params
from ldh_jax.learned.observation import Observation, ObservationConfig


@dataclasses.dataclass(frozen=True)
class TrainConfig:
    batch_size: int = 1024  # points per Adam step
    epochs: int = 30
    learning_rate: float = 1e-3
    val_fraction: float = 0.1  # held out, by map where the shards say which map a point is from
    plateau_factor: float = 0.5  # lr scale *= factor after `patience` epochs without improvement
    plateau_patience: int = 3  # epochs
    plateau_rtol: float = 1e-3
    min_lr_scale: float = 1e-3
    max_points: int = 0  # use at most this many points (0: all), a random subset
    eval_batch_size: int = 16384
    seed: int = 0


CONFIGS = {
    "small": TrainConfig(),  # minutes on 2 CPU cores for ~1M points
    "paper": TrainConfig(batch_size=32000, epochs=300, plateau_patience=10, plateau_factor=0.1),
}


@dataclasses.dataclass(frozen=True)
class Dataset:
    obs: Observation  # leading [P]
    target: np.ndarray  # [P, 2] (steer) or [P] (distance)
    obs_cfg: ObservationConfig
    weight: np.ndarray | None = None  # [P] loss weights (None: all 1)
    group: np.ndarray | None = None  # [P] map ids for the validation split (None: split by point)

    @property
    def size(self) -> int:
        return int(self.target.shape[0])


class TrainResult(NamedTuple):
    params: Any  # best parameters (pure dict)
    best_epoch: int
    best_val_loss: float
    history: list  # one dict per epoch
    train_seconds: float  # wall time of the epochs run in this call
    n_train: int
    n_val: int


def robot_ranges(obs: Observation):
    """The (low, high) of radius, v_max and a_max over the robots a dataset observes
    (``ModelConfig.robot_ranges``), or None for data without robot parameters (the paper's robot)."""
    if obs.robot is None or len(obs.robot) == 0:
        return None
    r = np.asarray(obs.robot, np.float64)
    return tuple((float(lo), float(hi)) for lo, hi in zip(r.min(axis=0), r.max(axis=0)))


def load_dataset(directory: str) -> Dataset:
    from train.shards import load_extras, load_shards

    obs, target, cfg = load_shards(directory)
    extras = load_extras(directory, ("weight",))
    return Dataset(obs, target, cfg, extras["weight"], extras["group"])


def split(n: int, cfg: TrainConfig, group: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Deterministic train/val indices for n points.

    With ``group`` [n] (map ids) whole maps go to one side: neighbouring samples of one
    trajectory are nearly the same point, and a split by point would let validation see
    them. ``val_fraction`` is then the share of maps.
    """
    rng = np.random.default_rng([cfg.seed, 17])
    if group is None or len(np.unique(group)) < 2:
        perm = rng.permutation(n)
        if cfg.max_points:
            perm = perm[: cfg.max_points]
        n_val = max(1, int(round(cfg.val_fraction * len(perm))))
        if len(perm) - n_val < 1:
            raise InputError(None, "data", f"need at least 2 points to train, got {len(perm)}")
        return np.sort(perm[n_val:]), np.sort(perm[:n_val])
    maps = np.unique(group)
    held = rng.permutation(maps)[: max(1, int(round(cfg.val_fraction * len(maps))))]
    is_val = np.isin(group, held)
    tr, va = np.nonzero(~is_val)[0], np.nonzero(is_val)[0]
    if cfg.max_points and len(tr) > cfg.max_points:
        tr = np.sort(rng.choice(tr, cfg.max_points, replace=False))
    return tr, va


def _take(ds: Dataset, idx: np.ndarray) -> tuple[Observation, jnp.ndarray, jnp.ndarray]:
    obs = jax.tree.map(lambda a: jnp.asarray(np.asarray(a)[idx]), ds.obs)
    w = np.ones(len(idx), np.float32) if ds.weight is None else ds.weight[idx].astype(np.float32)
    return obs, jnp.asarray(ds.target[idx], jnp.float32), jnp.asarray(w)


def _loss(model_cfg: ModelConfig, params, obs, target, weight=None):
    err = (apply_params(model_cfg, params, obs) - target) ** 2
    if err.ndim > 1:
        err = jnp.mean(err, axis=-1)
    if weight is None:
        return jnp.mean(err)
    return jnp.sum(err * weight) / jnp.maximum(jnp.sum(weight), 1.0)


def _make_fns(model_cfg: ModelConfig, train_cfg: TrainConfig):
    """The jitted steps of one (model, optimizer) setup, made once per process: a later
    ``train`` call with the same setup (another seed, data of the same shapes, a resume)
    reuses their compiled kernels instead of tracing and compiling new closures."""
    return _fns(model_cfg, train_cfg.learning_rate, train_cfg.plateau_factor, train_cfg.plateau_patience,
                train_cfg.plateau_rtol, train_cfg.min_lr_scale)


@functools.lru_cache(maxsize=16)
def _fns(model_cfg: ModelConfig, learning_rate: float, plateau_factor: float, plateau_patience: int,
         plateau_rtol: float, min_lr_scale: float):
    adam = optax.adam(learning_rate)
    plateau = optax.contrib.reduce_on_plateau(factor=plateau_factor, patience=plateau_patience, rtol=plateau_rtol,
                                              min_scale=min_lr_scale)

    @jax.jit
    def epoch(state, obs, target, weight, batches):
        """One pass: batches [S, batch] of indices into obs/target/weight."""
        scale = state["plateau"].scale

        def step(carry, idx):
            params, opt = carry
            b_obs = jax.tree.map(lambda a: a[idx], obs)
            loss, grads = jax.value_and_grad(_loss, argnums=1)(model_cfg, params, b_obs, target[idx], weight[idx])
            updates, opt = adam.update(grads, opt, params)
            updates = jax.tree.map(lambda u: u * scale, updates)
            return (optax.apply_updates(params, updates), opt), loss

        (params, opt), losses = jax.lax.scan(step, (state["params"], state["opt"]), batches)
        return {**state, "params": params, "opt": opt}, jnp.mean(losses)

    @jax.jit
    def evaluate(params, obs, target, point_weight, chunks, weight):
        """Weighted mean loss over chunks [C, chunk] of indices, weight [C, chunk] masks padding."""

        def one(_, xs):
            idx, w = xs
            w = w * point_weight[idx]
            b_obs = jax.tree.map(lambda a: a[idx], obs)
            err = _loss(model_cfg, params, b_obs, target[idx], w) * jnp.sum(w)
            return None, jnp.stack([err, jnp.sum(w)])

        _, sums = jax.lax.scan(one, None, (chunks, weight))
        return jnp.sum(sums[:, 0]) / jnp.maximum(jnp.sum(sums[:, 1]), 1e-12)

    @jax.jit
    def plateau_step(state, val_loss):
        _, p = plateau.update(updates={}, state=state["plateau"], value=val_loss)
        return {**state, "plateau": p}

    def init(seed, start=None):
        params = init_params(model_cfg, seed) if start is None else jax.tree.map(jnp.asarray, start)
        return {"params": params, "opt": adam.init(params), "plateau": plateau.init(params),
                "epoch": jnp.asarray(0, jnp.int32)}

    return init, epoch, evaluate, plateau_step


def _chunks(n: int, size: int) -> tuple[jnp.ndarray, jnp.ndarray]:
    size = min(size, n)
    c = -(-n // size)
    idx = np.arange(c * size)
    w = (idx < n).astype(np.float32)
    return jnp.asarray(np.minimum(idx, n - 1).reshape(c, size)), jnp.asarray(w.reshape(c, size))


def train(data: Dataset, model_cfg: ModelConfig, train_cfg: TrainConfig, workdir: str, *,
          info: dict | None = None, stop_after: int | None = None, progress: bool = True,
          start_params=None) -> TrainResult:
    """Train (or resume) in ``workdir``; return the best parameters.

    ``stop_after`` ends the call after that many epochs in total, as an interrupt would;
    calling again with the same arguments resumes from the latest checkpoint.
    ``start_params`` (a head's parameters, same model config) replace the seeded
    initialization: fine-tuning. Adam and the plateau schedule start fresh.
    """
    try:
        model_cfg.check_observation_config(data.obs_cfg)
    except ValueError as err:
        raise InputError(None, "obs_config", str(err)) from None
    os.makedirs(workdir, exist_ok=True)
    tr_idx, va_idx = split(data.size, train_cfg, data.group)
    tr_obs, tr_tgt, tr_w = _take(data, tr_idx)
    va_obs, va_tgt, va_w_pt = _take(data, va_idx)
    n_tr = len(tr_idx)
    bs = min(train_cfg.batch_size, n_tr)
    steps = n_tr // bs
    init, epoch_fn, evaluate, plateau_step = _make_fns(model_cfg, train_cfg)
    va_chunks, va_w = _chunks(len(va_idx), train_cfg.eval_batch_size)

    # JSON round trip, so the comparison on resume sees lists where the configs hold tuples.
    meta = json.loads(json.dumps(head_meta(model_cfg, data.obs_cfg, {
        **(info or {}), "train_config": dataclasses.asdict(train_cfg), "n_train": n_tr, "n_val": len(va_idx),
    })))
    ckpt_dir = os.path.join(os.path.abspath(workdir), CHECKPOINT_SUBDIR)
    mngr = make_manager(ckpt_dir, train=True)
    state = init(train_cfg.seed, start_params)
    history: list[dict] = []
    metrics_path = os.path.join(workdir, "metrics.jsonl")
    latest = mngr.latest_step()
    if latest is not None:
        state = _restore(mngr, latest, state, meta, ckpt_dir)
        history = [h for h in _read_jsonl(metrics_path) if h["epoch"] <= latest]
    _write_jsonl(metrics_path, history)

    start = int(state["epoch"])
    end = train_cfg.epochs if stop_after is None else min(train_cfg.epochs, stop_after)
    base_key = jax.random.key(train_cfg.seed)
    t0 = time.perf_counter()
    bar = tqdm(range(start, end), initial=start, total=train_cfg.epochs, desc=f"train {model_cfg.kind}",
               disable=not progress, unit="epoch")
    for e in bar:
        perm = jax.random.permutation(jax.random.fold_in(base_key, e), n_tr)
        batches = perm[: steps * bs].reshape(steps, bs)
        te = time.perf_counter()
        state, train_loss = epoch_fn(state, tr_obs, tr_tgt, tr_w, batches)
        val_loss = evaluate(state["params"], va_obs, va_tgt, va_w_pt, va_chunks, va_w)
        state = plateau_step(state, val_loss)
        state = {**state, "epoch": jnp.asarray(e + 1, jnp.int32)}
        row = {"epoch": e + 1, "train_loss": float(train_loss), "val_loss": float(val_loss),
               "lr": train_cfg.learning_rate * float(state["plateau"].scale), "seconds": time.perf_counter() - te}
        # Checkpoint before the metrics line: a line never names an epoch that was not saved.
        # Ctrl-C waits for both, so an interrupt never leaves half a checkpoint behind.
        with deferred_interrupt():
            mngr.save(e + 1, args=ocp.args.Composite(**{
                PARAMS: ocp.args.StandardSave(state["params"]),
                TRAIN: ocp.args.StandardSave({k: state[k] for k in ("opt", "plateau", "epoch")}),
                META: ocp.args.JsonSave(meta),
            }), metrics={"val_loss": row["val_loss"]})
            mngr.wait_until_finished()
            history.append(row)
            _write_jsonl(metrics_path, history)
        bar.set_postfix(train=f"{row['train_loss']:.4g}", val=f"{row['val_loss']:.4g}")
    bar.close()
    seconds = time.perf_counter() - t0
    plot_losses(history, os.path.join(workdir, "loss.png"), title=f"{model_cfg.kind} head")
    best = best_step(mngr)
    if best is None:
        mngr.close()
        raise InputError(workdir, None, "no epochs were trained (epochs = 0?)")
    params = state["params"] if best == int(state["epoch"]) else _restore_params(mngr, best, state["params"])
    mngr.close()
    best_val = next((h["val_loss"] for h in history if h["epoch"] == best), float("nan"))
    return TrainResult(params, best, best_val, history, seconds, n_tr, len(va_idx))


def _restore(mngr, step: int, template: dict, meta: dict, source: str) -> dict:
    saved = read_meta(mngr, step, source)
    # A checkpoint from before the multi-mode option was removed says "modes": 1 and "score_weight".
    saved = {**saved, "model_config": {k: v for k, v in saved["model_config"].items() if k != "modes"}}
    for key in ("model_config", "obs_config"):
        if saved[key] != meta[key]:
            raise InputError(source, key, f"the checkpoint was made with {saved[key]}, this run uses {meta[key]};"
                                          " use a fresh --out folder")
    # Only the epoch count may change on resume (to train on for longer).
    strip = lambda c: {k: v for k, v in (c or {}).items() if k not in ("epochs", "score_weight")}  # noqa: E731
    if strip(saved["info"].get("train_config")) != strip(meta["info"]["train_config"]):
        raise InputError(source, "train_config", f"the checkpoint was made with {saved['info'].get('train_config')};"
                                                 " use a fresh --out folder for another training config")
    abstract = jax.eval_shape(lambda: template)
    train_part = {k: abstract[k] for k in ("opt", "plateau", "epoch")}
    try:
        out = mngr.restore(step, args=ocp.args.Composite(**{
            PARAMS: ocp.args.StandardRestore(abstract["params"]),
            TRAIN: ocp.args.StandardRestore(train_part),
        }))
    except Exception as err:
        raise InputError(source, None, f"corrupt checkpoint at step {step} ({type(err).__name__})") from None
    return {"params": out[PARAMS], **out[TRAIN]}


def _restore_params(mngr, step: int, template):
    abstract = jax.eval_shape(lambda: template)
    return mngr.restore(step, args=ocp.args.Composite(**{PARAMS: ocp.args.StandardRestore(abstract)}))[PARAMS]


def _read_jsonl(path: str) -> list[dict]:
    if not os.path.exists(path):
        return []
    rows = []
    with open(path) as fh:
        for line in fh:
            try:
                rows.append(json.loads(line))
            except json.JSONDecodeError:
                break  # a line cut by an interrupt ends the log
    return rows


def _write_jsonl(path: str, rows: list[dict]) -> None:
    # Rewritten whole (a few hundred lines at most), so an interrupt never leaves a cut line.
    atomic_write_text(path, "".join(json.dumps(r) + "\n" for r in rows))


def plot_losses(history: list[dict], path: str, title: str = "") -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(5, 3.5))
    if history:
        ep = [h["epoch"] for h in history]
        ax.plot(ep, [h["train_loss"] for h in history], label="train")
        ax.plot(ep, [h["val_loss"] for h in history], label="validation")
        ax.set_yscale("log")
        ax.legend()
    ax.set_xlabel("epoch")
    ax.set_ylabel("MSE")
    ax.set_title(title)
    fig.tight_layout()
    atomic_save_figure(fig, path, dpi=100)
    plt.close(fig)
