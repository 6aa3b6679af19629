"""How a rollout is differentiated: an object passed to the rollout, as diffrax's ``adjoint=``.

Every rollout in flexjax (:func:`flexjax.plants.rollout.rollout`, the closed loop of
:mod:`flexjax.control.closed_loop`, tuning, identification, the benchmarks) runs its
``lax.scan`` through :meth:`Adjoint.scan`, so the choice is made in one place:

* :class:`FullAdjoint` (``"full"``): reverse mode through the plain scan; the backward pass
  stores every intermediate of every substep.
* :class:`CheckpointAdjoint` (``"remat"``): the same gradient, each control step wrapped in
  ``jax.checkpoint``; only the state between control steps is stored (the plant's
  ``minimal_state`` where it has one: about 50 numbers per step for the 4-segment arm) and the
  rest is recomputed in the backward pass.
* :class:`TruncatedAdjoint` (``"truncated"``, ``window``): the horizon is cut into windows and
  the state carried into each later window is ``stop_gradient``-ed. Cheaper and less noisy for
  unstable loops, but **biased**: it ignores how the parameters shaped the state at each window
  start; ``window = T`` equals ``"full"``.
* :class:`ForwardAdjoint` (``"forward"``): forward-mode AD (:mod:`flexjax.fit.autodiff`): one
  tangent per parameter rides along the plain scan, nothing is stored or recomputed. Exact,
  and the cheaper choice for a few parameters over long horizons on a GPU.

``adjoint.ad_mode`` says which differentiation (``"reverse"`` or ``"forward"``) the scan is
built for; :func:`flexjax.fit.autodiff.value_and_grad` takes an adjoint for its mode.
"""

from __future__ import annotations

import dataclasses
from typing import Any, Callable, ClassVar

import jax

from flexjax._util import validate

ADJOINTS = ("full", "remat", "truncated", "forward")


def checkpoint_body(plant, params, body: Callable, state_index: int | None = None) -> Callable:
    """``jax.checkpoint`` of a scan ``body(carry, x)`` whose carry is (or holds) a plant state.

    A checkpoint saves its inputs for the backward pass. When the plant has
    ``minimal_state(state)`` and ``restore_state(params, minimal)`` (what its
    ``step`` and ``observe`` actually read, and the state rebuilt from it), only
    the minimal part is saved and the body runs on the restored state; outputs
    and gradients are unchanged. ``state_index``: the plant state's position
    when the carry is a tuple (e.g. ``(plant_state, controller_state)``).
    """
    if not (hasattr(plant, "minimal_state") and hasattr(plant, "restore_state")):
        return jax.checkpoint(body)

    def split(carry):
        return carry if state_index is None else carry[state_index]

    def join(carry, state):
        if state_index is None:
            return state
        return carry[:state_index] + (state,) + carry[state_index + 1:]

    @jax.checkpoint
    def from_minimal(carry_minimal, x):
        return body(join(carry_minimal, plant.restore_state(params, split(carry_minimal))), x)

    return lambda carry, x: from_minimal(join(carry, plant.minimal_state(split(carry))), x)


@dataclasses.dataclass(frozen=True)
class Adjoint:
    """Base class: a plain ``lax.scan`` differentiated in reverse mode (:class:`FullAdjoint`)."""

    name: ClassVar[str] = "full"
    ad_mode: ClassVar[str] = "reverse"

    def scan(self, plant, params, body: Callable, carry: Any, xs: Any = None, length: int | None = None,
             state_index: int | None = None):
        """``lax.scan(body, carry, xs, length)`` over control steps of ``plant`` (with ``params``);
        ``state_index``: where the plant state sits in a tuple carry (None: the carry is the state)."""
        return jax.lax.scan(body, carry, xs, length=length)


@dataclasses.dataclass(frozen=True)
class FullAdjoint(Adjoint):
    """Reverse mode through the plain scan (every intermediate stored)."""


@dataclasses.dataclass(frozen=True)
class CheckpointAdjoint(Adjoint):
    """Reverse mode, ``jax.checkpoint`` per control step saving the plant's minimal state."""

    name: ClassVar[str] = "remat"

    def scan(self, plant, params, body, carry, xs=None, length=None, state_index=None):
        return jax.lax.scan(checkpoint_body(plant, params, body, state_index), carry, xs, length=length)


@dataclasses.dataclass(frozen=True)
class TruncatedAdjoint(Adjoint):
    """Reverse mode with the state cut from the gradient every ``window`` control steps (biased)."""

    window: int = 0
    name: ClassVar[str] = "truncated"

    def __post_init__(self):
        validate.integer("window", self.window, 1)

    def scan(self, plant, params, body, carry, xs=None, length=None, state_index=None):
        if xs is None:
            raise ValueError("TruncatedAdjoint: needs per-step inputs xs (e.g. actions or references)")
        T = jax.tree_util.tree_leaves(xs)[0].shape[0]
        if T % self.window:
            raise ValueError(f"window: {self.window} must divide the horizon T = {T}")

        def outer(c, xs_w):
            c, out = jax.lax.scan(body, c, xs_w)
            # later windows do not see how this window's params shaped their start (the bias)
            return jax.lax.stop_gradient(c), out

        windows = jax.tree_util.tree_map(lambda x: x.reshape((T // self.window, self.window) + x.shape[1:]), xs)
        carry, ys = jax.lax.scan(outer, carry, windows)
        return carry, jax.tree_util.tree_map(lambda y: y.reshape((T,) + y.shape[2:]), ys)


@dataclasses.dataclass(frozen=True)
class ForwardAdjoint(Adjoint):
    """Forward mode: the plain scan, differentiated by JVPs (:func:`flexjax.fit.autodiff.value_and_grad`)."""

    name: ClassVar[str] = "forward"
    ad_mode: ClassVar[str] = "forward"


def as_adjoint(adjoint: "Adjoint | str", window: int | None = None) -> Adjoint:
    """An :class:`Adjoint` from itself or from its name (:data:`ADJOINTS`); ``window`` for
    ``"truncated"``."""
    if isinstance(adjoint, Adjoint):
        return adjoint
    validate.choice("adjoint", adjoint, ADJOINTS)
    if adjoint == "truncated":
        if window is None:
            raise ValueError("window: required for adjoint 'truncated'")
        return TruncatedAdjoint(window)
    return {"full": FullAdjoint, "remat": CheckpointAdjoint, "forward": ForwardAdjoint}[adjoint]()


__all__ = ["ADJOINTS", "Adjoint", "FullAdjoint", "CheckpointAdjoint", "TruncatedAdjoint", "ForwardAdjoint",
           "as_adjoint", "checkpoint_body"]
