"""RL agents for flexjax envs.

- :mod:`flexjax.rl.agents.trpo`: TRPO in JAX (the published reach-and-settle trainer).
- :mod:`flexjax.rl.agents.ppo`: Brax PPO wiring (needs the ``rl`` extra: brax).
- :mod:`flexjax.rl.agents.networks`: policy / value MLPs, observation normaliser,
  :class:`~flexjax.rl.agents.networks.PolicySnapshot`.
- :mod:`flexjax.rl.agents.checkpoint`: atomic save / load of training state.
- :mod:`flexjax.rl.agents.brax_compat`: shims that let brax 0.14.2 run on current JAX.

Submodules are imported on demand so that ``import flexjax.rl.agents`` stays cheap
and never imports brax.
"""
