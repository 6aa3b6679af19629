"""rl: the reach-and-settle env, its rewards and randomisation, the TRPO and PPO agents,
training jobs, evaluation on held-out arms and export to numpy."""

from flexjax._util.lazy import lazy_exports

_EXPORTS = {
    "ReachEnv": "flexjax.rl.envs.reach",
    "ReachConfig": "flexjax.rl.envs.reach",
    "RewardConfig": "flexjax.rl.envs.rewards",
    "RandomizationConfig": "flexjax.rl.envs.randomize",
    "PointMassReach": "flexjax.rl.envs.toy",
    "TRPOConfig": "flexjax.rl.agents.trpo",
    "train_trpo": "flexjax.rl.agents.trpo:train",
    "PPOConfig": "flexjax.rl.agents.ppo",
    "train_ppo": "flexjax.rl.agents.ppo",
    "TrainJobConfig": "flexjax.rl.train",
    "run_training": "flexjax.rl.train",
    "EvalConfig": "flexjax.rl.evaluate",
    "evaluate_policy": "flexjax.rl.evaluate",
    "export_policy": "flexjax.rl.export",
    "NumpyPolicy": "flexjax.rl.export",
}

__all__ = [*_EXPORTS]
__getattr__, __dir__ = lazy_exports(__name__, _EXPORTS)
