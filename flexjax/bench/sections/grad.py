"""``grad``: one gradient of a closed-loop strain cost through a 2 s rollout, per batch size."""

from __future__ import annotations

import gc
import time
from typing import Any, Callable

import numpy as np

from flexjax.bench.common import past_deadline, sasaki_arm, stop_sweep_on_oom
from flexjax.bench.config import BenchConfig
from flexjax.bench.sections.physics import servo_step_inputs
from flexjax.bench.timing import block, memory_analysis, peak_bytes, timed_runs

__all__ = ["strain_cost", "bench_grad"]


def strain_cost(strain, control_dt: float):
    """The grad section's cost of one env's rollout: root strain [T, n_links, 2] in microstrain
    (O(1) numbers), squared and time-integrated."""
    import jax.numpy as jnp

    return jnp.sum((strain * 1e6) ** 2) * control_dt


def bench_grad(cfg: BenchConfig, log: Callable[[str], None], deadline: float | None) -> dict:
    """Value and gradient of a closed-loop strain cost (servo in the loop): reverse mode with
    a checkpoint per control step (adjoint ``"remat"``), or forward mode (``cfg.grad_mode``)."""
    import jax
    import jax.numpy as jnp

    from flexjax.fit import autodiff
    from flexjax.plants.mjx_arm import ArmPlant
    from flexjax.plants.rollout import rollout

    spec, prm = sasaki_arm(cfg.arm.segments, cfg.arm.joint_type, cfg.arm.spring_layout)
    plant = ArmPlant(spec, prm, action_mode="target", dynamics=cfg.arm.dynamics, chain_sums=cfg.arm.chain_sums,
                     margin=cfg.arm.margin)
    dtype = jnp.result_type(float)
    params_j = jax.tree_util.tree_map(lambda x: jnp.asarray(x, dtype), prm)
    steps = cfg.grad_steps
    nj = plant.action_size
    if cfg.grad_wrt == "servo_gains":
        theta0 = {"servo_kp": params_j.servo_kp, "servo_kd": params_j.servo_kd}
    else:
        theta0 = {"tip_mass": params_j.tip_mass}

    # forward mode stores nothing, so a checkpoint would only add work
    adjoint = "remat" if cfg.grad_mode == "reverse" else "forward"

    def cost(theta, states, actions):
        p = params_j.replace(**theta)

        def one(s, a):
            _, ys = rollout(plant, p, s, a, adjoint=adjoint)
            return strain_cost(ys["strain"], plant.control_dt)

        return jnp.mean(jax.vmap(one)(states, actions))

    # no CPU fusion here even for the chain step: its reverse pass compiles slower fused and runs no
    # faster (docs/design.md, "CPU fusion off for MJX")
    grad_fn = jax.jit(autodiff.value_and_grad(cost, cfg.grad_mode))
    res: dict[str, Any] = {
        "segments": cfg.arm.segments, "joint_type": cfg.arm.joint_type, "dynamics": plant.dynamics,
        "chain_sums": plant.chain_sums, "margin": plant.margin, "steps": steps,
        "substeps": plant.substeps, "adjoint": adjoint, "mode": cfg.grad_mode, "wrt": cfg.grad_wrt,
        "cost": "mean over envs of sum_t (1e6 strain)^2 * dt, strain [n_links, 2] at the link roots; "
                "servo step to a random held target in [-0.3, 0.3] rad",
        "rows": [], "oom": None, "skipped": [],
    }
    for b in sorted(cfg.grad_batch_sizes):
        if past_deadline(deadline):
            res["skipped"].append({"batch": b, "why": "time budget"})
            continue
        try:
            states, actions = servo_step_inputs(plant.init(params_j), b, steps, nj, jax.random.PRNGKey(1), dtype)
            # the gradient's trace and compile take minutes on a GPU (docs/design.md, "Forward-mode
            # gradients"): say where the time goes, so that a run cut short by its time limit still tells
            log(f"  grad batch {b:>5}: tracing and lowering ...")
            t0 = time.perf_counter()
            lowered = grad_fn.lower(theta0, states, actions)
            lower_s = time.perf_counter() - t0
            log(f"  grad batch {b:>5}: lowered in {lower_s:.1f} s; compiling ...")
            compiled = lowered.compile()
            compile_s = time.perf_counter() - t0
            log(f"  grad batch {b:>5}: compiled in {compile_s - lower_s:.1f} s; running ...")
            del lowered
            box = {}

            def run():
                box["out"] = block(compiled(theta0, states, actions))

            timing = timed_runs(run, max(1, min(cfg.repeats, 3)), log)
        except Exception as exc:  # noqa: BLE001
            stop_sweep_on_oom(exc, res, b, "grad", log)
            break
        value, g = box["out"]
        leaves = [np.asarray(x) for x in jax.tree_util.tree_leaves(g)]
        row = {
            "batch": b, "compile_s": compile_s, "lower_s": lower_s, **timing, "cost": float(value),
            "grad": {k: np.asarray(v).tolist() for k, v in g.items()},
            "grad_finite": bool(all(np.all(np.isfinite(x)) for x in leaves)),
            "physics_steps_per_s_fwd_equiv": b * steps * plant.substeps / timing["median_s"],
            "memory": memory_analysis(compiled), "peak_bytes_in_use": peak_bytes(),
        }
        res["rows"].append(row)
        log(f"  grad batch {b:>5}: compile {compile_s:.1f} s, {timing['median_s']:.3f} s per grad, "
            f"temp {((row['memory'] or {}).get('temp_size_in_bytes') or 0) / 2**20:.0f} MiB, cost {row['cost']:.4g}"
            + ("" if row["grad_finite"] else "  NON-FINITE GRADIENT"))
        del compiled, states, actions, box
        gc.collect()
    return res
