"""Rollouts: a ``lax.scan`` of plant steps, batched with ``vmap``.

    final, ys = rollout(plant, params, state, actions)            # actions [T, nu]
    final, ys = rollout(plant, params, state, policy, T)          # policy(y) -> action
    final, ys = rollout_batch(plant, params_b, states_b, actions_b)  # leading batch axis

``ys`` is the observation dict stacked over time, observed *before* each step
(so ``ys[k]`` is what a controller sees when choosing action ``k``).

How the rollout is differentiated is an object (as diffrax's ``adjoint=``,
:mod:`flexjax.plants.adjoint`): ``adjoint="full"`` stores every intermediate of
every substep; ``"remat"`` (:class:`~flexjax.plants.adjoint.CheckpointAdjoint`)
wraps each control step (observation included) in ``jax.checkpoint`` so the
backward pass stores only the plant's minimal state between control steps and
recomputes the rest; ``"forward"`` is built for forward-mode AD.

Params are checked where they enter a rollout, when they are concrete
(:func:`check_rollout_params`): every float leaf finite, and the plant's own
``check_params`` (the MJX arm: ranges of every field and a physics step stable
for these params). Under ``jit`` / ``grad`` the params are traced and the check
is skipped: call :func:`check_rollout_params` on the concrete params before
tracing, or opt in to a traced check with ``rollout(..., check_traced=True)``
inside a function wrapped by :func:`jax.experimental.checkify.checkify`
(:func:`checkify_params`)::

    from jax.experimental import checkify
    f = checkify.checkify(jax.jit(lambda p: rollout(plant, p, s0, actions, check_traced=True)))
    err, (final, ys) = f(params)
    err.throw()   # raises, naming the non-finite field
"""

from __future__ import annotations

from typing import Any, Callable

import jax
import jax.numpy as jnp
import numpy as np

from flexjax._util import validate
from flexjax.plants.adjoint import Adjoint, as_adjoint
from flexjax.plants.base import bind


def check_rollout_params(plant, params: Any, batched: bool = False) -> None:
    """Refuse non-finite params and (via ``plant.check_params``, where the plant has one) params out
    of range or needing a smaller physics step; ``ValueError`` naming the field. No-op when traced."""
    if not validate.is_concrete(params):
        return
    flat, _ = jax.tree_util.tree_flatten_with_path(params)
    for path, leaf in flat:
        x = np.asarray(leaf)
        if x.dtype.kind in "fc" and not np.all(np.isfinite(x)):
            name = jax.tree_util.keystr(path).lstrip(".")
            raise ValueError(f"params.{name}: must be finite, got {x.tolist()}")
    check = getattr(plant, "check_params", None)
    if check is None:
        return
    if not batched:
        check(params)
        return
    n = len(np.asarray(jax.tree_util.tree_leaves(params)[0]))
    for i in range(n):
        check(jax.tree_util.tree_map(lambda x: np.asarray(x)[i], params), what=f"params[{i}]")


def checkify_params(params: Any) -> None:
    """``checkify.check`` that every float leaf of ``params`` is finite, naming the leaf; for traced
    params inside a :func:`jax.experimental.checkify.checkify`-wrapped function (concrete ones:
    :func:`check_rollout_params`)."""
    from jax.experimental import checkify

    flat, _ = jax.tree_util.tree_flatten_with_path(params)
    for path, leaf in flat:
        if jnp.issubdtype(jnp.result_type(leaf), jnp.inexact):
            name = jax.tree_util.keystr(path).lstrip(".")
            checkify.check(jnp.all(jnp.isfinite(leaf)), f"params.{name}: must be finite")


