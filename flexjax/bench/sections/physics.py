"""``physics``: MJX throughput of ``jit(vmap(rollout))`` per batch size, and the servo-step workload."""

from __future__ import annotations

import gc
import time
from typing import Any, Callable

import numpy as np

from flexjax.bench.common import is_oom, past_deadline, sasaki_arm, short_error, stop_sweep_on_oom
from flexjax.bench.config import BenchConfig
from flexjax.bench.timing import block, memory_analysis, peak_bytes, timed_runs

__all__ = ["servo_step_inputs", "physics_inputs", "bench_physics"]


def servo_step_inputs(s0, batch: int, steps: int, action_size: int, key, dtype):
    """``(states, actions)``: ``s0`` for ``batch`` envs and, per env, a step to a random target in
    [-0.3, 0.3] rad held for ``steps`` control steps (the arm moves and rings). The benchmarks'
    common workload."""
    import jax
    import jax.numpy as jnp

    states = jax.tree_util.tree_map(lambda x: jnp.broadcast_to(x, (batch,) + x.shape).copy(), s0)
    targets = jax.random.uniform(key, (batch, 1, action_size), dtype, -0.3, 0.3)
    return states, jnp.broadcast_to(targets, (batch, steps, action_size))


def physics_inputs(params, batch: int, steps: int, action_size: int, per_env: bool, dtype):
    """A jitted ``(key, s0) -> (params, states, actions)`` of the physics workload: ``batch`` copies
    of the state ``s0``, each env's held servo target (:func:`servo_step_inputs`), and with
    ``per_env`` each env's own tip mass (0.5-1.5x the nominal) on params with a batch axis."""
    import jax
    import jax.numpy as jnp

    @jax.jit
    def make(key, s0):
        k_act, k_mass = jax.random.split(key)
        states, actions = servo_step_inputs(s0, batch, steps, action_size, k_act, dtype)
        if not per_env:
            return params, states, actions
        scale = jax.random.uniform(k_mass, (batch,), dtype, 0.5, 1.5)
        p = jax.tree_util.tree_map(lambda x: jnp.broadcast_to(x, (batch,) + x.shape), params)
        return p.replace(tip_mass=p.tip_mass * scale), states, actions

    return make


def _physics_case(plant, params, batch: int, steps: int, repeats: int, observe: bool, per_env: bool,
                  seed: int = 0) -> dict:
    """jit(vmap(rollout)) of ``steps`` control steps for ``batch`` envs in target mode."""
    import jax
    import jax.numpy as jnp

    from flexjax.plants.rollout import rollout
    from flexjax._util.xla_flags import compiler_options

    dtype = jnp.result_type(float)
    params_j = jax.tree_util.tree_map(lambda x: jnp.asarray(x, dtype), params)
    nj = plant.action_size

    s0 = plant.init(params_j)
    make_inputs = physics_inputs(params_j, batch, steps, nj, per_env, dtype)

    def one(p, s, a):
        return rollout(plant, p, s, a, observe=observe)

    fn = jax.jit(jax.vmap(one, in_axes=(0 if per_env else None, 0, 0)), donate_argnums=(1,),
                 compiler_options=compiler_options(plant))
    p, states, actions = make_inputs(jax.random.PRNGKey(seed), s0)
    block(states)
    t0 = time.perf_counter()
    lowered = fn.lower(p, states, actions)
    t1 = time.perf_counter()
    compiled = lowered.compile()
    t2 = time.perf_counter()
    box = {"state": states}

    def run():
        # the state is donated: each run continues from the last one
        final, ys = compiled(p, box["state"], actions)
        block((final, ys))
        box["state"] = final

    timing = timed_runs(run, repeats)
    qpos = np.asarray(box["state"].data.qpos)
    t = timing["median_s"]
    control = batch * steps / t
    out = {
        "batch": batch, "steps": steps, "observe": observe, "per_env_params": per_env,
        "trace_lower_s": t1 - t0, "compile_s": t2 - t1, **timing,
        "control_steps_per_s": control,
        "physics_steps_per_s": control * plant.substeps,
        "sim_s_per_wall_s": control * plant.control_dt,  # summed over envs
        "realtime_factor_per_env": steps * plant.control_dt / t,
        "finite": bool(np.all(np.isfinite(qpos))),
        "max_abs_qpos": float(np.max(np.abs(qpos))) if qpos.size else 0.0,
        "memory": memory_analysis(compiled),
        "peak_bytes_in_use": peak_bytes(),
    }
    del compiled, lowered, box, p, states, actions
    gc.collect()
    return out


def _arm_plant(cfg: BenchConfig, spec, prm, dynamics: str):
    from flexjax.plants.mjx_arm import ArmPlant

    return ArmPlant(spec, prm, action_mode="target", dynamics=dynamics, chain_sums=cfg.arm.chain_sums,
                    margin=cfg.arm.margin)


