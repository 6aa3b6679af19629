"""The one step API shared by every plant.

Every plant is a frozen (hashable, static) object with three pure methods::

    state = plant.init(params, key)            # SimState-like pytree
    state = plant.step(params, state, action)  # one control period, jit/vmap/grad-safe
    y     = plant.observe(params, state)       # dict of sensor arrays

``params`` is a pytree of arrays (everything a user may vmap over or
differentiate); static structure lives on the plant object itself, which is
hashed and never traced. ``plant.control_dt`` is the length of one ``step`` in
seconds and ``plant.action_size`` the length of the action vector.

A plant may also have ``bind(params)``: what its ``step`` and ``observe`` derive
from the params (the MJX arm: the ``mjx.Model`` they map to), computed once and
taken by ``step`` and ``observe`` in place of the params. A rollout calls
:func:`bind` before its scan, so that work is traced once per rollout.
"""

from __future__ import annotations

from typing import Any, Protocol, runtime_checkable

import jax


@runtime_checkable
class Plant(Protocol):
    """Structural type of a plant (any object with these members works)."""

    control_dt: float
    action_size: int

    def default_params(self) -> Any:
        """Nominal params pytree of this plant."""

    def init(self, params: Any, key: jax.Array) -> Any:
        """Initial state. ``key`` may be used for randomised initial conditions."""

    def step(self, params: Any, state: Any, action: jax.Array) -> Any:
        """Advance one control period ``control_dt`` under ``action`` [action_size]."""

    def observe(self, params: Any, state: Any) -> dict[str, jax.Array]:
        """Sensor readings as a dict of arrays (SI units, radians)."""


class ObservationWrapper:
    """A plant that is ``plant`` with more channels in ``observe``: subclasses override
    :meth:`extra`, which gets the wrapped plant's observation and the state; ``init``, ``step``,
    ``bind``, ``control_dt`` and ``action_size`` are the wrapped plant's."""

    def __init__(self, plant):
        self.plant = plant
        self.control_dt, self.action_size = plant.control_dt, plant.action_size

    def bind(self, params):
        return bind(self.plant, params)

    def init(self, params, key=None):
        return self.plant.init(params, key)

    def step(self, params, state, action):
        return self.plant.step(params, state, action)

    def observe(self, params, state):
        return self.extra(dict(self.plant.observe(params, state)), state)

    def extra(self, y: dict, state) -> dict:
        """``y`` with the added channels (default: as it is)."""
        return y


def bind(plant: Any, params: Any) -> Any:
    """``plant.bind(params)`` where the plant has ``bind``, else ``params`` as they are: the params a
    rollout hands to every ``step`` and ``observe`` (module docstring)."""
    fn = getattr(plant, "bind", None)
    return params if fn is None else fn(params)


__all__ = ["Plant", "ObservationWrapper", "bind"]
