"""Data parallelism over maps: a 1-D mesh of local devices, placement helpers, multi-host setup.

Maps never exchange data, so every batched entry point (the planner engine, the policy
rollouts) splits its leading map axis ``B`` over a mesh with one axis, :data:`AXIS`, and
runs its vmapped kernel under ``jax.shard_map``: each device steps its own ``B / D`` maps
with the same code and no collectives. A map's result therefore does not depend on the
device count, exactly as it does not depend on the batch it shares.

* :func:`local_mesh` builds the mesh (``--devices N``; default: all local devices). With
  one device it returns None and callers take their unsharded path, unchanged.
* A batch is padded to a multiple of the device count (:func:`padded_size`); padding
  slots repeat a real map and are marked by the caller (the planner gives them budget 0).
* Several hosts: :func:`initialize` starts ``jax.distributed`` when the launcher says so;
  each process then plans only :func:`host_slice` of the maps on its own local devices
  and writes its own part files (:func:`part_suffix`), which ``python -m ldh_jax.merge``
  joins.
"""

from __future__ import annotations

import functools
import os
from typing import Callable, Mapping, Optional, Sequence

import jax
import numpy as np
from jax.sharding import AxisType, Mesh, NamedSharding, PartitionSpec

AXIS = "maps"  # the one mesh axis: the map (batch) axis of every batched pytree

# Variables that mean "this process is one of several" (see jax.distributed.initialize).
# JAX_COORDINATOR_ADDRESS is read by JAX itself; JAX_NUM_PROCESSES / JAX_PROCESS_ID are ours,
# for launching by hand. Slurm (srun with >1 task) and Open MPI's mpirun (ORTE) are detected by JAX.
_SLURM = ("SLURM_JOB_ID", "SLURM_STEP_NODELIST", "SLURM_NTASKS", "SLURM_PROCID", "SLURM_LOCALID")


def _launcher(env: Mapping[str, str]) -> Optional[dict]:
    """initialize() arguments if ``env`` describes a multi-process launch, else None."""
    if env.get("JAX_COORDINATOR_ADDRESS"):
        kw = {"coordinator_address": env["JAX_COORDINATOR_ADDRESS"]}
        if env.get("JAX_NUM_PROCESSES"):
            kw["num_processes"] = int(env["JAX_NUM_PROCESSES"])
        if env.get("JAX_PROCESS_ID"):
            kw["process_id"] = int(env["JAX_PROCESS_ID"])
        return kw
    if all(v in env for v in _SLURM) and int(env["SLURM_NTASKS"]) > 1:
        return {}
    if "OMPI_MCA_orte_hnp_uri" in env and int(env.get("OMPI_COMM_WORLD_SIZE", "1")) > 1:  # mpirun (ORTE)
        return {}
    return None


def initialize(env: Optional[Mapping[str, str]] = None) -> bool:
    """Start ``jax.distributed`` if this is one process of a multi-process launch.

    Call it before anything touches a JAX backend (entry points do, first thing).
    Returns True if it initialized (or already had). Single-process runs, including a
    one-task Slurm job, are left alone.
    """
    kw = _launcher(os.environ if env is None else env)
    if kw is None:
        return False
    if not jax.distributed.is_initialized():
        jax.distributed.initialize(**kw)
    return True


def host_slice(n: int) -> list[int]:
    """The indices of ``n`` items this process handles: every P-th, from its index.

    Striding (not contiguous blocks) keeps the hosts' shares alike when the items are
    ordered by size or difficulty.
    """
    return list(range(jax.process_index(), n, jax.process_count()))


def part_suffix() -> str:
    """``""`` for one process, ``".<process index>"`` when several write into one folder."""
    return "" if jax.process_count() == 1 else f".{jax.process_index()}"


def local_mesh(devices: Optional[int] = None) -> Optional[Mesh]:
    """A 1-D mesh over the first ``devices`` local devices (None: all of them).

    Returns None when that is a single device: callers then run their unsharded code.
    """
    local = jax.local_devices()
    n = len(local) if devices is None else int(devices)
    if not 1 <= n <= len(local):
        raise ValueError(f"devices must lie in [1, {len(local)}] (local {local[0].platform} devices), got {n}")
    if n == 1:
        return None
    return jax.make_mesh((n,), (AXIS,), axis_types=(AxisType.Auto,), devices=local[:n])


