"""Trust Region Policy Optimization (Schulman et al. 2015) in JAX.

One training iteration (rollout of ``num_envs x unroll_length`` steps, GAE,
natural-gradient step with conjugate gradient and a backtracking line search,
value regression by Adam) is a single jit-compiled function; envs are vmapped
and the rollout is a ``lax.scan``. The defaults are the published trainer's
(the ChainerRL/PFRL TRPO the reach-and-settle study used): update interval 5000
steps, CG 20 iterations with damping 0.1, discount 0.995, GAE lambda 0.97,
5 value epochs of minibatch 64 with Adam (lr 1e-3), entropy coefficient 0,
10 backtracking steps of ratio 0.5, max KL 0.01, a Gaussian policy with a
state-independent log-std and 2 x 200 ReLU hidden layers.

Design choices
--------------
- Actions: the policy mean is unbounded; the sampled action is clipped to
  [-1, 1] before ``env.step`` and the log-probability is that of the
  *unclipped* Gaussian sample (as published TRPO did).
- Episodes: an env returning ``done`` is reset with a fresh key on the next
  step (own auto-reset, so each episode draws a new target; the reset is
  computed for every env each step and selected with ``where``, which costs one
  ``env.reset`` per step under ``vmap``). When
  ``state.info['truncation']`` is 1 (time limit), the value of the true final
  observation is bootstrapped into the reward (``r += gamma * V(s_T)``).
- Normaliser: updated with the rollout's observations before the update. The
  policy step (pi_old, surrogate ratio, KL) sees the observations as the
  rollout normalised them, so pi_old is the policy that drew the actions; the
  value function is fitted on the updated statistics.
- Multi-device: with ``num_devices > 1`` the iteration is ``pmap``-ed over
  local devices, each with ``num_envs / num_devices`` envs; every reduction
  (normaliser statistics, advantage moments, gradients, Fisher-vector
  products, KL, value gradients) is averaged with ``lax.pmean``, so the
  parameters stay replicated. With one device it is a plain ``jit``.
"""

from __future__ import annotations

import dataclasses
import math
import os
import time
from typing import Any, Callable, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import optax
from flax import struct
from jax.flatten_util import ravel_pytree

from flexjax._util import validate, xla_flags
from flexjax.rl.agents import checkpoint as ckpt
from flexjax.rl.agents import networks as nets

_AXIS = "devices"
# sensible upper limits of the step sizes (Adam's learning rate is a step in parameter space; rewards of
# O(1) per step scaled beyond 1e3 overflow the value targets of a 500-step episode in float32)
MAX_LEARNING_RATE = 1.0
MAX_REWARD_SCALING = 1e3
# what each update checks for NaN / inf, in this order (metric keys of the iteration)
FINITE_CHECKS = (("value_loss", "value loss"), ("grad_norm", "policy gradient norm"),
                 ("surrogate_improvement", "surrogate objective"), ("kl", "KL divergence"),
                 ("policy_params_finite", "policy parameters"), ("value_params_finite", "value parameters"))


# ---------------------------------------------------------------- config


