"""A tiny pure-JAX continuous-control env for tests and CI.

A 2-D point mass (double integrator with viscous damping) must reach a target
drawn uniformly in [-1, 1]^2 each episode. It has the Brax / MuJoCo Playground
env interface (``reset(key)``, ``step(state, action)``, ``observation_size``,
``action_size``) and its :class:`State` has Brax's field names, including
``pipeline_state`` (here the physical state), so Brax's training wrappers
(EpisodeWrapper, AutoResetWrapper, EvalWrapper) and ``ppo.train`` accept it.

Dynamics (one step of ``dt``, semi-implicit Euler)::

    a = clip(action, -1, 1)                        # force per unit mass, m/s^2 * max_accel
    v' = v + dt * (max_accel * a - damping * v)
    p' = p + dt * v'

Observation [6]: position p, velocity v, target offset g - p.
Reward: ``1 / (1 + |p' - g|)`` (the R12 shape of the reach task) minus
``action_cost * |a|^2``. ``done`` is 1 after ``episode_length`` steps, with
``info['truncation'] = 1`` (a time limit, not a failure).
"""

from __future__ import annotations

import dataclasses
from typing import Any, Dict

import jax
import jax.numpy as jnp
from flax import struct

from flexjax._util import validate


@struct.dataclass
class State:
    """Env state with Brax's field names (``brax.envs.base.State`` compatible)."""

    pipeline_state: Any
    obs: jax.Array
    reward: jax.Array
    done: jax.Array
    metrics: Dict[str, jax.Array] = struct.field(default_factory=dict)
    info: Dict[str, Any] = struct.field(default_factory=dict)


@struct.dataclass
class PointMassState:
    pos: jax.Array  # [2] m
    vel: jax.Array  # [2] m/s
    target: jax.Array  # [2] m
    t: jax.Array  # [] step count


@dataclasses.dataclass(frozen=True)
class PointMassConfig:
    dt: float = 0.1  # s
    max_accel: float = 2.0  # m/s^2 at |action| = 1
    damping: float = 0.5  # 1/s
    episode_length: int = 50  # steps
    action_cost: float = 0.01
    init_range: float = 1.0  # m, start and target drawn in [-r, r]^2

    def __post_init__(self):
        validate.positive("dt", self.dt)
        validate.positive("max_accel", self.max_accel)
        validate.nonnegative("damping", self.damping)
        validate.integer("episode_length", self.episode_length, 1)
        validate.nonnegative("action_cost", self.action_cost)
        validate.positive("init_range", self.init_range)


def default_config() -> PointMassConfig:
    return PointMassConfig()


class PointMassReach:
    """2-D point-mass reaching env (see module docstring)."""

    def __init__(self, config: PointMassConfig | None = None):
        self.config = config or default_config()

    @property
    def observation_size(self) -> int:
        return 6

    @property
    def action_size(self) -> int:
        return 2

    @property
    def backend(self) -> str:
        return "jax"

    @property
    def unwrapped(self):
        return self

    def _obs(self, ps: PointMassState) -> jax.Array:
        return jnp.concatenate([ps.pos, ps.vel, ps.target - ps.pos])

    def reset(self, key: jax.Array) -> State:
        """Random start and target in [-init_range, init_range]^2, zero velocity."""
        c = self.config
        key_pos, key_target = jax.random.split(key)
        dtype = jnp.zeros(()).dtype
        pos = jax.random.uniform(key_pos, (2,), dtype, -c.init_range, c.init_range)
        target = jax.random.uniform(key_target, (2,), dtype, -c.init_range, c.init_range)
        ps = PointMassState(pos=pos, vel=jnp.zeros(2, dtype), target=target, t=jnp.zeros((), dtype))
        zero = jnp.zeros((), dtype)
        return State(
            pipeline_state=ps,
            obs=self._obs(ps),
            reward=zero,
            done=zero,
            metrics={"distance": jnp.linalg.norm(target - pos)},
            info={"truncation": zero},
        )

    def step(self, state: State, action: jax.Array) -> State:
        """One step of ``dt`` under ``action`` [2] (clipped to [-1, 1])."""
        c = self.config
        ps = state.pipeline_state
        a = jnp.clip(action, -1.0, 1.0).astype(ps.pos.dtype)
        vel = ps.vel + c.dt * (c.max_accel * a - c.damping * ps.vel)
        pos = ps.pos + c.dt * vel
        t = ps.t + 1
        ps = PointMassState(pos=pos, vel=vel, target=ps.target, t=t)
        dist = jnp.linalg.norm(ps.target - pos)
        reward = 1.0 / (1.0 + dist) - c.action_cost * jnp.sum(a * a)
        done = (t >= c.episode_length).astype(pos.dtype)
        # update (not replace) metrics / info: wrappers add their own entries
        metrics = dict(state.metrics)
        metrics["distance"] = dist
        info = dict(state.info)
        info["truncation"] = done
        return state.replace(
            pipeline_state=ps,
            obs=self._obs(ps),
            reward=reward,
            done=done,
            metrics=metrics,
            info=info,
        )
