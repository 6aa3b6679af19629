"""``mujoco``: the same arm in C MuJoCo on all CPU cores (``mujoco.rollout``), and its C model."""

from __future__ import annotations

import os
import statistics
import time
from typing import Any, Callable

import numpy as np

from flexjax.bench.common import past_deadline, sasaki_arm
from flexjax.bench.config import BenchConfig
from flexjax.bench.lock import exclusive_device

__all__ = ["c_model", "bench_mujoco"]


def c_model(segments: int, joint_type: str, control: str = "torque", spring_layout: str = "fitted",
            margin: float = 0.5):
    """The MJX arm's MjModel (same physics step), sensors off as in the MJX substeps.

    ``control='pd'`` turns each motor into a MuJoCo position servo with the
    plant servo's kp and kd and its torque limit (no integral term), so the C
    model runs closed loop; ``'torque'`` keeps plain torque motors.
    """
    import mujoco

    from flexjax.model.mjcf import build_model, use_position_servos
    from flexjax.model.timestep import choose_timestep

    spec, prm = sasaki_arm(segments, joint_type, spring_layout)
    choice = choose_timestep(spec, prm, margin, include_servo=True)
    m = build_model(spec, prm, timestep=choice.physics_dt)
    m.opt.disableflags |= int(mujoco.mjtDisableBit.mjDSBL_SENSOR)
    if control == "pd":
        use_position_servos(m, prm)
    return spec, prm, choice, m


def bench_mujoco(cfg: BenchConfig, log: Callable[[str], None], deadline: float | None) -> dict:
    import mujoco
    from mujoco import rollout as mj_rollout

    spec, prm, choice, m = c_model(cfg.arm.segments, cfg.arm.joint_type, cfg.mujoco_control, cfg.arm.spring_layout, cfg.arm.margin)
    substeps = choice.substeps
    nthread = cfg.mujoco_threads or os.cpu_count() or 1
    nu = m.nu
    d = mujoco.MjData(m)
    mujoco.mj_forward(m, d)
    state_spec = int(mujoco.mjtState.mjSTATE_FULLPHYSICS)
    nstate = mujoco.mj_stateSize(m, state_spec)
    x0 = np.empty(nstate)
    mujoco.mj_getState(m, d, x0, state_spec)
    limit = np.asarray(prm.torque_limit)
    rng = np.random.default_rng(0)

    # Per-step cost of one env on one thread: the floor the batched runs divide.
    d1 = mujoco.MjData(m)
    n_single = max(200, substeps * 50)
    with exclusive_device(log):
        t0 = time.perf_counter()
        for k in range(n_single):
            d1.ctrl[:] = (0.3 * limit * np.sin(2 * np.pi * 2.0 * k * choice.physics_dt)
                          if cfg.mujoco_control == "torque" else 0.2)
            mujoco.mj_step(m, d1)
        single = (time.perf_counter() - t0) / n_single

    res: dict[str, Any] = {
        "segments": cfg.arm.segments, "joint_type": cfg.arm.joint_type, "substeps": substeps, "margin": cfg.arm.margin,
        "physics_dt": choice.physics_dt, "nthread": nthread, "control": cfg.mujoco_control,
        "control_note": (
            "open-loop torques 0.3 x torque_limit x sin(2 pi 2 Hz t + phase) held over each 2 ms control step "
            "(no servo: C MuJoCo has none; without contacts the cost of a step does not depend on the motion)"
            if cfg.mujoco_control == "torque" else
            "actuators as MuJoCo position servos (kp, kd, torque limit of the plant servo, no integral), "
            "random held targets in [-0.3, 0.3] rad"),
        "sensors": "disabled (as in the MJX substep model)",
        "single_thread_mj_step_s": single,
        "single_thread_physics_steps_per_s": 1.0 / single,
        "rows": [], "skipped": [],
    }
    sizes = sorted(cfg.mujoco_batch_sizes or cfg.physics_batch_sizes())
    per_step_estimate = None  # s per (env x physics step) of the last batch
    with mj_rollout.Rollout(nthread=nthread) as roller:
        datas = [mujoco.MjData(m) for _ in range(nthread)]
        for b in sizes:
            if past_deadline(deadline):
                res["skipped"].append({"batch": b, "why": "time budget"})
                continue
            est = (per_step_estimate or single / nthread) * b * substeps * cfg.steps
            if est > cfg.mujoco_max_seconds:
                res["skipped"].append({"batch": b, "why": f"predicted {est:.1f} s > mujoco_max_seconds"})
                continue
            phase = rng.uniform(0, 2 * np.pi, (b, 1))
            targets = rng.uniform(-0.3, 0.3, (b, nu))
            buf = np.empty((b, substeps, nstate))
            sens = np.empty((b, substeps, m.nsensordata))
            ctrl = np.zeros((b, substeps, nu))
            models = [m] * b  # skip_checks: the C call wants one model per rollout
            chunk = max(1, b // (nthread * 10))  # mujoco.rollout's own default

            def run():
                state = np.tile(x0, (b, 1))
                for k in range(cfg.steps):
                    if cfg.mujoco_control == "torque":
                        u = 0.3 * limit * np.sin(2 * np.pi * 2.0 * k * spec.control_dt + phase)
                    else:
                        u = targets
                    ctrl[:] = u[:, None, :]
                    roller.rollout(models, datas, state, ctrl, nstep=substeps, state=buf, sensordata=sens,
                                   skip_checks=True, chunk_size=chunk)
                    state = buf[:, -1, :].copy()
                return state

            # skip_checks passes our buffers straight to C: check them once here
            ref = mj_rollout.rollout(m, mujoco.MjData(m), x0, ctrl[:1], nstep=substeps)[0]
            assert ref.shape == (1, substeps, nstate), ref.shape
            # under the device lock too: these runs use every CPU core, so another bench process's
            # compile beside them would slow C MuJoCo and flatter the ratio (BENCHMARKS.md, the C MuJoCo
            # rows)
            with exclusive_device(log):
                final = run()  # warm-up (thread pool, caches)
                times = []
                for _ in range(cfg.repeats):
                    t0 = time.perf_counter()
                    final = run()
                    times.append(time.perf_counter() - t0)
            t = statistics.median(times)
            control = b * cfg.steps / t
            res["rows"].append({
                "batch": b, "steps": cfg.steps, "median_s": t, "min_s": min(times), "times_s": times,
                "control_steps_per_s": control, "physics_steps_per_s": control * substeps,
                "sim_s_per_wall_s": control * spec.control_dt, "finite": bool(np.all(np.isfinite(final))),
            })
            per_step_estimate = t / (b * substeps * cfg.steps)
            log(f"  mujoco batch {b:>6} ({nthread} threads): {t * 1e3:.1f} ms, {control:.3g} control steps/s, "
                f"{control * substeps:.3g} physics steps/s")
    return res
