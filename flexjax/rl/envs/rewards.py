"""Rewards of the reach-and-settle task (docs/train.md).

With tip position e [3] (m), target g [3] (m) and root strain eps [] (the
strain channel chosen in :class:`RewardConfig`)::

    r_pos    = 1 / (1 + ||e - g||)
    r_strain = 1 / (1 + beta |eps - eps_st|)

    R12 = r_pos
    R13 = r_pos + r_strain        (additive)
    R14 = r_pos * r_strain        (multiplicative; the published best, beta = 2.5e5)

R13/R14 reward a settled link, not a straight one: ``eps_st`` is the root
strain of the arm at rest. Which rest, :attr:`RewardConfig.strain_target` says:

* ``'pose'`` (default): each episode's own, the static root strain of the
  episode's arm (its randomised params, gravity) at rest with its tip on the
  episode's target, on the reward's strain channel
  (:func:`flexjax.plants.static.rest_sensors`, solved at reset by the env);
  the arm that has settled on its target then scores r_strain = 1 wherever
  the target is.
* ``'joints'``: the same with the motors held at the target's joint angles
  (the tip sagging below the target, where the scripted servo baseline ends).
* ``'constant'``: the source's single ``eps_st = -2.982e-6`` (configurable),
  the strain it measured after its 20 deg moves.

Why not the source's constant: the static strain depends on the pose. Across
the env's targets (both sides of vertical, many pitches) it spans -6.1e-6 ..
+6.1e-6 (4 fitted segments, the source's drives; docs/train.md), so one signed
value rewards holding the link bent toward one side and punishes an arm
settled perfectly elsewhere. Its sign also differs: the model's strain after
the source's move (joints 2 and 3 by +20 deg, ``flexjax simulate --moves 0 20
20``) is +3.05e-6, the source's magnitude within 2.2 % with the opposite sign:
the model counts tension on the link's +y face (the upper face of an arm so
leaned) positive, the source's gauge reads that bend negative (sign
conventions: :meth:`flexjax.plants.mjx_arm.ArmPlant.observe`).

The strain is the paper's force-sensor strain by default (the two-link arm, docs/physics.md:
``Fy * 0.02 / (Z E)``, ``strain_source='paper'``): held 20 deg off vertical, our arm
gives 3.6e-6 there but 7.9e-5 as root bending moment (``'torque'``), whose
gravity share alone would make r_strain about 0.05 at a 20 deg pitch target
with the constant target. All functions are pure and work on jnp arrays with
any leading batch shape (``[...]``).
"""

from __future__ import annotations

import dataclasses
from typing import Mapping

import jax
import jax.numpy as jnp

from flexjax._util import validate

from flexjax.rl.options import BETA_RANGE, STRAIN_SOURCES, STRAIN_TARGETS
from flexjax.rl.options import REWARD_KINDS as KINDS
EPS_ST = -2.982e-6


@dataclasses.dataclass(frozen=True)
class RewardConfig:
    """Which reward and which strain channel.

    Attributes:
      kind: ``'r12'`` | ``'r13'`` | ``'r14'``.
      beta: strain weight (1/strain), allowed [1e4, 3.5e5].
      eps_st: the steady strain the strain term is centred on with
        ``strain_target='constant'`` (dimensionless; the source's -2.982e-6).
      strain_target: what r_strain is centred on: ``'pose'`` (default: the
        episode's static strain at rest with the tip on the target),
        ``'joints'`` (at rest with the motors at the target's joint angles) or
        ``'constant'`` (``eps_st``); module docstring.
      strain_source: ``'paper'`` (the paper's force-sensor formula,
        ``observe()['strain_paper']``, the channel ``eps_st`` was measured on)
        or ``'torque'`` (root bending moment, ``observe()['strain']``).
      strain_link: which link's root gauge (0 = link 1, the published choice).
      strain_axis: bending direction for ``'torque'`` (0 = pitch plane,
        1 = out of it); ignored for ``'paper'``.
    """

    kind: str = "r14"
    beta: float = 2.5e5
    eps_st: float = EPS_ST
    strain_source: str = "paper"
    strain_link: int = 0
    strain_axis: int = 0
    strain_target: str = "pose"

    def __post_init__(self):
        validate.choice("kind", self.kind, KINDS)
        validate.in_range("beta", self.beta, *BETA_RANGE)
        validate.in_range("eps_st", self.eps_st, -1e-2, 1e-2)
        validate.choice("strain_source", self.strain_source, STRAIN_SOURCES)
        validate.integer("strain_link", self.strain_link, 0, 63)
        validate.integer("strain_axis", self.strain_axis, 0, 1)
        validate.choice("strain_target", self.strain_target, STRAIN_TARGETS)


def default_config() -> RewardConfig:
    return RewardConfig()


def position_term(tip: jax.Array, target: jax.Array) -> jax.Array:
    """r_pos = 1 / (1 + ||tip - target||); tip, target [..., 3] m -> [...]."""
    return 1.0 / (1.0 + jnp.linalg.norm(tip - target, axis=-1))


def strain_term(eps: jax.Array, beta: float, eps_st: float = EPS_ST) -> jax.Array:
    """r_strain = 1 / (1 + beta |eps - eps_st|); eps [...] -> [...]."""
    return 1.0 / (1.0 + beta * jnp.abs(eps - eps_st))


def r12(tip: jax.Array, target: jax.Array) -> jax.Array:
    """R12 = 1 / (1 + ||e - g||)."""
    return position_term(tip, target)


def r13(tip: jax.Array, target: jax.Array, eps: jax.Array, beta: float = 2.5e5, eps_st: float = EPS_ST) -> jax.Array:
    """R13 = 1 / (1 + ||e - g||) + 1 / (1 + beta |eps - eps_st|)."""
    return position_term(tip, target) + strain_term(eps, beta, eps_st)


def r14(tip: jax.Array, target: jax.Array, eps: jax.Array, beta: float = 2.5e5, eps_st: float = EPS_ST) -> jax.Array:
    """R14 = 1 / (1 + ||e - g||) * 1 / (1 + beta |eps - eps_st|)."""
    return position_term(tip, target) * strain_term(eps, beta, eps_st)


def strain_channel(config: RewardConfig, y: Mapping[str, jax.Array]) -> jax.Array:
    """The strain eps [...] the reward uses, from a plant ``observe()`` dict."""
    if config.strain_source == "paper":
        return y["strain_paper"][..., config.strain_link]
    return y["strain"][..., config.strain_link, config.strain_axis]


def reward(config: RewardConfig, tip: jax.Array, target: jax.Array, eps: jax.Array, eps_target=None):
    """Reward of ``config.kind`` and its terms.

    ``eps_target`` [...]: the strain r_strain is centred on (the episode's static
    strain, ``strain_target`` ``'pose'`` / ``'joints'``); None: ``config.eps_st``.
    Returns ``(r, {'r_pos': ..., 'r_strain': ...})``, each [...] (r_strain is
    reported for every kind, also R12 which does not use it).
    """
    r_pos = position_term(tip, target)
    r_strain = strain_term(eps, config.beta, config.eps_st if eps_target is None else eps_target)
    if config.kind == "r12":
        r = r_pos
    elif config.kind == "r13":
        r = r_pos + r_strain
    else:
        r = r_pos * r_strain
    return r, {"r_pos": r_pos, "r_strain": r_strain}


__all__ = [
    "RewardConfig", "default_config", "position_term", "strain_term", "r12", "r13", "r14",
    "strain_channel", "reward", "KINDS", "BETA_RANGE", "EPS_ST", "STRAIN_TARGETS",
]
