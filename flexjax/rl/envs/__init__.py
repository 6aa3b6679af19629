"""RL envs: the reach-and-settle task on the MJX arm, its rewards and domain randomisation.

- :mod:`flexjax.rl.envs.reach`: :class:`ReachEnv` / :class:`ReachConfig` (Brax env interface).
- :mod:`flexjax.rl.envs.playground`: :class:`PlaygroundReachEnv`, the same env in MuJoCo Playground's
  ``MjxEnv`` shape.
- :mod:`flexjax.rl.envs.rewards`: R12 / R13 / R14 and :class:`RewardConfig`.
- :mod:`flexjax.rl.envs.randomize`: :class:`RandomizationConfig`, :func:`randomize`,
  :func:`held_out_set`.
"""

# the function randomize() is not re-exported: it would shadow the submodule flexjax.rl.envs.randomize
from flexjax.rl.envs.randomize import RandomizationConfig, held_out_noise, held_out_set
from flexjax.rl.envs.playground import PlaygroundReachEnv
from flexjax.rl.envs.reach import ReachConfig, ReachEnv, ReachPipelineState, rigid_forward_kinematics
from flexjax.rl.envs.rewards import RewardConfig, r12, r13, r14

__all__ = [
    "ReachEnv", "ReachConfig", "ReachPipelineState", "rigid_forward_kinematics", "PlaygroundReachEnv",
    "RewardConfig", "r12", "r13", "r14",
    "RandomizationConfig", "held_out_set", "held_out_noise",
]