@dataclasses.dataclass(frozen=True)
class TRPOConfig:
    """TRPO hyper-parameters (defaults: the published trainer)."""

    num_envs: int = 10
    unroll_length: int = 500  # num_envs * unroll_length = update interval (5000)
    discount: float = 0.995
    gae_lambda: float = 0.97
    max_kl: float = 0.01
    cg_iters: int = 20
    cg_damping: float = 0.1
    cg_residual_tol: float = 1e-10
    max_backtracks: int = 10
    backtrack_ratio: float = 0.5
    entropy_coef: float = 0.0
    value_epochs: int = 5
    value_batch_size: int = 64
    value_lr: float = 1e-3
    policy_hidden: tuple[int, ...] = (200, 200)
    value_hidden: tuple[int, ...] = (200, 200)
    activation: str = "relu"
    init_log_std: float = 0.0
    normalize_observations: bool = True
    obs_clip: float = 5.0  # |normalised obs| limit; math.inf for none
    standardize_advantages: bool = True
    reward_scaling: float = 1.0
    bootstrap_on_truncation: bool = True
    checkpoint_every: int = 10  # iterations
    keep_checkpoints: int = 3
    num_devices: int | None = None  # None: jax.local_device_count()

    def __post_init__(self):
        validate.integer("num_envs", self.num_envs, 1)
        validate.integer("unroll_length", self.unroll_length, 1)
        validate.in_range("discount", self.discount, 0.0, 1.0)
        validate.in_range("gae_lambda", self.gae_lambda, 0.0, 1.0)
        validate.positive("max_kl", self.max_kl)
        validate.integer("cg_iters", self.cg_iters, 1)
        validate.nonnegative("cg_damping", self.cg_damping)
        validate.nonnegative("cg_residual_tol", self.cg_residual_tol)
        validate.integer("max_backtracks", self.max_backtracks, 0)
        validate.in_range("backtrack_ratio", self.backtrack_ratio, 0.0, 1.0, lo_open=True, hi_open=True)
        validate.nonnegative("entropy_coef", self.entropy_coef)
        validate.integer("value_epochs", self.value_epochs, 0)
        validate.integer("value_batch_size", self.value_batch_size, 1)
        validate.in_range("value_lr", self.value_lr, 0.0, MAX_LEARNING_RATE, lo_open=True)
        nets.NetworkConfig(self.policy_hidden, self.value_hidden, self.activation, self.init_log_std)
        if not (self.obs_clip == math.inf):
            validate.positive("obs_clip", self.obs_clip)
        validate.in_range("reward_scaling", self.reward_scaling, 0.0, MAX_REWARD_SCALING, lo_open=True)
        validate.integer("checkpoint_every", self.checkpoint_every, 1)
        validate.integer("keep_checkpoints", self.keep_checkpoints, 1)
        if self.num_devices is not None:
            validate.integer("num_devices", self.num_devices, 1)
        if self.value_batch_size > self.batch_size:
            raise ValueError(
                f"value_batch_size: must be <= num_envs * unroll_length = {self.batch_size}, "
                f"got {self.value_batch_size}"
            )

    @property
    def batch_size(self) -> int:
        """Env steps per iteration (the published 'update interval')."""
        return self.num_envs * self.unroll_length


def default_config() -> TRPOConfig:
    return TRPOConfig()


# ------------------------------------------------------- components


def _pmean(x, axis_name):
    return x if axis_name is None else jax.lax.pmean(x, axis_name)


def gae(rewards, values, dones, bootstrap, discount: float, lam: float):
    """Generalised advantage estimation.

    rewards, values, dones: [T, ...] (``values[t] = V(s_t)``, ``dones[t] = 1``
    when the episode ended after step t); bootstrap: [...] ``V(s_T)``.
    Returns advantages [T, ...]; value targets are ``advantages + values``.
    """
    next_values = jnp.concatenate([values[1:], bootstrap[None]], axis=0)
    not_done = 1.0 - dones
    deltas = rewards + discount * not_done * next_values - values

    def body(carry, x):
        delta, nd = x
        carry = delta + discount * lam * nd * carry
        return carry, carry

    _, adv = jax.lax.scan(body, jnp.zeros_like(bootstrap), (deltas, not_done), reverse=True)
    return adv


def fisher_vector_product(kl_fn: Callable, params: Any, v: Any) -> Any:
    """F v, with F the Hessian of ``kl_fn`` at ``params`` (forward-over-reverse).

    ``kl_fn(p)`` is the mean KL(pi_old || pi_p) with pi_old held fixed at
    ``params``; its Hessian there is the Fisher information matrix. ``params``
    and ``v`` are pytrees of the same structure (or flat vectors).
    """
    return jax.jvp(jax.grad(kl_fn), (params,), (v,))[1]


