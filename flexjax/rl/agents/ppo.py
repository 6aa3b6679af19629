"""Brax PPO on flexjax envs, returning the same policy format as TRPO.

:func:`train_ppo` calls, with :func:`flexjax.rl.agents.brax_compat.patched` for the call only,
``brax.training.agents.ppo.train.train`` with a :class:`PPOConfig`. Any env
with the Brax interface works (``reset``, ``step``, ``observation_size``,
``action_size``, a State with ``pipeline_state, obs, reward, done, metrics,
info``); Brax wraps it in its Vmap / Episode / AutoReset wrappers.

Brax's policy is a tanh-squashed Gaussian: the MLP outputs [loc, scale] and the
deterministic action is ``tanh(loc)``. The returned
:class:`~flexjax.rl.agents.networks.PolicySnapshot` has the brax MLP as
``{'layers': [{'w', 'b'}, ...]}``, ``action_transform='tanh'`` and the Welford
normaliser's mean / std, so :func:`flexjax.rl.export.export_policy` works the same
way for PPO and TRPO policies.
"""

from __future__ import annotations

import dataclasses
import functools
import math
from typing import Any, Callable

import jax.numpy as jnp

from flexjax._util import validate
from flexjax.rl.options import PPO_PRESETS
from flexjax.rl.agents import networks as nets


DISTRIBUTIONS = ("tanh_normal", "normal")
MAX_LEARNING_RATE = 1.0  # as TRPO's value_lr (flexjax.rl.agents.trpo)
MAX_REWARD_SCALING = 1e3


@dataclasses.dataclass(frozen=True)
class PPOConfig:
    """Arguments of brax's ``ppo.train`` (names as there)."""

    num_envs: int = 1024
    episode_length: int = 500
    unroll_length: int = 20
    batch_size: int = 256
    num_minibatches: int = 32
    num_updates_per_batch: int = 4
    learning_rate: float = 3e-4
    entropy_cost: float = 1e-2
    discounting: float = 0.995
    gae_lambda: float = 0.95
    clipping_epsilon: float = 0.2
    reward_scaling: float = 1.0
    normalize_observations: bool = True
    max_grad_norm: float | None = 1.0
    action_repeat: int = 1
    num_evals: int = 10
    num_eval_envs: int = 128
    deterministic_eval: bool = True
    policy_hidden: tuple[int, ...] = (200, 200)
    value_hidden: tuple[int, ...] = (200, 200)
    activation: str = "relu"
    # brax's action distribution: "tanh_normal" (its default: the MLP outputs loc and a state-dependent
    # scale, the sample squashed by tanh) or "normal" (a learned log-std per action, state-independent
    # as TRPO's; the env clips the sample to [-1, 1])
    distribution: str = "tanh_normal"
    # |normalised observation| limit (TRPO's default is 5); inf: none (brax's own behaviour)
    obs_clip: float = math.inf
    # not brax's: True starts every episode from a fresh reset (new target, arm, noise;
    # flexjax.rl.agents.brax_wrappers); False is brax's auto-reset, which replays each env's first one
    fresh_resets: bool = True

    def __post_init__(self):
        for f in ("num_envs", "episode_length", "unroll_length", "batch_size", "num_minibatches",
                  "num_updates_per_batch", "action_repeat", "num_evals", "num_eval_envs"):
            validate.integer(f, getattr(self, f), 1)
        validate.in_range("learning_rate", self.learning_rate, 0.0, MAX_LEARNING_RATE, lo_open=True)
        validate.nonnegative("entropy_cost", self.entropy_cost)
        validate.in_range("discounting", self.discounting, 0.0, 1.0)
        validate.in_range("gae_lambda", self.gae_lambda, 0.0, 1.0)
        validate.positive("clipping_epsilon", self.clipping_epsilon)
        validate.in_range("reward_scaling", self.reward_scaling, 0.0, MAX_REWARD_SCALING, lo_open=True)
        if self.max_grad_norm is not None:
            validate.positive("max_grad_norm", self.max_grad_norm)
        nets.NetworkConfig(self.policy_hidden, self.value_hidden, self.activation)
        validate.boolean("fresh_resets", self.fresh_resets)
        validate.choice("distribution", self.distribution, DISTRIBUTIONS)
        if self.obs_clip != math.inf:
            validate.positive("obs_clip", self.obs_clip)
        if (self.batch_size * self.num_minibatches) % self.num_envs:
            raise ValueError(
                f"batch_size * num_minibatches: must be divisible by num_envs={self.num_envs}, "
                f"got {self.batch_size} * {self.num_minibatches}"
            )


