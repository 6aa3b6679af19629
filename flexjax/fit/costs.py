"""Composable cost terms over a rollout (tuning, identification, RL shaping).

Every term is a pure function ``term(ys, u, dt, **options) -> scalar`` of

* ``ys``: the observation dict stacked over time, arrays ``[T, ...]`` (as
  :func:`flexjax.plants.rollout.rollout` or a closed-loop scan returns it);
* ``u``: the actions ``[T, nu]`` (N m for torque plants);
* ``dt``: the control period [s].

Integrals are rectangle sums ``dt * sum_k f_k`` (the observation is held over
each period, like the ZOH plant input), so the terms are exactly the discrete
sums an optimiser sees. Time inside a rollout is ``t_k = k dt`` (plant-agnostic:
the modal plant calls it ``t``, the MJX plant ``time``).

A :class:`Cost` is a weighted sum of named terms; :func:`aggregate` reduces a
batch of scenario costs ``[B]`` to one number, by the mean or by a soft
worst case.
"""

from __future__ import annotations

import dataclasses
from typing import Any, Callable

import jax
import jax.numpy as jnp

from flexjax._util import validate

__all__ = [
    "strain_energy",
    "tip_error",
    "settling",
    "effort",
    "peak_torque",
    "soft_max",
    "TERMS",
    "Cost",
    "aggregate",
]


def _channels(ys: dict, key: str, index: tuple[int, ...] | None) -> jax.Array:
    """ys[key] as [T, C] (trailing dims flattened), optionally columns ``index``."""
    if key not in ys:
        raise ValueError(f"key: observation has no {key!r}; available: {sorted(ys)}")
    x = jnp.asarray(ys[key])
    x = x.reshape(x.shape[0], -1)
    if index is not None:
        x = x[:, jnp.asarray(index, dtype=int)]
    return x


def strain_energy(ys, u, dt, key: str = "strain", index=None, scale: float = 1.0):
    """int (eps / scale)^2 dt summed over the selected strain channels [s]."""
    eps = _channels(ys, key, index) / scale
    return dt * jnp.sum(eps**2)


def tip_error(ys, u, dt, ref=0.0, key: str = "tip", index=None):
    """int ||tip - ref||^2 dt [m^2 s]; ``ref`` broadcasts against [T, C]."""
    tip = _channels(ys, key, index)
    ref = jnp.asarray(ref)
    ref = ref.reshape(ref.shape[0], -1) if ref.ndim >= 1 and ref.shape[0] == tip.shape[0] else ref
    return dt * jnp.sum((tip - ref) ** 2)


def settling(ys, u, dt, key: str = "strain", index=None, scale: float = 1.0):
    """Time-weighted strain int t (eps / scale)^2 dt [s^2]: punishes late vibration."""
    eps = _channels(ys, key, index) / scale
    t = dt * jnp.arange(eps.shape[0], dtype=eps.dtype)
    return dt * jnp.sum(t[:, None] * eps**2)


def effort(ys, u, dt):
    """Control effort int ||u||^2 dt [N^2 m^2 s]."""
    return dt * jnp.sum(jnp.asarray(u) ** 2)


def soft_max(x, temperature, axis=None):
    """Smooth upper bound of max(x): ``tau * logsumexp(x / tau)``.

    Lies in [max x, max x + tau log N]; tends to max as tau -> 0.
    """
    return temperature * jax.scipy.special.logsumexp(jnp.asarray(x) / temperature, axis=axis)


def peak_torque(ys, u, dt, temperature: float = 0.01):
    """Soft peak of |u| over time and joints [N m] (soft-max over +u and -u, so it
    is smooth at u = 0 where |u| is not)."""
    u = jnp.asarray(u).reshape(-1)
    return soft_max(jnp.concatenate([u, -u]), temperature)


TERMS: dict[str, Callable] = {
    "strain_energy": strain_energy,
    "tip_error": tip_error,
    "settling": settling,
    "effort": effort,
    "peak_torque": peak_torque,
}


@dataclasses.dataclass(frozen=True)
class Cost:
    """Weighted sum of named terms.

    Attributes:
      terms: tuple of ``(name, weight)`` or ``(name, weight, options)`` with
        ``name`` a key of :data:`TERMS` and ``options`` a dict of keyword
        options of that term (e.g. ``{"scale": 1e-4}``). Weights >= 0.

    ``cost(ys, u, dt)`` returns the scalar; ``cost.breakdown(ys, u, dt)`` the
    weighted value of each term (dict name -> scalar; repeated names get
    ``#i`` suffixes).
    """

    terms: tuple = (("strain_energy", 1.0),)

    def __post_init__(self):
        if not self.terms:
            raise ValueError("terms: need at least one (name, weight) term, got ()")
        for i, term in enumerate(self.terms):
            if not isinstance(term, tuple) or len(term) not in (2, 3):
                raise ValueError(f"terms[{i}]: expected (name, weight[, options]), got {term!r}")
            validate.choice(f"terms[{i}] name", term[0], tuple(TERMS))
            validate.nonnegative(f"terms[{i}] weight", term[1])
            if len(term) == 3 and not isinstance(term[2], dict):
                raise ValueError(f"terms[{i}] options: expected a dict, got {term[2]!r}")

    def breakdown(self, ys, u, dt) -> dict[str, Any]:
        out = {}
        for i, term in enumerate(self.terms):
            name, weight = term[0], term[1]
            opts = term[2] if len(term) == 3 else {}
            label = name if name not in out else f"{name}#{i}"
            out[label] = weight * TERMS[name](ys, u, dt, **opts)
        return out

    def __call__(self, ys, u, dt):
        return sum(self.breakdown(ys, u, dt).values())


def aggregate(values, mode: str = "mean", temperature: float = 1.0):
    """Reduce scenario costs ``[B]`` to a scalar.

    ``"mean"``: the average. ``"worst"``: soft worst case
    ``tau * (logsumexp(v / tau) - log B)``, which lies between the mean and
    the max (mean as tau -> inf, max as tau -> 0), so a large temperature
    never overstates the worst case. ``"max"``: the hard max (not smooth).
    """
    validate.choice("mode", mode, ("mean", "worst", "max"))
    v = jnp.asarray(values).reshape(-1)
    if mode == "mean":
        return jnp.mean(v)
    if mode == "max":
        return jnp.max(v)
    validate.positive("temperature", temperature)
    return soft_max(v, temperature) - temperature * jnp.log(v.shape[0])
