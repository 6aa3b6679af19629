"""The choices and ranges of the RL configs, in one jax-free module: the env, reward, agent and
training-job configs validate with them, and so does the command line before anything imports JAX."""

REWARD_KINDS = ("r12", "r13", "r14")
STRAIN_SOURCES = ("paper", "torque")
STRAIN_TARGETS = ("pose", "joints", "constant")  # what R13/R14's strain term is centred on (flexjax.rl.envs.rewards)
BETA_RANGE = (1e4, 3.5e5)  # published: above about 2.5e5-3e5 the training diverged
ACTION_MODES = ("target_increment", "target_position", "torque")
PPO_PRESETS = ("reach", "reach_rep10", "reach_episode", "cpu_small")  # the keys of flexjax.rl.agents.ppo.PRESETS