def env_steps_per_training_step(config: PPOConfig) -> int:
    """Env steps of one brax training step (one SGD pass).

    ``batch_size * unroll_length * num_minibatches * action_repeat``."""
    return config.batch_size * config.unroll_length * config.num_minibatches * config.action_repeat


def training_epochs(config: PPOConfig) -> int:
    """Brax's training epochs: one after each evaluation but the initial one, ``max(num_evals - 1, 1)``."""
    return max(config.num_evals - 1, 1)


def brax_timesteps(config: PPOConfig, num_timesteps: int) -> int:
    """The env steps brax's ``ppo.train`` takes for ``num_timesteps``.

    Brax trains in whole training steps (:func:`env_steps_per_training_step`),
    the same number in each of its :func:`training_epochs`, rounding up: at
    least one training step per epoch, however small ``num_timesteps`` is."""
    per_step, epochs = env_steps_per_training_step(config), training_epochs(config)
    return epochs * math.ceil(num_timesteps / (epochs * per_step)) * per_step


def default_config() -> PPOConfig:
    return PPOConfig()


PRESETS: dict[str, PPOConfig] = {
    # the two-link reach-and-settle task on a GPU: 500-step episodes of 2 ms
    "reach": PPOConfig(),
    # decisions every 10 steps (50 Hz): per-step exploration noise is filtered away by the arm's
    # ~2 Hz drive mode; held for 20 ms it moves the arm. Better than reach on a CPU with
    # --action-mode target_position (docs/train.md has the comparison)
    "reach_rep10": PPOConfig(action_repeat=10, discounting=0.95, unroll_length=10, num_updates_per_batch=8),
    # reach_rep10 with whole-episode unrolls (50 decisions, no bootstrapped value inside an episode) and
    # one unroll of every env per SGD pass (64 envs: 32k env steps, TRPO's update size; flexjax train
    # keeps that for other --num-envs). On a CPU: 0.200 / 0.197 m vs 0.218 / 0.251 m (seeds 0 / 1, docs/train.md)
    "reach_episode": PPOConfig(num_envs=64, action_repeat=10, discounting=0.95, unroll_length=50, batch_size=16,
                               num_minibatches=4, num_updates_per_batch=8),
    # a laptop-CPU smoke run
    "cpu_small": PPOConfig(num_envs=32, unroll_length=10, batch_size=32, num_minibatches=4,
                           num_updates_per_batch=2, num_evals=2, num_eval_envs=16,
                           policy_hidden=(64, 64), value_hidden=(64, 64)),
}
assert tuple(PRESETS) == PPO_PRESETS, "flexjax.rl.options.PPO_PRESETS names the presets"


def preset(name: str) -> PPOConfig:
    """A named :class:`PPOConfig` from :data:`PRESETS`."""
    validate.choice("preset", name, tuple(PRESETS))
    return PRESETS[name]


_LINEN_ACTIVATIONS = {"relu": "relu", "tanh": "tanh", "swish": "swish", "silu": "silu", "elu": "elu"}


