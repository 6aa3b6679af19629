"""Controller protocol shared by every controller in :mod:`flexjax.control`.

A controller is an optax-shaped pair of pure functions::

    cstate    = controller.init(cparams)
    u, cstate = controller.apply(cparams, cstate, y, ref)

``cparams`` is a pytree of arrays (gains, adaptation rates: everything a user
may vmap over or differentiate); static structure (which keys of ``y`` to read,
the control period, anti-windup mode) is baked into the controller by its
factory. ``y`` is whatever the plant's ``observe`` returns (a dict of arrays)
and ``ref`` is the reference (an array, a dict or ``None``, as the controller
documents).
"""

from __future__ import annotations

from typing import Any, Callable, NamedTuple

import jax
import jax.numpy as jnp


class Controller(NamedTuple):
    """A controller as a pair of pure functions.

    Attributes:
      init: ``init(cparams) -> cstate``.
      apply: ``apply(cparams, cstate, y, ref) -> (u, cstate)``; ``u`` is the
        plant action [action_size].
    """

    init: Callable[[Any], Any]
    apply: Callable[[Any, Any, Any, Any], tuple[jax.Array, Any]]


def compose(*controllers: Controller) -> Controller:
    """Sum the outputs of several controllers (e.g. PI servo + strain feedback).

    The composite takes ``cparams`` and keeps ``cstate`` as tuples with one
    entry per controller, in the order given. Every controller sees the same
    ``y`` and ``ref``; their actions must have the same shape.
    """
    if len(controllers) == 0:
        raise ValueError("controllers: need at least one controller, got 0")
    for i, c in enumerate(controllers):
        if not (callable(getattr(c, "init", None)) and callable(getattr(c, "apply", None))):
            raise ValueError(f"controllers[{i}]: expected a Controller(init, apply), got {c!r}")

    def init(cparams):
        if len(cparams) != len(controllers):
            raise ValueError(
                f"cparams: expected a tuple of {len(controllers)} entries, got {len(cparams)}"
            )
        return tuple(c.init(p) for c, p in zip(controllers, cparams))

    def apply(cparams, cstate, y, ref):
        u_total = None
        new_states = []
        for c, p, s in zip(controllers, cparams, cstate):
            u, s_new = c.apply(p, s, y, ref)
            u_total = u if u_total is None else u_total + u
            new_states.append(s_new)
        return u_total, tuple(new_states)

    return Controller(init, apply)


def closed_loop_step(plant: Any, controller: Controller) -> Callable:
    """One closed-loop control period as a ``lax.scan``-ready function.

    Args:
      plant: any object with ``step(params, state, action)`` and
        ``observe(params, state)``.
      controller: a :class:`Controller`.

    Returns:
      ``f(params, cparams, (pstate, cstate), ref) -> ((pstate, cstate), (y, u))``
      which observes the plant, applies the controller and steps the plant by
      one control period. ``y`` is the observation *before* the step (the one
      the action was computed from).
    """

    def f(params, cparams, carry, ref):
        pstate, cstate = carry
        y = plant.observe(params, pstate)
        u, cstate = controller.apply(cparams, cstate, y, ref)
        pstate = plant.step(params, pstate, u)
        return (pstate, cstate), (y, u)

    return f


def select(y: Any, key: str | None, index: tuple[int, ...] | None = None) -> jax.Array:
    """Read a vector from an observation: ``y[key]`` (or ``y`` itself if key is None),
    optionally restricted to the entries ``index``."""
    v = y if key is None else y[key]
    v = jnp.atleast_1d(jnp.asarray(v))
    if index is not None:
        v = v[jnp.asarray(index, dtype=int)]
    return v
