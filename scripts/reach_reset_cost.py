"""The reach env's reset with and without its static solve: trace, compile and run time, and the
spring-stiffness solve's convergence (BENCHMARKS.md, CPU, "The reach env's reset").

    python scripts/reach_reset_cost.py [--segments 4] [--envs 256]

Each reset variant runs in a process of its own (no compile cache shared between them):
``strain_target=constant`` (no solve), the pose's solve with 6 and 3 exact Newton steps, and the
env's spring-stiffness steps. Then, in float64, the spring steps' strain target against 8 exact
steps on 16 random targets after 4, 6 and 8 steps.
"""

import argparse
import dataclasses
import json
import subprocess
import sys
import time

VARIANTS = (("constant", "exact", 0), ("pose", "exact", 6), ("pose", "exact", 3), ("pose", "springs", 8))


def one_reset(segments: int, envs: int, target: str, hessian: str, iterations: int) -> dict:
    import jax

    import flexjax.rl.envs.reach as reach
    from flexjax.plants.arm_config import ArmConfig

    # the env's module-level choice of solve, set for this process only
    reach.STATIC_HESSIAN, reach.STATIC_ITERATIONS = hessian, iterations
    cfg = reach.ReachConfig(arm=ArmConfig(segments=segments))
    cfg = dataclasses.replace(cfg, reward=dataclasses.replace(cfg.reward, strain_target=target))
    env = reach.ReachEnv(cfg)
    keys = jax.random.split(jax.random.PRNGKey(0), envs)
    t0 = time.perf_counter()
    lowered = jax.jit(jax.vmap(env.reset)).lower(keys)
    t1 = time.perf_counter()
    run = lowered.compile()
    t2 = time.perf_counter()
    jax.block_until_ready(run(keys).obs)
    t3 = time.perf_counter()
    for _ in range(3):
        state = run(keys)
        jax.block_until_ready(state.obs)
    per_call = (time.perf_counter() - t3) / 3
    return {"strain_target": target, "hessian": hessian, "iterations": iterations, "trace_s": t1 - t0,
            "compile_s": t2 - t1, "per_call_s": per_call, "first_target": float(state.pipeline_state.strain_target[0])}


def convergence(segments: int) -> list[dict]:
    import jax

    jax.config.update("jax_enable_x64", True)
    import jax.numpy as jnp

    from flexjax.plants import static
    from flexjax.plants.arm_config import ArmConfig
    from flexjax.rl.envs import rewards
    from flexjax.rl.envs.reach import ReachConfig, ReachEnv

    env = ReachEnv(ReachConfig(arm=ArmConfig(segments=segments)))
    angles, targets = jax.vmap(lambda k: env.sample_target(k, env.params))(jax.random.split(jax.random.PRNGKey(1), 16))

    def strain(iterations, hessian):
        def one(a, t):
            y = static.rest_sensors(env.plant, env.params, a, t, iterations=iterations, hessian=hessian)
            return rewards.strain_channel(env.config.reward, y)
        return jax.jit(jax.vmap(one))(angles, targets)

    exact = strain(8, "exact")
    return [{"spring_steps": n, "max_relative_error": float(jnp.max(jnp.abs(strain(n, "springs") - exact) / jnp.abs(exact)))}
            for n in (4, 6, 8)]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--segments", type=int, default=4)
    ap.add_argument("--envs", type=int, default=256)
    ap.add_argument("--one", nargs=3, metavar=("TARGET", "HESSIAN", "ITERATIONS"), help=argparse.SUPPRESS)
    ap.add_argument("--convergence", action="store_true", help=argparse.SUPPRESS)
    a = ap.parse_args()
    if a.one:
        print(json.dumps(one_reset(a.segments, a.envs, a.one[0], a.one[1], int(a.one[2]))))
        return
    if a.convergence:
        print(json.dumps(convergence(a.segments)))
        return
    base = [sys.executable, __file__, "--segments", str(a.segments), "--envs", str(a.envs)]
    print(f"{'strain target':>13} {'solve':>10} {'trace s':>8} {'compile s':>9} {'per call ms':>11}")
    for target, hessian, iterations in VARIANTS:
        out = subprocess.run(base + ["--one", target, hessian, str(iterations)], check=True, capture_output=True, text=True)
        r = json.loads(out.stdout.strip().splitlines()[-1])
        solve = "none" if target == "constant" else f"{hessian} x{iterations}"
        print(f"{target:>13} {solve:>10} {r['trace_s']:>8.1f} {r['compile_s']:>9.1f} {r['per_call_s'] * 1e3:>11.1f}")
    out = subprocess.run(base + ["--convergence"], check=True, capture_output=True, text=True)
    for r in json.loads(out.stdout.strip().splitlines()[-1]):
        print(f"spring steps {r['spring_steps']}: strain target within {r['max_relative_error']:.1e} of the exact solve")


if __name__ == "__main__":
    main()
