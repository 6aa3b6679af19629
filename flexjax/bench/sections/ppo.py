"""``ppo``: training throughput of Brax PPO on the reach env."""

from __future__ import annotations

import math
import statistics
import time
from typing import Callable

from flexjax.bench.common import reach_env
from flexjax.bench.config import BenchConfig
from flexjax.bench.lock import exclusive_device

__all__ = ["bench_ppo"]


def bench_ppo(cfg: BenchConfig, log: Callable[[str], None], deadline: float | None) -> dict:
    from flexjax.rl.agents import ppo

    segments = cfg.rl_segments or cfg.arm.segments
    env = reach_env(cfg)
    n = cfg.rl_num_envs
    # batch_size * num_minibatches = num_envs: one unroll of every env per SGD pass
    minibatches = 16 if n % 16 == 0 else 1
    config = ppo.PPOConfig(num_envs=n, unroll_length=cfg.rl_unroll_length, batch_size=n // minibatches,
                           num_minibatches=minibatches, num_updates_per_batch=4,
                           num_evals=cfg.rl_iterations + 2, num_eval_envs=min(16, n))
    per_step = ppo.env_steps_per_training_step(config)
    epochs = ppo.training_epochs(config)
    history = []
    with exclusive_device(log):
        t_start = time.perf_counter()
        ppo.train_ppo(env, config, num_timesteps=epochs * per_step, seed=0,
                      progress_fn=lambda m: history.append(dict(m, t=time.perf_counter())))
    # history[0]: initial eval; [1]: first epoch (compiles); [2:]: timed
    timed = history[2:]
    wall = timed[-1]["t"] - history[1]["t"] if timed else math.nan
    steps = (timed[-1]["steps"] - history[1]["steps"]) if timed else 0
    sps_wall = steps / wall if timed else math.nan
    brax_sps = [h.get("training/sps") for h in timed]
    log(f"  ppo: compile + first epoch {history[1]['t'] - t_start:.1f} s; {sps_wall:.3g} env steps/s "
        f"(incl. eval), brax training/sps {brax_sps}")
    return {
        "segments": segments, "spring_layout": cfg.arm.spring_layout, "dynamics": env.plant.dynamics, "num_envs": n,
        "unroll_length": config.unroll_length,
        "batch_size": config.batch_size, "num_minibatches": config.num_minibatches,
        "num_updates_per_batch": config.num_updates_per_batch, "num_eval_envs": config.num_eval_envs,
        "env_steps_per_epoch": per_step, "substeps": env.plant.substeps,
        "first_epoch_s": history[1]["t"] - t_start, "timed_epochs": len(timed), "timed_wall_s": wall,
        "env_steps_per_s_incl_eval": sps_wall, "brax_training_sps": brax_sps,
        "env_steps_per_s": statistics.median([s for s in brax_sps if s]) if any(brax_sps) else sps_wall,
    }
