"""The modal beam with its matrices computed once per rollout (for tuning and identification loops)."""

from __future__ import annotations

import dataclasses

import jax.numpy as jnp

from flexjax.plants.linear import LinearState
from flexjax.plants.modal import ModalBeamPlant, hub_rows, linear_system


@dataclasses.dataclass(frozen=True)
class PreparedModalPlant:
    """The modal beam on the step API with ``params`` = precomputed matrices.

    :meth:`ModalBeamPlant.step` recomputes the modal analysis and the ZOH
    exponential every step; in a tuning loop the beam is fixed over the
    rollout, so :meth:`prepare` computes them once (still differentiable in
    the :class:`ModalBeamParams`) and :meth:`step`/:meth:`observe` are plain
    matrix products. Observations as :meth:`ModalBeamPlant.observe`, plus
    ``q``/``qd`` = hub angle/rate as [1] (for the PI servo) and ``strain`` [1].
    """

    n_modes: int = 3
    control_dt: float = 0.002

    @property
    def action_size(self) -> int:
        return 1

    def prepare(self, params) -> dict:
        Ad, Bd = ModalBeamPlant(self.n_modes, self.control_dt).discretize(params)
        _, _, C, G, Cs = linear_system(params, self.n_modes)
        H, Hd = hub_rows(params, self.n_modes)
        return dict(Ad=Ad, Bd=Bd, out=jnp.concatenate([C, G, H, Hd, Cs], axis=0))

    def init(self, mats, x0=None):
        n = 2 + 2 * self.n_modes
        x = jnp.zeros(n) if x0 is None else jnp.asarray(x0, float)
        return LinearState(x=x, t=jnp.zeros(()))

    def step(self, mats, state, action):
        x = mats["Ad"] @ state.x + mats["Bd"] @ jnp.reshape(action, (1,))
        return LinearState(x=x, t=state.t + self.control_dt)

    def observe(self, mats, state):
        tip, tip_vel, hub, hub_rate, strain = mats["out"] @ state.x
        return dict(
            x=state.x, tip=tip, tip_vel=tip_vel, hub_angle=hub, hub_rate=hub_rate, strain=strain[None],
            q=hub[None], qd=hub_rate[None], t=state.t,
        )