def rollout(
    plant,
    params: Any,
    state: Any,
    actions_or_policy: jax.Array | Callable[[dict], jax.Array],
    T: int | None = None,
    adjoint: Adjoint | str = "full",
    observe: bool = True,
    check_traced: bool = False,
):
    """Roll a plant forward for ``T`` control steps.

    Args:
      plant: any object with the step API (:mod:`flexjax.plants.base`).
      params: plant params pytree.
      state: initial plant state.
      actions_or_policy: open-loop actions ``[T, nu]``, or a function
        ``policy(y) -> action [nu]`` of the observation dict.
      T: number of control steps (required for a policy; checked for actions).
      adjoint: how it is differentiated: an :class:`~flexjax.plants.adjoint.Adjoint` or its name
        (``"full"``, ``"remat"``: ``jax.checkpoint`` per control step, ``"forward"``).
      observe: record observations (else ``ys`` is ``None`` and only the final
        state is returned; cheaper).
      check_traced: also check traced params with ``checkify`` (:func:`checkify_params`; the
        caller wraps the function in ``checkify.checkify``). Concrete params are always checked.

    Returns:
      ``(final_state, ys)`` with ``ys`` a dict of arrays ``[T, ...]``.
    """
    adjoint = as_adjoint(adjoint)
    check_rollout_params(plant, params)
    if check_traced and not validate.is_concrete(params):
        checkify_params(params)
    params = bind(plant, params)  # what step and observe derive from the params, traced once
    if callable(actions_or_policy):
        if T is None:
            raise ValueError("T: required when a policy is given")
        validate.integer("T", T, 1)
        policy = actions_or_policy

        def body(s, _):
            y = plant.observe(params, s)
            return plant.step(params, s, policy(y)), y

        return adjoint.scan(plant, params, body, state, None, length=T)

    actions = jnp.asarray(actions_or_policy)
    if actions.ndim != 2 or actions.shape[1] != plant.action_size:
        raise ValueError(f"actions: expected shape [T, {plant.action_size}], got {actions.shape}")
    if T is not None and T != actions.shape[0]:
        raise ValueError(f"T: {T} does not match actions.shape[0] = {actions.shape[0]}")

    def body(s, a):
        y = plant.observe(params, s) if observe else None
        return plant.step(params, s, a), y

    return adjoint.scan(plant, params, body, state, actions)


BATCH_METHODS = ("vmap", "map")


def rollout_batch(plant, params, states, actions, adjoint: Adjoint | str = "full", params_batched: bool = True,
                  method: str = "vmap"):
    """:func:`rollout` over a leading batch axis.

    ``params`` carries the batch axis too unless ``params_batched=False``
    (one shared params pytree for every env). ``method="vmap"`` is the GPU
    path; ``"map"`` (``lax.map``, envs one after another) is faster on a CPU for
    small batches, where XLA's batched MJX kinematics is much slower than the
    unbatched step (docs/design.md, "Small batches on a CPU").
    """
    validate.choice("method", method, BATCH_METHODS)
    check_rollout_params(plant, params, batched=params_batched)
    fn = lambda p, s, a: rollout(plant, p, s, a, adjoint=adjoint)  # noqa: E731
    if method == "vmap":
        return jax.vmap(fn, in_axes=(0 if params_batched else None, 0, 0))(params, states, actions)
    if params_batched:
        return jax.lax.map(lambda x: fn(*x), (params, states, actions))
    return jax.lax.map(lambda x: fn(params, *x), (states, actions))


def stack_params(params_list):
    """Stack a list of params pytrees along a new leading (batch) axis."""
    return jax.tree_util.tree_map(lambda *xs: jnp.stack(xs), *params_list)


def rollout_in_chunks(
    plant,
    params: Any,
    state: Any,
    actions: jax.Array,
    chunk_steps: int = 250,
    max_chunks: int = 20,
    on_compiled: Callable[[], None] | None = None,
    on_chunk: Callable[[int, int], None] | None = None,
    compiler_options: dict | None = None,
) -> dict:
    """The observations of :func:`rollout` of open-loop ``actions`` [T, nu], run in chunks.

    For long runs that should report progress: the rollout is cut into
    ``min(max_chunks, ceil(T / chunk_steps))`` chunks of equal length, one
    compiled program, with the state carried from chunk to chunk, so the
    observations are those of one rollout. The last chunk is padded with zero
    actions and its extra observations dropped (so no final state is returned).
    ``on_compiled()`` runs once the program is compiled, ``on_chunk(steps_done, T)``
    after every chunk. ``compiler_options``: of the chunk's jit
    (:func:`flexjax._util.xla_flags.compiler_options` of the plant: XLA's CPU fusion back on where it is safe).

    Returns:
      ``ys``: the observation dict, numpy arrays [T, ...].
    """
    validate.integer("chunk_steps", chunk_steps, 1)
    validate.integer("max_chunks", max_chunks, 1)
    T = int(actions.shape[0])
    validate.integer("actions.shape[0]", T, 1)
    n_chunks = min(max_chunks, -(-T // chunk_steps))
    chunk = -(-T // n_chunks)
    padded = jnp.concatenate([actions, jnp.zeros((n_chunks * chunk - T, *actions.shape[1:]), actions.dtype)])
    compiled = (jax.jit(lambda p, s, a: rollout(plant, p, s, a), compiler_options=compiler_options)
                .lower(params, state, padded[:chunk]).compile())
    if on_compiled is not None:
        on_compiled()
    pieces = []
    for i in range(n_chunks):
        state, ys = compiled(params, state, padded[i * chunk:(i + 1) * chunk])
        pieces.append(jax.tree_util.tree_map(np.asarray, jax.block_until_ready(ys)))
        if on_chunk is not None:
            on_chunk(min((i + 1) * chunk, T), T)
    return jax.tree_util.tree_map(lambda *p: np.concatenate(p)[:T], *pieces)