def conjugate_gradient(Avp: Callable, b: jax.Array, iters: int, damping: float = 0.0,
                       residual_tol: float = 1e-10) -> jax.Array:
    """Approximately solve ``(A + damping I) x = b`` by at most ``iters`` CG steps.

    Stops early when the squared residual falls below ``residual_tol``.
    """

    def matvec(p):
        return Avp(p) + damping * p

    def cond(c):
        i, _, _, _, rr = c
        return (i < iters) & (rr > residual_tol)

    def body(c):
        i, x, r, p, rr = c
        Ap = matvec(p)
        alpha = rr / jnp.vdot(p, Ap)
        x = x + alpha * p
        r = r - alpha * Ap
        rr_new = jnp.vdot(r, r)
        p = r + (rr_new / rr) * p
        return i + 1, x, r, p, rr_new

    x0 = jnp.zeros_like(b)
    init = (jnp.array(0), x0, b, b, jnp.vdot(b, b))
    return jax.lax.while_loop(cond, body, init)[1]


class LineSearchResult(NamedTuple):
    params: jax.Array  # accepted flat params (the old ones if rejected)
    accepted: jax.Array  # bool
    step_fraction: jax.Array  # backtrack_ratio ** k of the accepted step, 0 if rejected
    kl: jax.Array  # KL at the returned params
    improvement: jax.Array  # surrogate(returned) - surrogate(old)


def line_search(surrogate_fn: Callable, kl_fn: Callable, params: jax.Array, full_step: jax.Array,
                max_kl: float, max_backtracks: int = 10, backtrack_ratio: float = 0.5) -> LineSearchResult:
    """Backtracking line search along ``full_step`` from flat ``params``.

    Tries ``params + ratio**k * full_step`` for k = 0..max_backtracks and
    accepts the first that is finite, has ``kl_fn <= max_kl`` and strictly
    improves ``surrogate_fn`` (to be maximised). If none does, returns
    ``params`` unchanged with ``accepted = False``.
    """
    f0 = surrogate_fn(params)

    def evaluate(k):
        frac = backtrack_ratio ** k.astype(params.dtype)
        new = params + frac * full_step
        f, kl = surrogate_fn(new), kl_fn(new)
        ok = jnp.isfinite(f) & jnp.isfinite(kl) & (kl <= max_kl) & (f > f0)
        return ok, frac, f, kl

    def cond(c):
        k, ok = c[0], c[1]
        return (~ok) & (k <= max_backtracks)

    def body(c):
        k = c[0]
        ok, frac, f, kl = evaluate(k)
        return k + 1, ok, frac, f, kl

    zero = jnp.zeros((), params.dtype)
    k, ok, frac, f, kl = jax.lax.while_loop(cond, body, (jnp.array(0), jnp.array(False), zero, f0, zero))
    new_params = jnp.where(ok, params + frac * full_step, params)
    return LineSearchResult(
        params=new_params,
        accepted=ok,
        step_fraction=jnp.where(ok, frac, zero),
        kl=jnp.where(ok, kl, zero),
        improvement=jnp.where(ok, f - f0, zero),
    )


def natural_gradient_step(surrogate_fn, kl_fn, flat_params, config: TRPOConfig, axis_name=None):
    """Compute the TRPO step from flat ``flat_params`` and line-search it.

    ``surrogate_fn`` and ``kl_fn`` are per-device means (averaged here with
    ``pmean`` when ``axis_name`` is set). Returns (LineSearchResult, grad_norm).
    """
    g = _pmean(jax.grad(surrogate_fn)(flat_params), axis_name)

    def fvp(v):
        return _pmean(fisher_vector_product(kl_fn, flat_params, v), axis_name)

    s = conjugate_gradient(fvp, g, config.cg_iters, config.cg_damping, config.cg_residual_tol)
    shs = jnp.vdot(s, fvp(s) + config.cg_damping * s)
    scale = jnp.sqrt(2.0 * config.max_kl / jnp.maximum(shs, 1e-30))
    full_step = scale * s
    result = line_search(
        lambda p: _pmean(surrogate_fn(p), axis_name),
        lambda p: _pmean(kl_fn(p), axis_name),
        flat_params, full_step, config.max_kl, config.max_backtracks, config.backtrack_ratio,
    )
    return result, jnp.linalg.norm(g)


