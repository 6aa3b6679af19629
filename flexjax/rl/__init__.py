"""rl: the reach-and-settle env, its rewards and randomisation, the TRPO and PPO agents,
training jobs, evaluation on held-out arms and export to numpy."""

from flexjax._util.lazy import lazy_exports

_MODULES = """
flexjax.rl.envs.reach: ReachEnv ReachConfig
flexjax.rl.envs.rewards: RewardConfig
flexjax.rl.envs.randomize: RandomizationConfig
flexjax.rl.envs.toy: PointMassReach
flexjax.rl.agents.trpo: TRPOConfig train_trpo=train
flexjax.rl.agents.ppo: PPOConfig train_ppo
flexjax.rl.train: TrainJobConfig run_training
flexjax.rl.evaluate: EvalConfig evaluate_policy
flexjax.rl.export: export_policy NumpyPolicy
"""

_EXPORTS, __getattr__, __dir__ = lazy_exports(__name__, _MODULES)
__all__ = [*_EXPORTS]
