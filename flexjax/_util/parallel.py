"""Data parallelism over the local devices of one host.

Simulation batches are sharded along their leading (env) axis with
``jax.sharding``: ``jit`` then runs each device's slice of a ``vmap``-ed
rollout where its data lives, with no code change in the plant. Training
parallelism lives in the trainers (Brax PPO's ``pmap``, TRPO's
``num_devices``). Multi-host runs call :func:`initialize_distributed` first.
"""

from __future__ import annotations

import jax
import numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec


def env_mesh(devices=None) -> Mesh:
    """1-D mesh named ``"env"`` over ``devices`` (default: all local devices)."""
    devices = jax.local_devices() if devices is None else devices
    return Mesh(np.asarray(devices), ("env",))


def shard_batch(tree, mesh: Mesh | None = None):
    """Place every leaf of a batched pytree with its leading axis split over the mesh.

    The batch size must be a multiple of the device count (``ValueError`` otherwise).
    """
    mesh = mesh or env_mesh()
    n = mesh.devices.size
    for leaf in jax.tree_util.tree_leaves(tree):
        if np.ndim(leaf) == 0 or np.shape(leaf)[0] % n:
            raise ValueError(
                f"batch: leading axis {np.shape(leaf)[:1]} must be a multiple of the {n} devices to shard over"
            )
    sharding = NamedSharding(mesh, PartitionSpec("env"))
    return jax.device_put(tree, sharding)


def initialize_distributed(coordinator: str | None, num_processes: int | None, process_id: int | None) -> None:
    """``jax.distributed.initialize`` for a multi-host job (all three or none)."""
    given = [x is not None for x in (coordinator, num_processes, process_id)]
    if not any(given):
        return
    if not all(given):
        raise ValueError("coordinator/num_processes/process_id: give all three for a multi-host run, or none")
    jax.distributed.initialize(coordinator_address=coordinator, num_processes=num_processes, process_id=process_id)
