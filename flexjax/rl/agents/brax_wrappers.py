"""Brax training wrappers that start every episode afresh.

Brax's ``AutoResetWrapper`` restarts a finished env from the state of its
*first* reset, so under ``ppo.train`` each of the ``num_envs`` envs replays one
target and one randomised arm for the whole run: 64 envs on a CPU see 64
targets, ever. :class:`FreshAutoResetWrapper` instead calls the env's
``reset`` with a new key per finished episode, as flexjax's TRPO does, so
targets, arms (``randomize``) and sensor noise are drawn per episode.

:func:`wrap` is brax's ``envs.training.wrap`` (Vmap or DomainRandomizationVmap,
then Episode) with that auto-reset; pass it as ``ppo.train(wrap_env_fn=wrap)``.

It also keeps the env's own ``info['truncation']``. brax's ``EpisodeWrapper``
sets ``truncation = 1 - done`` at its step limit, so an env that ends its
episode on time itself (``done = truncation = 1``, as flexjax's reach and toy
envs do, with the same 500-step episode as PPO's ``episode_length``) came out
with truncation 0: brax PPO then took every time limit for a termination and
bootstrapped no value there (a bias towards zero value at the end of every
episode, which TRPO, reading the env's truncation, never had).
:class:`TruncationKeepingEpisodeWrapper` is brax's wrapper with
``truncation = max(brax's, the env's)``.

Only this module imports brax: import it where brax is known to be there.
"""

from __future__ import annotations

from typing import Callable

import jax
import jax.numpy as jnp
from brax.envs.base import Env, State, Wrapper
from brax.envs.wrappers import training as brax_training

# info entries that brax's EpisodeWrapper owns: the fresh reset's zeros must not replace them
# (it restarts its counters and episode sums itself after a done; ``truncation`` belongs to the
# finished step)
_WRAPPER_INFO = ("steps", "truncation", "episode_done", "episode_metrics")
_KEY = "fresh_reset_rng"


class FreshAutoResetWrapper(Wrapper):
    """Resets a done env (batched, under the Vmap and Episode wrappers) with ``reset(new key)``.

    Same contract as brax's AutoResetWrapper: the step that ends an episode
    returns its own reward, done and metrics with the next episode's first
    observation and state. The new episode's reset runs under ``lax.cond``
    only at steps where some env is done (envs of equal episode length finish
    together, so once per episode, not once per step).
    """

    def reset(self, rng: jax.Array) -> State:
        state = self.env.reset(rng)  # the first episode is brax's own
        state.info[_KEY] = jax.vmap(lambda k: jax.random.fold_in(k, 1))(rng)  # the next episodes' keys
        return state

    def step(self, state: State, action: jax.Array) -> State:
        if "steps" in state.info:  # as brax: the episode counter restarts after a done
            steps = jnp.where(state.done, jnp.zeros_like(state.info["steps"]), state.info["steps"])
            state.info.update(steps=steps)
        state = state.replace(done=jnp.zeros_like(state.done))
        state = self.env.step(state, action)
        return jax.lax.cond(jnp.any(state.done > 0), self._restart_done, lambda s: s, state)

    def _restart_done(self, state: State) -> State:
        keys = jax.vmap(jax.random.split)(state.info[_KEY])
        fresh = self.env.reset(keys[:, 0])
        done = state.done > 0

        def where_done(new, old):
            return jnp.where(done.reshape(done.shape + (1,) * (old.ndim - 1)), new, old)

        info = dict(state.info)
        for k in fresh.info:
            if k not in _WRAPPER_INFO and k in info:
                info[k] = jax.tree_util.tree_map(where_done, fresh.info[k], info[k])
        info[_KEY] = where_done(keys[:, 1], state.info[_KEY])
        return state.replace(
            pipeline_state=jax.tree_util.tree_map(where_done, fresh.pipeline_state, state.pipeline_state),
            obs=jax.tree_util.tree_map(where_done, fresh.obs, state.obs),
            info=info,
        )


_ENV_TRUNCATION = "env_truncation"


class _RecordEnvTruncation(Wrapper):
    """Copies the env's ``info['truncation']`` to a key that brax's EpisodeWrapper leaves alone."""

    def reset(self, rng: jax.Array) -> State:
        state = self.env.reset(rng)
        state.info[_ENV_TRUNCATION] = jnp.zeros_like(state.done)
        return state

    def step(self, state: State, action: jax.Array) -> State:
        state = self.env.step(state, action)
        state.info[_ENV_TRUNCATION] = state.info.get("truncation", jnp.zeros_like(state.done))
        return state


class TruncationKeepingEpisodeWrapper(brax_training.EpisodeWrapper):
    """brax's EpisodeWrapper, whose ``truncation`` is also 1 where the env itself truncated (module docstring)."""

    def __init__(self, env: Env, episode_length: int, action_repeat: int):
        super().__init__(_RecordEnvTruncation(env), episode_length, action_repeat)

    def step(self, state: State, action: jax.Array) -> State:
        state = super().step(state, action)
        # the env's truncation of the last repeated step: a time limit inside the repeat ends the episode too
        state.info["truncation"] = jnp.maximum(state.info["truncation"], state.info[_ENV_TRUNCATION])
        return state


def wrap(env: Env, episode_length: int = 1000, action_repeat: int = 1,
         randomization_fn: Callable | None = None, fresh_resets: bool = True) -> Wrapper:
    """brax's ``envs.training.wrap`` with the env's truncation kept (:class:`TruncationKeepingEpisodeWrapper`)
    and, with ``fresh_resets``, :class:`FreshAutoResetWrapper` as the auto-reset (else brax's)."""
    if randomization_fn is None:
        env = brax_training.VmapWrapper(env)
    else:
        env = brax_training.DomainRandomizationVmapWrapper(env, randomization_fn)
    env = TruncationKeepingEpisodeWrapper(env, episode_length, action_repeat)
    return FreshAutoResetWrapper(env) if fresh_resets else brax_training.AutoResetWrapper(env)


__all__ = ["FreshAutoResetWrapper", "TruncationKeepingEpisodeWrapper", "wrap"]