def make_networks(config: PPOConfig, obs_size: int, action_size: int, preprocess_observations_fn):
    """Brax's PPO networks for ``config`` (sizes, activation, action distribution, observation clip)."""
    from brax.training.agents.ppo import networks as ppo_networks
    from flax import linen

    def clipped(obs, stats):  # brax's normaliser, then TRPO's clip
        return jnp.clip(preprocess_observations_fn(obs, stats), -config.obs_clip, config.obs_clip)

    preprocess = clipped if math.isfinite(config.obs_clip) else preprocess_observations_fn

    # "log": the state-independent std is exp(a learned parameter), so it stays positive
    std = {"noise_std_type": "log"} if config.distribution == "normal" else {}
    return ppo_networks.make_ppo_networks(
        obs_size, action_size, preprocess_observations_fn=preprocess,
        policy_hidden_layer_sizes=config.policy_hidden, value_hidden_layer_sizes=config.value_hidden,
        activation=getattr(linen, _LINEN_ACTIVATIONS[config.activation]), distribution_type=config.distribution,
        **std)


def _dense(layer: dict) -> dict:
    return {"w": jnp.asarray(layer["kernel"]), "b": jnp.asarray(layer["bias"])}


def _hidden_layers(dense: dict) -> list[dict]:
    names = sorted((k for k in dense if k.startswith("hidden_")), key=lambda k: int(k.split("_")[1]))
    return [_dense(dense[k]) for k in names]


def brax_params_to_snapshot(params: tuple, action_size: int, config: PPOConfig) -> nets.PolicySnapshot:
    """Convert brax PPO ``(normaliser, policy, value)`` params of ``config``'s networks to a PolicySnapshot.

    ``tanh_normal``: one MLP of ``hidden_<i>`` layers whose output is [loc, scale], action
    ``tanh(loc)``. ``normal``: an ``MLP_0`` trunk, a ``Dense_0`` loc head and ``std_logparam``,
    action ``clip(loc)`` (the snapshot keeps the log-std, as TRPO's does)."""
    normaliser, policy, _ = params
    dense = policy["params"]
    if config.distribution == "tanh_normal":
        layers = _hidden_layers(dense)
        if len(layers) != len(dense):
            raise ValueError(f"policy params: expected only hidden_<i> Dense layers (tanh-normal MLP), got {list(dense)}")
        snap_params, transform = {"layers": layers}, "tanh"
    else:
        if set(dense) != {"MLP_0", "Dense_0", "std_logparam"}:
            raise ValueError(f"policy params: expected MLP_0, Dense_0 and std_logparam (normal), got {list(dense)}")
        layers = _hidden_layers(dense["MLP_0"]) + [_dense(dense["Dense_0"])]
        snap_params = {"layers": layers, "log_std": jnp.asarray(dense["std_logparam"]["log_value"])}
        transform = "clip"
    mean = jnp.asarray(normaliser.mean)
    std = jnp.asarray(normaliser.std)
    norm = nets.NormaliserState(count=jnp.zeros((), mean.dtype), mean=mean,
                                summed_var=jnp.asarray(normaliser.summed_variance), std=std)
    return nets.PolicySnapshot(params=snap_params, normaliser=norm, action_size=action_size,
                               activation=config.activation, action_transform=transform, obs_clip=config.obs_clip)


class _StopTraining(Exception):
    """Raised from brax's progress callback to end training early (``stop_fn``)."""


