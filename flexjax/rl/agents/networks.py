"""Network factories shared by the TRPO and PPO trainers.

Parameters are plain pytrees of arrays (dicts and lists), so that they flatten
with ``jax.flatten_util.ravel_pytree`` for the natural-gradient step, save to
``.npz`` without pickling, and export to numpy one layer at a time.

Layouts
-------
MLP: ``[{'w': [n_in, n_out], 'b': [n_out]}, ...]``; the activation follows every
layer except the last.

Gaussian policy: ``{'layers': MLP, 'log_std': [A]}``: the MLP gives the mean
(unbounded); the log standard deviation is a state-independent parameter, as in
the published TRPO policy. Actions are *clipped* to [-1, 1] by the trainer's
env wrapper; log-probabilities are those of the unclipped Gaussian sample.

Observation normaliser: running mean / variance in the batched Welford form of
Brax's ``running_statistics`` (Chan et al. parallel update), with std clipped
to [std_min, std_max]. Observations are normalised as ``(obs - mean) / std``
and then, optionally, clipped to ``[-obs_clip, obs_clip]``.

A :class:`PolicySnapshot` bundles what a deterministic controller needs
(policy params, normaliser, activation, action transform) and is what the
trainers return and :func:`flexjax.rl.export.export_policy` writes.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any, Sequence

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from flexjax._util import validate

ACTIVATIONS = {
    "relu": jax.nn.relu,
    "tanh": jnp.tanh,
    "swish": jax.nn.swish,
    "silu": jax.nn.silu,
    "elu": jax.nn.elu,
}
# clip: TRPO's clip(mean); tanh: Brax PPO's tanh(loc); expected_clip: E[clip(mean + std noise)] (TRPO,
# the mean of its sampled action; :func:`expected_clip`)
ACTION_TRANSFORMS = ("clip", "tanh", "expected_clip")
ACTION_RULES = {"mean": None, "expected": "expected_clip"}  # flexjax eval / export --action-rule


def activation_fn(name: str):
    """The activation function of a name in :data:`ACTIVATIONS`."""
    validate.choice("activation", name, tuple(ACTIVATIONS))
    return ACTIVATIONS[name]


# --------------------------------------------------------------------- MLPs


def mlp_init(key: jax.Array, sizes: Sequence[int], final_scale: float = 1.0, dtype=None) -> list:
    """LeCun-normal initialised MLP with layer sizes ``sizes = [n_in, ..., n_out]``.

    The last layer's weights are multiplied by ``final_scale`` (a small value
    makes the initial policy mean close to zero). Biases start at zero.
    """
    if len(sizes) < 2:
        raise ValueError(f"sizes: need at least [n_in, n_out], got {list(sizes)!r}")
    for i, n in enumerate(sizes):
        validate.integer(f"sizes[{i}]", n, 1)
    dtype = dtype or jnp.zeros(()).dtype
    keys = jax.random.split(key, len(sizes) - 1)
    init = jax.nn.initializers.lecun_normal()
    layers = []
    for i, (k, n_in, n_out) in enumerate(zip(keys, sizes[:-1], sizes[1:])):
        w = init(k, (n_in, n_out), dtype)
        if i == len(sizes) - 2:
            w = w * final_scale
        layers.append({"w": w, "b": jnp.zeros((n_out,), dtype)})
    return layers


def mlp_apply(layers: list, x: jax.Array, activation: str = "relu") -> jax.Array:
    """Apply an MLP to ``x`` [..., n_in] -> [..., n_out]."""
    act = activation_fn(activation)
    for i, layer in enumerate(layers):
        x = x @ layer["w"] + layer["b"]
        if i < len(layers) - 1:
            x = act(x)
    return x


# --------------------------------------------------------- Gaussian policy


def init_policy(
    key: jax.Array,
    obs_size: int,
    action_size: int,
    hidden: Sequence[int] = (200, 200),
    init_log_std: float = 0.0,
    output_scale: float = 0.01,
    dtype=None,
) -> dict:
    """Gaussian policy params ``{'layers': MLP, 'log_std': [action_size]}``."""
    validate.integer("obs_size", obs_size, 1)
    validate.integer("action_size", action_size, 1)
    layers = mlp_init(key, [obs_size, *hidden, action_size], final_scale=output_scale, dtype=dtype)
    log_std = jnp.full((action_size,), init_log_std, dtype=layers[0]["w"].dtype)
    return {"layers": layers, "log_std": log_std}


def policy_apply(params: dict, obs_n: jax.Array, activation: str = "relu"):
    """Mean [..., A] and log-std [..., A] (broadcast) for normalised obs [..., O]."""
    mean = mlp_apply(params["layers"], obs_n, activation)
    log_std = jnp.broadcast_to(params["log_std"], mean.shape)
    return mean, log_std


def init_value(key: jax.Array, obs_size: int, hidden: Sequence[int] = (200, 200), dtype=None) -> list:
    """Value MLP params (output size 1)."""
    validate.integer("obs_size", obs_size, 1)
    return mlp_init(key, [obs_size, *hidden, 1], final_scale=1.0, dtype=dtype)


def value_apply(layers: list, obs_n: jax.Array, activation: str = "relu") -> jax.Array:
    """State value [...] for normalised obs [..., O]."""
    return mlp_apply(layers, obs_n, activation)[..., 0]


def gaussian_log_prob(mean, log_std, x):
    """log N(x; mean, exp(log_std)^2), summed over the last axis."""
    z = (x - mean) * jnp.exp(-log_std)
    return jnp.sum(-0.5 * z * z - log_std - 0.5 * math.log(2.0 * math.pi), axis=-1)


def gaussian_kl(mean0, log_std0, mean1, log_std1):
    """KL(N0 || N1) of diagonal Gaussians, summed over the last axis."""
    var0 = jnp.exp(2.0 * log_std0)
    var1 = jnp.exp(2.0 * log_std1)
    kl = log_std1 - log_std0 + (var0 + (mean0 - mean1) ** 2) / (2.0 * var1) - 0.5
    return jnp.sum(kl, axis=-1)


def gaussian_entropy(log_std):
    """Entropy of a diagonal Gaussian, summed over the last axis."""
    return jnp.sum(log_std + 0.5 * math.log(2.0 * math.pi * math.e), axis=-1)


# ------------------------------------------------------- obs normaliser


@struct.dataclass
class NormaliserState:
    """Running observation statistics.

    count: number of samples seen (float, so that it psums without overflow);
    mean [O]; summed_var [O] (sum of squared deviations, Welford's M2);
    std [O] = clip(sqrt(summed_var / count + std_eps), std_min, std_max).
    """

    count: jax.Array
    mean: jax.Array
    summed_var: jax.Array
    std: jax.Array


def normaliser_init(obs_size: int, dtype=None) -> NormaliserState:
    """Identity normaliser (mean 0, std 1, count 0)."""
    validate.integer("obs_size", obs_size, 1)
    dtype = dtype or jnp.zeros(()).dtype
    return NormaliserState(
        count=jnp.zeros((), dtype),
        mean=jnp.zeros((obs_size,), dtype),
        summed_var=jnp.zeros((obs_size,), dtype),
        std=jnp.ones((obs_size,), dtype),
    )


def normaliser_update(
    state: NormaliserState,
    batch: jax.Array,
    axis_name: str | None = None,
    std_eps: float = 0.0,
    std_min: float = 1e-6,
    std_max: float = 1e6,
) -> NormaliserState:
    """Add ``batch`` [..., O] (all leading axes are samples) to the statistics.

    Under ``pmap``/``shard_map`` pass ``axis_name`` to combine all devices' data.
    """
    dtype = state.mean.dtype
    x = jnp.reshape(batch, (-1, state.mean.shape[-1])).astype(dtype)
    n_b = jnp.asarray(x.shape[0], dtype)
    sum_b = jnp.sum(x, axis=0)
    if axis_name is not None:
        n_b = jax.lax.psum(n_b, axis_name)
        sum_b = jax.lax.psum(sum_b, axis_name)
    mean_b = sum_b / n_b
    m2_b = jnp.sum((x - mean_b) ** 2, axis=0)
    if axis_name is not None:
        m2_b = jax.lax.psum(m2_b, axis_name)
    n_a = state.count
    n = n_a + n_b
    delta = mean_b - state.mean
    mean = state.mean + delta * (n_b / n)
    summed_var = state.summed_var + m2_b + delta**2 * (n_a * n_b / n)
    std = jnp.clip(jnp.sqrt(jnp.maximum(summed_var, 0.0) / n + std_eps), std_min, std_max)
    return NormaliserState(count=n, mean=mean, summed_var=summed_var, std=std)


def normalise(state: NormaliserState, obs: jax.Array, clip: float | None = None) -> jax.Array:
    """``(obs - mean) / std``, then clipped to [-clip, clip] if ``clip`` is given."""
    x = (obs - state.mean.astype(obs.dtype)) / state.std.astype(obs.dtype)
    if clip is not None and math.isfinite(clip):
        x = jnp.clip(x, -clip, clip)
    return x


# -------------------------------------------------------- snapshots


@struct.dataclass
class PolicySnapshot:
    """Everything a deterministic controller needs.

    params: ``{'layers': MLP, 'log_std': [A] (optional)}``; the deterministic
    action is ``transform(MLP(normalise(obs))[..., :action_size])`` with
    transform ``'clip'`` (clip to [-1, 1]; TRPO), ``'tanh'`` (Brax PPO's
    tanh-normal, whose MLP outputs [loc, scale]) or ``'expected_clip'``
    (TRPO: the mean of the clipped Gaussian, which needs ``log_std``).
    """

    params: Any
    normaliser: NormaliserState
    action_size: int = struct.field(pytree_node=False, default=1)
    activation: str = struct.field(pytree_node=False, default="relu")
    action_transform: str = struct.field(pytree_node=False, default="clip")
    obs_clip: float = struct.field(pytree_node=False, default=math.inf)

    def __post_init__(self):
        validate.choice("activation", self.activation, tuple(ACTIVATIONS))
        validate.choice("action_transform", self.action_transform, ACTION_TRANSFORMS)
        validate.integer("action_size", self.action_size, 1)
        if self.action_transform == "expected_clip" and self.params.get("log_std") is None:
            raise ValueError("action_transform: 'expected_clip' needs the policy's log_std")

    @property
    def obs_size(self) -> int:
        return int(self.params["layers"][0]["w"].shape[0])

    def meta(self) -> dict:
        """Static fields as a plain dict (used by export and checkpoints)."""
        return {
            "action_size": self.action_size,
            "activation": self.activation,
            "action_transform": self.action_transform,
            "obs_clip": float(self.obs_clip),
        }


def _head(snapshot: PolicySnapshot, obs: jax.Array) -> jax.Array:
    """The MLP's first ``action_size`` outputs (TRPO: the Gaussian's mean) for raw observations."""
    clip = snapshot.obs_clip if math.isfinite(snapshot.obs_clip) else None
    x = normalise(snapshot.normaliser, obs, clip)
    return mlp_apply(snapshot.params["layers"], x, snapshot.activation)[..., : snapshot.action_size]


def deterministic_action(snapshot: PolicySnapshot, obs: jax.Array) -> jax.Array:
    """Deterministic action [..., A] in [-1, 1] for raw observations [..., O]."""
    out = _head(snapshot, obs)
    if snapshot.action_transform == "tanh":
        return jnp.tanh(out)
    if snapshot.action_transform == "expected_clip":
        return expected_clip(out, jnp.exp(snapshot.params["log_std"]).astype(out.dtype))
    return jnp.clip(out, -1.0, 1.0)


def expected_clip(mean: jax.Array, std: jax.Array) -> jax.Array:
    """E[clip(mean + std * noise, -1, 1)], noise ~ N(0, 1): the action a TRPO policy applies on
    average while training (its sampled actions are clipped).

    Why: with position targets the servo low-passes the sampled target toward this mean, which
    differs from ``clip(mean)`` where the mean is within a few std of a bound. On the CPU-trained
    TRPO R14 policies of docs/train.md it beat ``clip(mean)`` on three of four, and the sampled
    policy itself was better on two: a rule to compare, not a fix. Closed form of the clipped normal's mean, with ``a = (-1 - m) / s``, ``b = (1 - m) / s``:
    ``m (Phi(b) - Phi(a)) + s (phi(a) - phi(b)) - Phi(a) + 1 - Phi(b)`` (flexjax.rl.export has the
    numpy twin).
    """
    from jax.scipy.stats import norm

    a, b = (-1.0 - mean) / std, (1.0 - mean) / std
    lo, hi = norm.cdf(a), norm.cdf(b)
    return mean * (hi - lo) + std * (norm.pdf(a) - norm.pdf(b)) - lo + (1.0 - hi)


def require_clipped_gaussian(snapshot: PolicySnapshot, rule: str) -> None:
    """Refuse ``rule`` (an action rule that needs the policy's noise) for anything but TRPO's clipped Gaussian."""
    if snapshot.action_transform not in ("clip", "expected_clip") or snapshot.params.get("log_std") is None:
        raise ValueError(f"action_rule: {rule!r} needs a clipped-Gaussian policy with its log_std (TRPO), got "
                         f"action_transform={snapshot.action_transform!r}"
                         + ("" if snapshot.params.get("log_std") is not None else " without log_std"))


def with_action_rule(snapshot: PolicySnapshot, rule: str) -> PolicySnapshot:
    """The snapshot whose deterministic action follows ``rule``: ``'mean'`` (as trained: clip or
    tanh of the mean) or ``'expected'`` (a TRPO policy's expected clipped action)."""
    validate.choice("action_rule", rule, tuple(ACTION_RULES))
    if ACTION_RULES[rule] is None or snapshot.action_transform == ACTION_RULES[rule]:
        return snapshot
    require_clipped_gaussian(snapshot, rule)
    return snapshot.replace(action_transform=ACTION_RULES[rule])


def sampled_action(snapshot: PolicySnapshot, obs: jax.Array, key: jax.Array) -> jax.Array:
    """A TRPO policy's training-time action, ``clip(mean + std * noise, -1, 1)``, [..., A]."""
    require_clipped_gaussian(snapshot, "sampled")
    mean = _head(snapshot, obs)
    noise = jax.random.normal(key, mean.shape, mean.dtype)
    return jnp.clip(mean + jnp.exp(snapshot.params["log_std"]).astype(mean.dtype) * noise, -1.0, 1.0)


def policy_params_to_numpy(params: dict) -> dict[str, np.ndarray]:
    """Flat numpy dict ``{'w0', 'b0', 'w1', ..., 'log_std'?}`` of policy params.

    Accepts the policy layout above or a bare MLP layer list.
    """
    layers = params["layers"] if isinstance(params, dict) else params
    out: dict[str, np.ndarray] = {}
    for i, layer in enumerate(layers):
        out[f"w{i}"] = np.asarray(jax.device_get(layer["w"]))
        out[f"b{i}"] = np.asarray(jax.device_get(layer["b"]))
    if isinstance(params, dict) and params.get("log_std") is not None:
        out["log_std"] = np.asarray(jax.device_get(params["log_std"]))
    return out


@dataclasses.dataclass(frozen=True)
class NetworkConfig:
    """Sizes of the default networks (the published TRPO: 2 x 200 ReLU)."""

    policy_hidden: tuple[int, ...] = (200, 200)
    value_hidden: tuple[int, ...] = (200, 200)
    activation: str = "relu"
    init_log_std: float = 0.0
    policy_output_scale: float = 0.01

    def __post_init__(self):
        for name in ("policy_hidden", "value_hidden"):
            for i, n in enumerate(getattr(self, name)):
                validate.integer(f"{name}[{i}]", n, 1)
        validate.choice("activation", self.activation, tuple(ACTIVATIONS))
        validate.in_range("init_log_std", self.init_log_std, -20.0, 5.0)
        validate.positive("policy_output_scale", self.policy_output_scale)
