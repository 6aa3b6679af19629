"""Domain randomisation of the arm and a held-out evaluation set.

The published reach policy failed on the real arm (docs/train.md: unmodelled
dynamics, actuator limits, sensor noise). :func:`randomize` draws one arm per
episode from the *training ranges* of a :class:`RandomizationConfig`;
:func:`held_out_set` draws arms from *outside* them, so robustness is measured
on perturbations the policy never saw.

Factors (each a ``(lo, hi)`` range, drawn uniformly and independently per
element: one draw per joint or per link):

============================  ======================  ==================
config field                  ArmParams field          meaning
============================  ======================  ==================
``tip_mass``                  ``tip_mass``             absolute value, kg
``joint_damping_scale``       ``joint_damping``        x nominal
``drive_damping_scale``       ``drive_damping``        x nominal
``drive_stiffness_scale``     ``drive_stiffness``      x nominal
``structural_damping_scale``  ``structural_damping``   x nominal
``torque_limit_scale``        ``torque_limit``         x nominal
============================  ======================  ==================

A range with ``lo == hi`` fixes the factor (no randomisation). Sensor noise
(``angle_noise_std`` rad, ``rate_noise_std`` rad/s, ``strain_noise_std``) is
not a plant parameter: the env adds it to its observation (never to the
reward, which is the simulator's truth).

**Train / held-out split.** With training range [lo, hi] of width w and
``m = held_out_margin``, every factor of every held-out arm lies in the outer
band

    [max(lo - m w, lo / 2), lo]   or   [hi, hi + m w]

(side chosen with probability 1/2, position uniform within the band). So each
held-out factor is at or beyond an edge of its training range, never strictly
inside it; the ``lo / 2`` floor keeps positive quantities positive. A factor
fixed in training (w = 0) stays at its training value. Held-out sensor noise
is the training noise times ``held_out_noise_factor`` (:func:`held_out_noise`).
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np

from flexjax._util import validate
from flexjax.model.params import ArmParams

# config field -> (ArmParams field, 'absolute' | 'scale')
FACTORS: dict[str, tuple[str, str]] = {
    "tip_mass": ("tip_mass", "absolute"),
    "joint_damping_scale": ("joint_damping", "scale"),
    "drive_damping_scale": ("drive_damping", "scale"),
    "drive_stiffness_scale": ("drive_stiffness", "scale"),
    "structural_damping_scale": ("structural_damping", "scale"),
    "torque_limit_scale": ("torque_limit", "scale"),
}
NOISE_FIELDS = ("angle_noise_std", "rate_noise_std", "strain_noise_std")


@dataclasses.dataclass(frozen=True)
class RandomizationConfig:
    """Training ranges of the randomised factors and sensor noise (see module docstring).

    Defaults: tip mass 0.1-0.2 kg (the paper's payload and its +100 g case),
    damping x0.5-1.5, drive stiffness x0.7-1.3 (identified, uncertain),
    structural damping x0.5-2, torque limits x0.7-1 (real drives rarely reach
    their rating), encoder-class angle noise 1e-3 rad, rate noise 1e-2 rad/s,
    strain-gauge noise 2e-7.
    """

    tip_mass: tuple[float, float] = (0.1, 0.2)
    joint_damping_scale: tuple[float, float] = (0.5, 1.5)
    drive_damping_scale: tuple[float, float] = (0.5, 1.5)
    drive_stiffness_scale: tuple[float, float] = (0.7, 1.3)
    structural_damping_scale: tuple[float, float] = (0.5, 2.0)
    torque_limit_scale: tuple[float, float] = (0.7, 1.0)
    angle_noise_std: float = 1e-3
    rate_noise_std: float = 1e-2
    strain_noise_std: float = 2e-7
    held_out_margin: float = 0.5
    held_out_noise_factor: float = 2.0

    def __post_init__(self):
        for name in FACTORS:
            rng = getattr(self, name)
            if not isinstance(rng, tuple) or len(rng) != 2:
                raise ValueError(f"{name}: expected a (lo, hi) tuple, got {rng!r}")
            if name == "tip_mass":
                validate.in_range(name, rng, 0.0, 10.0)
            elif name == "torque_limit_scale" or name == "drive_stiffness_scale":
                validate.in_range(name, rng, 0.0, 100.0, lo_open=True)
            else:
                validate.in_range(name, rng, 0.0, 100.0)
            if rng[0] > rng[1]:
                raise ValueError(f"{name}: need lo <= hi, got {rng!r}")
        for name in NOISE_FIELDS:
            validate.nonnegative(name, getattr(self, name))
        validate.in_range("held_out_margin", self.held_out_margin, 0.0, 10.0)
        validate.in_range("held_out_noise_factor", self.held_out_noise_factor, 1.0, 100.0)


def default_config() -> RandomizationConfig:
    return RandomizationConfig()


def _apply(params: ArmParams, name: str, draw) -> ArmParams:
    field, mode = FACTORS[name]
    nominal = jnp.asarray(getattr(params, field), dtype=jnp.result_type(float))
    value = draw if mode == "absolute" else nominal * draw
    return params.replace(**{field: jnp.broadcast_to(value, nominal.shape).astype(nominal.dtype)})


def randomize(params: ArmParams, key: jax.Array, config: RandomizationConfig) -> ArmParams:
    """One arm drawn from the training ranges. Pure: same key -> same arm.

    Args:
      params: nominal arm (numpy or jnp leaves, unbatched).
      key: PRNG key.
      config: the ranges.
    Returns: ArmParams with the randomised fields replaced (jnp), others unchanged.
    vmap over ``key`` for a batch of arms.
    """
    keys = jax.random.split(key, len(FACTORS))
    dtype = jnp.result_type(float)
    for k, name in zip(keys, FACTORS):
        lo, hi = getattr(config, name)
        shp = np.shape(getattr(params, FACTORS[name][0]))
        draw = jax.random.uniform(k, shp, dtype, lo, hi) if hi > lo else jnp.full(shp, lo, dtype)
        params = _apply(params, name, draw)
    return params


def randomization_fn(config: RandomizationConfig | None = None):
    """brax's ``randomization_fn``: ``fn(sys, rng) -> (sys_batched, in_axes)``.

    ``sys`` is the nominal ArmParams (the reach env's ``sys``), ``rng`` [B, 2] one key per env;
    ``sys_batched`` holds one :func:`randomize` draw per key (every leaf with a leading [B]) and
    ``in_axes`` maps each leaf over that axis, as brax's ``DomainRandomizationVmapWrapper`` (and
    ``ppo.train(randomization_fn=...)``, which passes the keys) expects. Use the env's
    :meth:`flexjax.rl.envs.reach.ReachEnv.randomization_fn`, which also checks the physics step.
    """
    config = RandomizationConfig() if config is None else config
    if not isinstance(config, RandomizationConfig):
        raise ValueError(f"config: expected a RandomizationConfig, got {config!r}")

    def fn(sys: ArmParams, rng: jax.Array):
        rng = jnp.asarray(rng)
        if rng.ndim != 2:
            raise ValueError(f"rng: expected one key per env, shape [B, 2], got shape {rng.shape}")
        batched = jax.vmap(lambda k: jax.tree_util.tree_map(jnp.asarray, randomize(sys, k, config)))(rng)
        return batched, jax.tree_util.tree_map(lambda _: 0, batched)

    return fn


def stiffest_params(params: ArmParams, config: RandomizationConfig, bands: bool = False) -> ArmParams:
    """The arm of ``config``'s ranges with the highest modes: the lightest tip and the stiffest drives
    (``bands=True``: of the held-out bands, which reach beyond the ranges). What the physics step of
    a randomised env must be stable for (:meth:`flexjax.plants.mjx_arm.ArmPlant.check_params`)."""
    if bands:
        b = held_out_bands(config)
        tip_lo, stiff_hi = b["tip_mass"][0][0], b["drive_stiffness_scale"][1][1]
    else:
        tip_lo, stiff_hi = config.tip_mass[0], config.drive_stiffness_scale[1]
    return params.replace(tip_mass=np.asarray(tip_lo, float),
                          drive_stiffness=np.asarray(params.drive_stiffness, float) * stiff_hi)


def held_out_bands(config: RandomizationConfig) -> dict[str, tuple[tuple[float, float], tuple[float, float]]]:
    """For each factor, its ``(low band, high band)`` of the held-out split."""
    out = {}
    for name in FACTORS:
        lo, hi = getattr(config, name)
        w = hi - lo
        out[name] = ((max(lo - config.held_out_margin * w, lo / 2), lo), (hi, hi + config.held_out_margin * w))
    return out


def held_out_set(params: ArmParams, config: RandomizationConfig, n: int, seed: int = 0) -> ArmParams:
    """``n`` evaluation arms from outside the training ranges (the split in the module docstring).

    Returns ArmParams with a leading batch axis [n] on every leaf (the
    non-randomised fields are broadcast), ready for ``vmap``.
    """
    validate.integer("n", n, 1)
    validate.integer("seed", seed, 0)
    bands = held_out_bands(config)
    key = jax.random.PRNGKey(seed)
    dtype = jnp.result_type(float)

    def one(k):
        p = params
        for kk, name in zip(jax.random.split(k, len(FACTORS)), FACTORS):
            (l0, l1), (h0, h1) = bands[name]
            shp = np.shape(getattr(params, FACTORS[name][0]))
            k_side, k_pos = jax.random.split(kk)
            high = jax.random.bernoulli(k_side, 0.5, shp)
            u = jax.random.uniform(k_pos, shp, dtype)
            draw = jnp.where(high, h0 + u * (h1 - h0), l1 - u * (l1 - l0))
            p = _apply(p, name, draw)
        return jax.tree_util.tree_map(jnp.asarray, p)

    return jax.vmap(one)(jax.random.split(key, n))


def noise_std(config: RandomizationConfig, held_out: bool = False) -> jax.Array:
    """Sensor noise stds [3]: angle (rad), rate (rad/s), strain; x factor if ``held_out``."""
    f = config.held_out_noise_factor if held_out else 1.0
    return jnp.asarray([f * getattr(config, name) for name in NOISE_FIELDS], dtype=jnp.result_type(float))


def held_out_noise(config: RandomizationConfig) -> jax.Array:
    """Sensor noise stds [3] for held-out evaluation (training noise x ``held_out_noise_factor``)."""
    return noise_std(config, held_out=True)


__all__ = [
    "RandomizationConfig", "default_config", "randomize", "randomization_fn", "held_out_set", "held_out_bands", "stiffest_params",
    "noise_std", "held_out_noise", "FACTORS", "NOISE_FIELDS",
]
