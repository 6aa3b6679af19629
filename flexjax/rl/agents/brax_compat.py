"""Compatibility shims that let brax 0.14.2 training run on current JAX.

brax 0.14.2's ``ppo.train`` (and ``apg``, ``pmap.bcast_local_devices``) call
``jax.device_put_replicated``, which JAX removed from its public namespace
(``AttributeError: module 'jax' has no attribute 'device_put_replicated'``).
:func:`install` adds an equivalent built from public APIs only:

    device_put_replicated(x, devices)
        == device_put(stack([x] * len(devices)), NamedSharding(Mesh(devices), P(axis)))

i.e. every leaf gets a new leading axis of size ``len(devices)`` whose slice
``i`` lives on ``devices[i]``: the layout ``jax.pmap`` expects for its mapped
inputs (and what the removed function returned). ``install()`` is idempotent
and never replaces a ``jax.device_put_replicated`` that already exists; it is
the one call a user makes before calling brax's ``ppo.train`` directly.
flexjax's own :func:`flexjax.rl.agents.ppo.train_ppo` uses :func:`patched`,
which removes the shims again when training ends, so that nothing outside the
call sees a changed ``jax`` or brax.

Both shims also keep brax's jitted programs from compiling again on every call.
A jit's cache key includes each argument's sharding (mesh axis names
included), whether it is committed to a device, and its weak type; on current
JAX ``jax.pmap`` returns arrays sharded over a mesh whose axis is the pmap's
``axis_name``. So:

* the replicated arrays use brax's axis name ``'i'`` and are strong-typed; else
  the first training epoch's inputs differ from the later ones (the previous
  epoch's outputs) and PPO's whole training epoch compiles twice;
* brax's ``_unpmap`` (device 0's slice of the pmapped training state, handed to
  the evaluator) returns committed arrays that keep that mesh in their type,
  while the evaluator's own env state starts uncommitted and mesh-free, so
  ``generate_eval_unroll`` compiled anew at every evaluation. :func:`unpmap`
  returns the slice as uncommitted, mesh-free arrays instead.

Measured (2-core CPU, jax 0.10.2, toy env, 4 evaluations): the training epoch
compiled 2 times and the eval unroll 4 times; once each with the shims.
"""

from __future__ import annotations

import contextlib
from typing import Any, Iterator, Sequence

import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec

# brax's pmap axis name (_PMAP_AXIS_NAME in brax/training/agents/*/train.py): the replicated
# arrays then carry the same sharding as the pmapped functions' outputs (see the module doc).
_AXIS = "i"


def device_put_replicated(x: Any, devices: Sequence[Any]) -> Any:
    """Replicate pytree ``x`` onto ``devices`` along a new leading axis."""
    if not isinstance(devices, Sequence) or len(devices) == 0:
        raise ValueError(f"devices: must be a non-empty sequence of devices, got {devices!r}")
    mesh = Mesh(np.array(list(devices)), (_AXIS,))
    sharding = NamedSharding(mesh, PartitionSpec(_AXIS))
    n = len(devices)

    def put(leaf):
        leaf = jnp.asarray(leaf)
        leaf = leaf.astype(leaf.dtype)  # strong-typed, like the later epochs' (brax's _strip_weak_type)
        stacked = jnp.broadcast_to(leaf[None], (n,) + leaf.shape)
        return jax.device_put(stacked, sharding)

    return jax.tree.map(put, x)


def unpmap(tree: Any) -> Any:
    """Device 0's slice of a pmapped pytree as plain arrays (brax's ``_unpmap``, minus the mesh)."""

    def first(leaf):
        # Through the host: the result is an uncommitted array on the default device with no mesh in
        # its type, like the evaluator's own env state (jax.jit(reset) of host keys). A device_put
        # to the device commits it, and committed vs uncommitted arguments compile apart too.
        # The params are small (the 2x200 nets) and brax blocks on them anyway.
        return jnp.asarray(np.asarray(leaf.addressable_shards[0].data)[0])

    return jax.tree.map(first, tree)


def install() -> bool:
    """Install the shims; True if ``jax.device_put_replicated`` was added now.

    Replaces brax PPO's ``_unpmap`` with :func:`unpmap` (every call; idempotent).
    """
    from brax.training.agents.ppo import train as ppo_train

    ppo_train._unpmap = unpmap
    if hasattr(jax, "device_put_replicated"):
        return False
    jax.device_put_replicated = device_put_replicated
    return True


@contextlib.contextmanager
def patched() -> Iterator[None]:
    """:func:`install` for the duration of a ``with`` block, then everything as it was."""
    from brax.training.agents.ppo import train as ppo_train

    original_unpmap = ppo_train._unpmap
    added = install()
    try:
        yield
    finally:
        ppo_train._unpmap = original_unpmap
        if added:
            del jax.device_put_replicated