def value_update(value_params, opt_state, optimizer, obs_n, targets, key, config: TRPOConfig,
                 axis_name=None):
    """``value_epochs`` passes of Adam over shuffled minibatches of (obs_n [N, O], targets [N]).

    Each device uses minibatches of ``value_batch_size / num_devices`` samples;
    a trailing remainder of the shuffled data is dropped each epoch.
    Returns (value_params, opt_state, mean loss).
    """
    n = obs_n.shape[0]
    n_dev = 1 if axis_name is None else jax.lax.psum(1, axis_name)
    mb = max(1, config.value_batch_size // n_dev)
    num_mb = max(1, n // mb)

    def loss_fn(p, o, t):
        return jnp.mean((nets.value_apply(p, o, config.activation) - t) ** 2)

    def minibatch(carry, idx):
        p, s = carry
        loss, grads = jax.value_and_grad(loss_fn)(p, obs_n[idx], targets[idx])
        grads = _pmean(grads, axis_name)
        updates, s = optimizer.update(grads, s, p)
        return (optax.apply_updates(p, updates), s), loss

    def epoch(carry, k):
        perm = jax.random.permutation(k, n)[: num_mb * mb].reshape(num_mb, mb)
        carry, losses = jax.lax.scan(minibatch, carry, perm)
        return carry, jnp.mean(losses)

    if config.value_epochs == 0:
        return value_params, opt_state, jnp.zeros(())
    keys = jax.random.split(key, config.value_epochs)
    (value_params, opt_state), losses = jax.lax.scan(epoch, (value_params, opt_state), keys)
    return value_params, opt_state, _pmean(jnp.mean(losses), axis_name)


# ----------------------------------------------------- training state


@struct.dataclass
class TrainState:
    policy_params: Any
    value_params: Any
    value_opt_state: Any
    normaliser: nets.NormaliserState
    env_state: Any
    episode_return: jax.Array  # [B] running return of the current episodes
    episode_length: jax.Array  # [B]
    key: jax.Array  # raw uint32 PRNG key
    iteration: jax.Array  # [] int32


def _value_optimizer(config: TRPOConfig):
    return optax.adam(config.value_lr)


def init_train_state(env, config: TRPOConfig, key: jax.Array, num_envs: int | None = None,
                     dtype=None) -> TrainState:
    """Fresh training state for ``num_envs`` envs (default ``config.num_envs``)."""
    num_envs = config.num_envs if num_envs is None else num_envs
    key_policy, key_value, key_env, key_run = jax.random.split(key, 4)
    obs_size, act_size = int(env.observation_size), int(env.action_size)
    policy = nets.init_policy(key_policy, obs_size, act_size, config.policy_hidden, config.init_log_std,
                              dtype=dtype)
    value = nets.init_value(key_value, obs_size, config.value_hidden, dtype=dtype)
    env_state = jax.vmap(env.reset)(jax.random.split(key_env, num_envs))
    rdtype = jnp.asarray(env_state.reward).dtype
    return TrainState(
        policy_params=policy,
        value_params=value,
        value_opt_state=_value_optimizer(config).init(value),
        normaliser=nets.normaliser_init(obs_size, dtype=policy["log_std"].dtype),
        env_state=env_state,
        episode_return=jnp.zeros((num_envs,), rdtype),
        episode_length=jnp.zeros((num_envs,), jnp.int32),
        key=key_run,
        iteration=jnp.zeros((), jnp.int32),
    )


def make_iteration(env, config: TRPOConfig, axis_name: str | None = None) -> Callable:
    """The pure function ``TrainState -> (TrainState, metrics)`` of one TRPO iteration.

    Not jitted; wrap it in ``jax.jit`` (one device) or ``jax.pmap`` with
    ``axis_name`` (several devices, states stacked along a leading axis).
    """
    act = config.activation
    obs_clip = config.obs_clip if math.isfinite(config.obs_clip) else None
    optimizer = _value_optimizer(config)
    v_reset = jax.vmap(env.reset)
    v_step = jax.vmap(env.step)

    def rollout(ts: TrainState, key):
        policy, norm = ts.policy_params, ts.normaliser

        def step(carry, k):
            env_state, ep_ret, ep_len = carry
            k_act, k_reset = jax.random.split(k)
            obs = env_state.obs
            mean, log_std = nets.policy_apply(policy, nets.normalise(norm, obs, obs_clip), act)
            raw = mean + jnp.exp(log_std) * jax.random.normal(k_act, mean.shape, mean.dtype)
            nxt = v_step(env_state, jnp.clip(raw, -1.0, 1.0))
            reward = nxt.reward.astype(ep_ret.dtype)
            done = nxt.done.astype(ep_ret.dtype)
            trunc = jnp.asarray(nxt.info.get("truncation", jnp.zeros_like(done))).astype(done.dtype) * done
            ep_ret = ep_ret + reward
            ep_len = ep_len + 1
            out = dict(obs=obs, action=raw, reward=reward, done=done, trunc=trunc, final_obs=nxt.obs,
                       finished_return=ep_ret * done, finished_length=ep_len * done.astype(jnp.int32),
                       env_metrics={k: jnp.asarray(v).astype(ep_ret.dtype) for k, v in nxt.metrics.items()})
            fresh = v_reset(jax.random.split(k_reset, done.shape[0]))

            def pick(a, b):
                d = jnp.reshape(done > 0, done.shape + (1,) * (a.ndim - 1))
                return jnp.where(d, a, b)

            reset_state = jax.tree.map(pick, fresh, nxt)
            # the transition's reward / done stay on the state for wrappers that read them
            reset_state = reset_state.replace(reward=nxt.reward, done=nxt.done)
            keep = 1.0 - done
            return (reset_state, ep_ret * keep, ep_len * keep.astype(jnp.int32)), out

        keys = jax.random.split(key, config.unroll_length)
        carry, traj = jax.lax.scan(step, (ts.env_state, ts.episode_return, ts.episode_length), keys)
        return carry, traj

    def iteration(ts: TrainState):
        key, k_roll, k_value = jax.random.split(ts.key, 3)
        (env_state, ep_ret, ep_len), traj = rollout(ts, k_roll)
        T, B = traj["reward"].shape

        norm = ts.normaliser
        if config.normalize_observations:
            norm = nets.normaliser_update(norm, traj["obs"], axis_name)
        obs_n = nets.normalise(norm, traj["obs"], obs_clip)  # [T, B, O], for the value function
        # The policy step uses the observations as the rollout normalised them: with the
        # updated statistics, "pi_old" would not be the policy that drew the actions and
        # the surrogate's gradient would be biased. Measured on the toy env (16 envs x 50
        # steps, max_kl 0.01, 40 iterations): with the updated statistics seed 4 drifted
        # away (return 24 -> 12); with the rollout's, seeds 2, 4 and 6 all learn (-> 37-39).
        obs_pi = nets.normalise(ts.normaliser, traj["obs"], obs_clip)

        vp = ts.value_params
        values = nets.value_apply(vp, obs_n, act)
        bootstrap = nets.value_apply(vp, nets.normalise(norm, env_state.obs, obs_clip), act)
        rewards = traj["reward"] * config.reward_scaling
        if config.bootstrap_on_truncation:
            v_final = nets.value_apply(vp, nets.normalise(norm, traj["final_obs"], obs_clip), act)
            rewards = rewards + config.discount * traj["trunc"] * jax.lax.stop_gradient(v_final)
        adv = gae(rewards, values, traj["done"], bootstrap, config.discount, config.gae_lambda)
        targets = adv + values

        flat_obs = obs_n.reshape(T * B, -1)
        flat_obs_pi = obs_pi.reshape(T * B, -1)
        flat_act = traj["action"].reshape(T * B, -1)
        flat_adv = adv.reshape(T * B)
        if config.standardize_advantages:
            m = _pmean(jnp.mean(flat_adv), axis_name)
            var = _pmean(jnp.mean((flat_adv - m) ** 2), axis_name)
            flat_adv = (flat_adv - m) / (jnp.sqrt(var) + 1e-8)

        flat0, unravel = ravel_pytree(ts.policy_params)
        mean0, log_std0 = nets.policy_apply(ts.policy_params, flat_obs_pi, act)
        mean0, log_std0 = jax.lax.stop_gradient((mean0, log_std0))
        logp0 = nets.gaussian_log_prob(mean0, log_std0, flat_act)

        def dist(flat):
            return nets.policy_apply(unravel(flat), flat_obs_pi, act)

        def surrogate(flat):
            mean, log_std = dist(flat)
            ratio = jnp.exp(nets.gaussian_log_prob(mean, log_std, flat_act) - logp0)
            ent = jnp.mean(nets.gaussian_entropy(log_std))
            return jnp.mean(ratio * flat_adv) + config.entropy_coef * ent

        def kl(flat):
            mean, log_std = dist(flat)
            return jnp.mean(nets.gaussian_kl(mean0, log_std0, mean, log_std))

        ls, grad_norm = natural_gradient_step(surrogate, kl, flat0, config, axis_name)
        new_policy = unravel(ls.params)

        value_params, value_opt, value_loss = value_update(
            vp, ts.value_opt_state, optimizer, flat_obs, targets.reshape(T * B), k_value, config, axis_name)

        n_eps = jnp.sum(traj["done"])
        sum_ret = jnp.sum(traj["finished_return"])
        sum_len = jnp.sum(traj["finished_length"]).astype(sum_ret.dtype)
        if axis_name is not None:
            n_eps, sum_ret, sum_len = jax.lax.psum((n_eps, sum_ret, sum_len), axis_name)
        denom = jnp.maximum(n_eps, 1.0)
        nan = jnp.asarray(jnp.nan, sum_ret.dtype)
        metrics = {
            "episode_return": jnp.where(n_eps > 0, sum_ret / denom, nan),
            "episode_length": jnp.where(n_eps > 0, sum_len / denom, nan),
            "num_episodes": n_eps,
            "reward_mean": _pmean(jnp.mean(traj["reward"]), axis_name),
            "kl": ls.kl,
            "entropy": jnp.mean(nets.gaussian_entropy(new_policy["log_std"])),
            "value_loss": value_loss,
            "surrogate_improvement": ls.improvement,
            "line_search_accepted": ls.accepted.astype(sum_ret.dtype),
            "step_fraction": ls.step_fraction,
            "grad_norm": grad_norm,
            # 1.0 when every parameter is finite (checked each iteration by train())
            "policy_params_finite": jnp.all(jnp.isfinite(ravel_pytree(new_policy)[0])).astype(sum_ret.dtype),
            "value_params_finite": jnp.all(jnp.isfinite(ravel_pytree(value_params)[0])).astype(sum_ret.dtype),
        }
        # the env's own metrics (e.g. tip_error, strain_abs): mean over the rollout
        # ("env/<name>") and at the last step of the episodes that ended ("env_final/<name>"),
        # which for reach-and-settle is the quantity that matters (where the tip settled)
        for name, v in traj["env_metrics"].items():
            final_sum = jnp.sum(v * traj["done"])
            if axis_name is not None:
                final_sum = jax.lax.psum(final_sum, axis_name)
            metrics[f"env/{name}"] = _pmean(jnp.mean(v), axis_name)
            metrics[f"env_final/{name}"] = jnp.where(n_eps > 0, final_sum / denom, nan)
        new_ts = TrainState(
            policy_params=new_policy,
            value_params=value_params,
            value_opt_state=value_opt,
            normaliser=norm,
            env_state=env_state,
            episode_return=ep_ret,
            episode_length=ep_len,
            key=key,
            iteration=ts.iteration + 1,
        )
        return new_ts, metrics

    return iteration


# ------------------------------------------------------------- train


def _check_finite(m: dict, iteration: int, checkpoint_dir=None) -> None:
    """Raise :class:`NonFiniteError` for the first of :data:`FINITE_CHECKS` that is not finite in ``m``."""
    from flexjax._util.errors import NonFiniteError

    for key, label in FINITE_CHECKS:
        v = m.get(key)
        bad = v is not None and (not math.isfinite(v) or (key.endswith("_finite") and v != 1.0))
        if bad:
            value = "NaN or inf" if key.endswith("_finite") else repr(v)
            kept = ""
            if checkpoint_dir is not None:
                try:
                    last = ckpt.latest_checkpoint(checkpoint_dir)
                except ValueError:
                    last = None
                kept = f"; kept the last finite checkpoint {last}" if last else "; no checkpoint was written"
            raise NonFiniteError(f"training diverged at iteration {iteration}: {label} ({key}) is {value}{kept}. "
                                 "Lower value_lr / reward_scaling / max_kl (--agent) and start again",
                                 what=key, iteration=iteration)


def _config_meta(config: TRPOConfig) -> dict:
    d = dataclasses.asdict(config)
    d["obs_clip"] = float(d["obs_clip"]) if math.isfinite(d["obs_clip"]) else "inf"
    return d


# fields that change the shape or meaning of the saved state
_STRUCTURAL = ("num_envs", "unroll_length", "policy_hidden", "value_hidden", "activation", "num_devices")


def train(
    env,
    config: TRPOConfig | None = None,
    num_timesteps: int = 1_000_000,
    seed: int = 0,
    progress_fn: Callable[[dict], None] | None = None,
    stop_fn: Callable[[dict], bool] | None = None,
    checkpoint_dir: str | os.PathLike | None = None,
    resume: bool = False,
    resume_from: str | os.PathLike | None = None,
):
    """Train a Gaussian policy on ``env`` with TRPO.

    Runs ``ceil(num_timesteps / config.batch_size)`` iterations. ``progress_fn``
    gets, after every iteration, a dict with: iteration, steps, steps_per_sec,
    wall_time, episode_return (mean over episodes finished in this iteration,
    NaN if none), episode_length, num_episodes, reward_mean, kl, entropy,
    value_loss, surrogate_improvement, line_search_accepted, step_fraction,
    grad_norm, and for every entry of the env's ``state.metrics`` ``env/<name>``
    (mean over the rollout) and ``env_final/<name>`` (mean at the last step of
    the episodes finished in this iteration, NaN if none). ``stop_fn(row)``
    returning True ends training after that iteration (checkpointed), e.g. a
    wall-clock budget; ``metrics['stopped_early']`` says whether it did.

    With ``checkpoint_dir`` the full training state (params, Adam state,
    normaliser, env states, PRNG key, counters; config in the metadata) is
    saved every ``config.checkpoint_every`` iterations and at the end.
    ``resume=True`` continues from the newest intact checkpoint there (or from
    ``resume_from``, a checkpoint folder) and gives the same parameters as an
    uninterrupted run; with no checkpoint to resume it raises ``ValueError``.

    Divergence: after every iteration the value loss, the policy gradient
    norm, the surrogate, the KL and every policy and value parameter are
    checked (:data:`FINITE_CHECKS`); the first non-finite one raises
    :class:`flexjax._util.errors.NonFiniteError` naming it and the iteration,
    before that iteration is checkpointed, so the checkpoints on disk are the
    last finite ones.

    Returns ``(snapshot, metrics)``: a :class:`flexjax.rl.agents.networks.PolicySnapshot`
    (policy params + normaliser; ``action_transform='clip'``) and a dict of the
    last iteration's metrics plus ``'history'`` (list of all iterations' dicts,
    this call's only).
    """
    config = config or default_config()
    validate.integer("num_timesteps", num_timesteps, 0)
    validate.integer("seed", seed, 0)
    if resume and checkpoint_dir is None:
        raise ValueError("resume: needs checkpoint_dir, got checkpoint_dir=None")
    n_dev = config.num_devices or jax.local_device_count()
    if n_dev > jax.local_device_count():
        raise ValueError(f"num_devices: must be <= {jax.local_device_count()} local devices, got {n_dev}")
    if config.num_envs % n_dev:
        raise ValueError(f"num_envs: must be divisible by the {n_dev} devices, got {config.num_envs}")
    num_iterations = -(-num_timesteps // config.batch_size)

    key = jax.random.PRNGKey(seed)
    if n_dev == 1:
        ts = init_train_state(env, config, key)
        # the env's plant picks XLA:CPU's fusion setting (flexjax._util.xla_flags; no effect on a GPU)
        step_fn = jax.jit(make_iteration(env, config, None), donate_argnums=0,
                          compiler_options=xla_flags.compiler_options(getattr(env, "plant", None)))
    else:
        # same network init everywhere, different env / sampling keys per device
        key_init, key_dev = jax.random.split(key)
        per_dev = config.num_envs // n_dev
        states = []
        for d in range(n_dev):
            s = init_train_state(env, config, key_init, per_dev)
            k_env, k_run = jax.random.split(jax.random.fold_in(key_dev, d))
            s = s.replace(env_state=jax.vmap(env.reset)(jax.random.split(k_env, per_dev)), key=k_run)
            states.append(s)
        ts = jax.tree.map(lambda *xs: jnp.stack(xs), *states)
        step_fn = jax.pmap(make_iteration(env, config, _AXIS), axis_name=_AXIS, devices=jax.local_devices()[:n_dev],
                           donate_argnums=0)

    def meta(it):
        return {"iteration": it, "env_steps": it * config.batch_size, "seed": seed, "config": _config_meta(config)}

    start = 0
    if resume:
        latest = os.fspath(resume_from) if resume_from is not None else ckpt.latest_checkpoint(checkpoint_dir)
        if latest is None:
            raise ValueError(f"resume: no checkpoint in {os.fspath(checkpoint_dir)} to resume")
        saved = ckpt.read_metadata(latest).get("config", {})
        for f in _STRUCTURAL:
            want = _config_meta(config)[f]
            if f in saved and saved[f] != (list(want) if isinstance(want, tuple) else want):
                raise ValueError(f"resume: checkpoint {latest} has {f}={saved[f]!r}, config has {want!r}")
        saved_seed = ckpt.read_metadata(latest).get("seed")
        if saved_seed is not None and saved_seed != seed:
            raise ValueError(f"seed: checkpoint {latest} was trained with seed={saved_seed}, got seed={seed}")
        ts, m = ckpt.load_checkpoint(latest, ts)
        start = int(m["iteration"])

    if n_dev == 1:
        # Commit the state to the device: the iteration's outputs are committed, so an uncommitted
        # first input would make jit compile the (large) iteration a second time on call 2.
        ts = jax.device_put(ts, jax.local_devices()[0])
    history = []
    wall0 = time.time()
    it = start
    for it in range(start + 1, num_iterations + 1):
        t0 = time.time()
        ts, m = step_fn(ts)
        m = jax.device_get(m)
        dt = time.time() - t0
        m = {k: float(np.asarray(v).reshape(-1)[0]) for k, v in m.items()}
        m.update(iteration=it, steps=it * config.batch_size, steps_per_sec=config.batch_size / dt,
                 wall_time=time.time() - wall0)
        _check_finite(m, it, checkpoint_dir)
        history.append(m)
        if progress_fn is not None:
            progress_fn(m)
        stop = stop_fn is not None and stop_fn(m)
        if checkpoint_dir is not None and (it % config.checkpoint_every == 0 or it == num_iterations or stop):
            ckpt.save_checkpoint(checkpoint_dir, it, ts, meta(it), keep=config.keep_checkpoints)
        if stop:
            break

    first = (lambda x: x[0]) if n_dev > 1 else (lambda x: x)
    snapshot = nets.PolicySnapshot(
        params=jax.tree.map(first, ts.policy_params),
        normaliser=jax.tree.map(first, ts.normaliser),
        action_size=int(env.action_size),
        activation=config.activation,
        action_transform="clip",
        obs_clip=config.obs_clip,
    )
    metrics = dict(history[-1]) if history else {}
    metrics["stopped_early"] = bool(history) and it < num_iterations
    metrics["history"] = history
    return snapshot, metrics
