"""``trpo``: training throughput of flexjax's TRPO on the reach env."""

from __future__ import annotations

import time
from typing import Callable

from flexjax.bench.common import reach_env
from flexjax.bench.config import BenchConfig
from flexjax.bench.lock import exclusive_device

__all__ = ["bench_trpo"]


def bench_trpo(cfg: BenchConfig, log: Callable[[str], None], deadline: float | None) -> dict:
    from flexjax.rl.agents import trpo

    segments = cfg.rl_segments or cfg.arm.segments
    env = reach_env(cfg)
    config = trpo.TRPOConfig(num_envs=cfg.rl_num_envs, unroll_length=cfg.rl_unroll_length,
                             value_batch_size=min(cfg.trpo_value_batch, cfg.rl_num_envs * cfg.rl_unroll_length),
                             num_devices=1)
    iters = cfg.rl_iterations + 1  # the first compiles
    history = []
    # training compiles inside train(): the lock covers the compile too
    with exclusive_device(log):
        t_start = time.perf_counter()
        trpo.train(env, config, num_timesteps=iters * config.batch_size, seed=0,
                   progress_fn=lambda m: history.append(dict(m, t=time.perf_counter())))
    first = history[0]["t"] - t_start
    timed = history[1:]
    wall = timed[-1]["t"] - history[0]["t"]
    sps = len(timed) * config.batch_size / wall
    log(f"  trpo: first iteration (compile + run) {first:.1f} s; {sps:.3g} env steps/s over {len(timed)} iterations")
    return {
        "segments": segments, "spring_layout": cfg.arm.spring_layout, "dynamics": env.plant.dynamics, "num_envs": config.num_envs,
        "unroll_length": config.unroll_length,
        "env_steps_per_iteration": config.batch_size, "value_batch_size": config.value_batch_size,
        "value_epochs": config.value_epochs, "cg_iters": config.cg_iters, "substeps": env.plant.substeps,
        "first_iteration_s": first, "timed_iterations": len(timed), "timed_wall_s": wall,
        "env_steps_per_s": sps, "physics_steps_per_s": sps * env.plant.substeps,
        "per_iteration_steps_per_s": [h["steps_per_sec"] for h in timed],
    }
