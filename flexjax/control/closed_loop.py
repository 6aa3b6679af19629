"""The closed loop: a plant step composed with a controller, scanned over references.

How it is differentiated is an adjoint (:mod:`flexjax.plants.adjoint`): ``"full"``,
``"remat"`` (checkpoint per step), ``"truncated"`` (windows, biased) or ``"forward"``.
"""

from __future__ import annotations

from flexjax.control.base import closed_loop_step
from flexjax.plants.adjoint import Adjoint, as_adjoint
from flexjax.plants.base import bind


def closed_loop(plant, params, controller, cparams, pstate, refs, adjoint: Adjoint | str = "full",
                window: int | None = None, T: int | None = None, controller_states: bool = False,
                final_state: bool = False):
    """Closed-loop rollout of ``T = len(refs)`` control steps (or ``T`` steps with ``refs=None``:
    a regulator, whose controller is given ``ref=None``).

    Args:
      plant: step-API plant; params: its params.
      controller: :class:`flexjax.control.base.Controller`; cparams its params.
      pstate: initial plant state. refs: references ``[T, ...]``.
      adjoint: an :class:`~flexjax.plants.adjoint.Adjoint` or its name (``"full"``, ``"remat"``,
        ``"truncated"``, ``"forward"``); ``window``: the window of ``"truncated"`` (divides T).
      controller_states: also return the controller's state before each step (e.g. an
        adaptive gain), stacked ``[T, ...]``.
      final_state: also return the plant's state after the last step (first in the tuple).

    Returns:
      ``(ys, us)``: observations before each step ``[T, ...]``, actions ``[T, nu]``; with
      ``controller_states``, ``(ys, us, cs)``; with ``final_state``, the final plant state
      before these, ``(final, ys, us[, cs])``.
    """
    adjoint = as_adjoint(adjoint, window)
    params = bind(plant, params)  # what step and observe derive from the params, traced once
    step = closed_loop_step(plant, controller)

    def body(carry, ref):
        new, (y, u) = step(params, cparams, carry, ref)
        return new, ((y, u, carry[1]) if controller_states else (y, u))

    carry = (pstate, controller.init(cparams))
    if refs is None:
        if T is None:
            raise ValueError("T: required when refs is None")
        last, out = adjoint.scan(plant, params, lambda c, _: body(c, None), carry, None, length=T, state_index=0)
    else:
        last, out = adjoint.scan(plant, params, body, carry, refs, state_index=0)
    return (last[0], *out) if final_state else out