def num_shards(mesh: Optional[Mesh]) -> int:
    return 1 if mesh is None else mesh.size


def padded_size(n: int, mesh: Optional[Mesh]) -> int:
    """``n`` rounded up to a multiple of the device count."""
    d = num_shards(mesh)
    return -(-n // d) * d


def batch_sharding(mesh: Mesh) -> NamedSharding:
    return NamedSharding(mesh, PartitionSpec(AXIS))


def shard_batch(tree, mesh: Optional[Mesh]):
    """Place a batched pytree (leading axis B, a multiple of the device count) over the mesh."""
    if mesh is None:
        return tree
    return jax.device_put(tree, batch_sharding(mesh))


def replicate(tree, mesh: Optional[Mesh]):
    """Copy a pytree (network parameters, configs) to every device of the mesh."""
    if mesh is None:
        return tree
    return jax.device_put(tree, NamedSharding(mesh, PartitionSpec()))


def pad_batch(tree, size: int):
    """Grow the leading axis to ``size`` by repeating row 0 (padding slots; callers mark them)."""
    n = jax.tree.leaves(tree)[0].shape[0]
    if size == n:
        return tree
    index = np.concatenate([np.arange(n), np.zeros(size - n, np.int64)])
    return jax.tree.map(lambda a: a[index], tree)


def over_maps(fn: Callable, mesh: Mesh, replicated: Sequence[int] = ()) -> Callable:
    """``fn`` run per device on its block of maps (``jax.shard_map``, no collectives).

    Positional arguments are batched along their leading axis except those at the
    ``replicated`` positions (configs, heuristics), which every device sees whole. The
    outputs are batched. None arguments pass through.
    """
    def sharded(*args):
        specs = tuple(jax.tree.map(lambda _: PartitionSpec() if i in replicated else PartitionSpec(AXIS), a)
                      for i, a in enumerate(args))
        return jax.shard_map(fn, mesh=mesh, in_specs=specs, out_specs=PartitionSpec(AXIS))(*args)

    return sharded


@functools.partial(jax.jit, static_argnames=("mesh",))
def gather_batch(tree, index: jax.Array, mesh: Mesh):
    """``tree[index]`` along the map axis, laid out over ``mesh`` again (a re-pack).

    XLA may all-gather the operand for this, so a re-pack briefly holds the old batch
    on every device; re-packs are rare (a few per batch), steps never do this.
    """
    out = jax.tree.map(lambda a: a[index], tree)
    return jax.lax.with_sharding_constraint(out, batch_sharding(mesh))


def slot_block(tree, slot: int):
    """The single-device block of a batched pytree that holds ``slot``, and its local index.

    Reading one map through its own shard avoids gathering the batch across devices.
    """
    leaves, treedef = jax.tree.flatten(tree)
    blocks, local = [], None
    for a in leaves:
        shard = next(s for s in a.addressable_shards if (s.index[0].start or 0) <= slot < (s.index[0].stop or a.shape[0]))
        blocks.append(shard.data)
        local = slot - (shard.index[0].start or 0)
    return jax.tree.unflatten(treedef, blocks), np.int32(local)


def varying(tree):
    """``tree``'s arrays typed as varying over the map axis when traced inside ``shard_map``.

    Under ``shard_map`` (:func:`over_maps`) a loop (``while_loop``, ``fori_loop``, ``scan``) needs
    its carry's input and output of one type; fresh constants (zeros, counters) and values made
    from replicated arguments alone (a head's parameters) do not vary over the mesh axis, while
    what the body makes from the maps' data does. Arrays that already vary, and every array
    outside ``shard_map``, come back as they are, so the values never change.
    """
    try:
        jax.lax.axis_size(AXIS)
    except NameError:
        return tree

    def cast(z):
        manual = getattr(jax.typeof(z), "manual_axis_type", None)
        if manual is not None and AXIS in manual.varying:
            return z
        return jax.lax.pcast(z, (AXIS,), to="varying")

    return jax.tree.map(cast, tree)