def _sweep(cfg: BenchConfig, plant, prm, batches, log, deadline, skipped: list, label: str = "") -> tuple[list, dict | None]:
    """``plant``'s physics rows over ``batches`` (each batch's time-budget skip into ``skipped``),
    stopping at the first out-of-memory batch: ``(rows, oom)``, ``oom`` None when none ran out."""
    rows, res = [], {"oom": None}
    tag = f" {label}" if label else ""
    for b in batches:
        if past_deadline(deadline):
            skipped.append({"batch": b, **({"dynamics": label} if label else {}), "why": "time budget"})
            continue
        try:
            row = _physics_case(plant, prm, b, cfg.steps, cfg.repeats, observe=False, per_env=cfg.per_env_params)
        except Exception as exc:  # noqa: BLE001
            stop_sweep_on_oom(exc, res, b, "physics" + tag, log)
            break
        rows.append(row)
        log(f"  physics batch {b:>6}{tag}: compile {row['compile_s']:.1f} s, {row['median_s'] * 1e3:.1f} ms, "
            f"{row['control_steps_per_s']:.3g} control steps/s, {row['physics_steps_per_s']:.3g} physics steps/s"
            + ("" if row["finite"] else "  NON-FINITE STATE: this throughput is of a diverged simulation"))
    return rows, res["oom"]


def bench_physics(cfg: BenchConfig, log: Callable[[str], None], deadline: float | None) -> dict:
    spec, prm = sasaki_arm(cfg.arm.segments, cfg.arm.joint_type, cfg.arm.spring_layout)
    plant = _arm_plant(cfg, spec, prm, cfg.arm.dynamics)
    requested = list(cfg.physics_batch_sizes())
    res: dict[str, Any] = {
        "segments": cfg.arm.segments, "joint_type": cfg.arm.joint_type, "spring_layout": cfg.arm.spring_layout,
        "dynamics": plant.dynamics, "chain_sums": plant.chain_sums, "margin": plant.margin,
        "action_mode": "target",
        "substeps": plant.substeps, "physics_dt": plant.physics_dt, "control_dt": plant.control_dt,
        "nq": int(plant.mj_model.nq), "nv": int(plant.mj_model.nv), "per_env_params": cfg.per_env_params,
        "batch_sizes": requested, "skipped": [],
    }
    res["rows"], res["oom"] = _sweep(cfg, plant, prm, sorted(requested), log, deadline, res["skipped"])
    largest = res["rows"][-1]["batch"] if res["rows"] else None
    res["largest_batch"] = largest
    res["dynamics_rows"] = _other_dynamics(cfg, spec, prm, res["rows"], log, deadline, res["skipped"])
    res["comparisons"] = []
    if cfg.compare_batch and largest is not None:
        b = min(cfg.compare_batch, largest)
        base = next(r for r in res["rows"] if r["batch"] == b) if b in [r["batch"] for r in res["rows"]] else None
        variants = [dict(observe=False, per_env=not cfg.per_env_params), dict(observe=True, per_env=cfg.per_env_params)]
        if base is not None:
            res["comparisons"].append({k: base[k] for k in ("batch", "observe", "per_env_params", "median_s",
                                                            "control_steps_per_s", "compile_s")})
        for v in variants:
            if past_deadline(deadline):
                res["skipped"].append({"batch": b, **v, "why": "time budget"})
                continue
            try:
                row = _physics_case(plant, prm, b, cfg.steps, cfg.repeats, **v)
            except Exception as exc:  # noqa: BLE001
                if not is_oom(exc):
                    raise
                row = {"batch": b, "observe": v["observe"], "per_env_params": v["per_env"], "oom": short_error(exc)}
            res["comparisons"].append(row)
            if "control_steps_per_s" in row:
                log(f"  physics batch {b} observe={v['observe']} per_env_params={v['per_env']}: "
                    f"{row['control_steps_per_s']:.3g} control steps/s")
    return res


def _other_dynamics(cfg: BenchConfig, spec, prm, base_rows: list, log, deadline, skipped: list) -> list:
    """The physics sweep's batches once more with each of ``cfg.also_dynamics``: rows with the
    dynamics, and the throughput ratio to the main sweep's row at the same batch."""
    rows = []
    base = {r["batch"]: r for r in base_rows}
    for dynamics in cfg.also_dynamics:
        plant = _arm_plant(cfg, spec, prm, dynamics)
        got, oom = _sweep(cfg, plant, prm, sorted(base), log, deadline, skipped, label=plant.dynamics)
        for row in got:
            row.update(dynamics=plant.dynamics,
                       ratio_to_main=row["control_steps_per_s"] / base[row["batch"]]["control_steps_per_s"])
        rows += got
        if oom is not None:
            rows.append({"batch": oom["batch"], "dynamics": plant.dynamics, "oom": oom["error"]})
    return rows