def train_ppo(
    env,
    config: PPOConfig | None = None,
    num_timesteps: int = 10_000_000,
    seed: int = 0,
    progress_fn: Callable[[dict], None] | None = None,
    eval_env=None,
    return_brax: bool = False,
    policy_params_fn: Callable[[int, Any, tuple], None] | None = None,
    restore_params: tuple | None = None,
    stop_fn: Callable[[dict], bool] | None = None,
):
    """Train with Brax PPO. Returns ``(snapshot, metrics)``.

    ``progress_fn`` gets a dict with ``steps`` and brax's metrics
    (``eval/episode_reward``, ``training/sps``, ...). With ``return_brax`` the
    result is ``(snapshot, metrics, make_policy, brax_params)`` (brax's own
    inference factory and raw params).

    ``policy_params_fn(step, make_policy, params)`` is brax's hook, called with
    the raw ``(normaliser, policy, value)`` params once before training and
    after every training epoch (``num_evals - 1`` epochs); use it for periodic
    checkpoints. ``restore_params`` (that same tuple) warm-starts the
    normaliser, policy and value networks; brax 0.14.2 restores neither the
    optimizer state nor the step counter, so a resumed run is a warm start,
    not a bit-identical continuation.

    ``stop_fn(progress_row)`` returning True ends training after that
    evaluation (e.g. a wall-clock budget); the result is then the params of
    that epoch and ``metrics['stopped_early']`` is True.
    """
    from flexjax._util.mjx_import import import_mjx

    import_mjx()  # before brax (see flexjax._util.mjx_import)
    from brax.training.agents.ppo import train as ppo_train

    from flexjax.rl.agents import brax_compat

    config = config or default_config()
    validate.integer("num_timesteps", num_timesteps, 1)
    validate.integer("seed", seed, 0)

    def network_factory(obs_size, action_size, preprocess_observations_fn):
        return make_networks(config, obs_size, action_size, preprocess_observations_fn)

    history: list[dict] = []
    latest: dict[str, Any] = {}  # the newest epoch's (make_policy, params), for an early stop

    def _params_hook(step, make_policy, params):
        latest.update(make_policy=make_policy, params=params)
        if policy_params_fn is not None:
            policy_params_fn(step, make_policy, params)

    def _progress(step, metrics):
        m = {"steps": int(step)}
        for k, v in metrics.items():
            try:
                m[k] = float(v)
            except (TypeError, ValueError):
                pass
        history.append(m)
        if progress_fn is not None:
            progress_fn(m)
        # brax calls the params hook before this, except for its initial eval at step 0
        if stop_fn is not None and step > 0 and stop_fn(m):
            raise _StopTraining

    kwargs: dict[str, Any] = dict(
        num_envs=config.num_envs, episode_length=config.episode_length, unroll_length=config.unroll_length,
        batch_size=config.batch_size, num_minibatches=config.num_minibatches,
        num_updates_per_batch=config.num_updates_per_batch, learning_rate=config.learning_rate,
        entropy_cost=config.entropy_cost, discounting=config.discounting, gae_lambda=config.gae_lambda,
        clipping_epsilon=config.clipping_epsilon, reward_scaling=config.reward_scaling,
        normalize_observations=config.normalize_observations, max_grad_norm=config.max_grad_norm,
        action_repeat=config.action_repeat, num_evals=config.num_evals, num_eval_envs=config.num_eval_envs,
        deterministic_eval=config.deterministic_eval, network_factory=network_factory, seed=seed,
        progress_fn=_progress, policy_params_fn=_params_hook,
    )
    from flexjax.rl.agents import brax_wrappers

    # always flexjax's wrap: it keeps the env's time-limit truncation (brax's own loses it)
    kwargs["wrap_env_fn"] = functools.partial(brax_wrappers.wrap, fresh_resets=config.fresh_resets)
    if eval_env is not None:
        kwargs["eval_env"] = eval_env
    if restore_params is not None:
        kwargs["restore_params"] = restore_params
    stopped = False
    try:
        with brax_compat.patched():  # brax 0.14.2 on current JAX, for this call only
            make_policy, params, _ = ppo_train.train(environment=env, num_timesteps=num_timesteps, **kwargs)
    except _StopTraining:
        stopped = True
        make_policy, params = latest["make_policy"], latest["params"]
    snapshot = brax_params_to_snapshot(params, int(env.action_size), config)
    metrics = dict(history[-1]) if history else {}
    metrics["stopped_early"] = stopped
    metrics["history"] = history
    if return_brax:
        return snapshot, metrics, make_policy, params
    return snapshot, metrics
