"""``mjwarp``: the same arm stepped by MuJoCo Warp (``mujoco_warp``), the GPU peer, when it is installed.

MuJoCo Warp steps the arm's MJCF (the C model of :func:`~flexjax.bench.sections.mujoco.c_model`)
with its actuators as MuJoCo position servos (the plant servo's kp, kd and torque limit; no
integral term): its own step has no PID servo, and without contacts a step's cost does not
depend on the motion. One control step is ``substeps`` calls of ``mujoco_warp.step``, captured
as one CUDA graph on a GPU (MuJoCo Warp's own way of running: one launch for the whole step).
Before timing, one world is checked against C MuJoCo over the same control steps.
"""

from __future__ import annotations

import statistics
import time
from typing import Any, Callable

import numpy as np

from flexjax._util.mjx_import import import_mjx
from flexjax.bench.common import past_deadline, short_error
from flexjax.bench.config import BenchConfig
from flexjax.bench.sections.mujoco import c_model

__all__ = ["bench_mjwarp"]

CHECK_CONTROL_STEPS = 20  # control steps of the one-world check against C MuJoCo


def _mjx_impl_warp(cfg: BenchConfig) -> str:
    """Whether ``mjx.put_model(impl='warp')`` (MJX's own MuJoCo Warp backend) takes the arm."""
    try:
        mjx = import_mjx()
        _, _, _, m = c_model(1, cfg.arm.joint_type)
        mjx.put_model(m, impl="warp")
        return "put_model(impl='warp') works"
    except Exception as exc:  # noqa: BLE001 - any failure is the answer
        return f"unavailable ({short_error(exc, 300)})"


def bench_mjwarp(cfg: BenchConfig, log: Callable[[str], None], deadline: float | None) -> dict:
    """Control steps/s of MuJoCo Warp on the bench's arm at the physics batch sizes (skipped when not installed)."""
    res: dict[str, Any] = {"benchmarked": False}
    try:
        import warp as wp

        wp.config.quiet = True  # before mujoco_warp loads its modules: no banner, no per-module lines
        import mujoco_warp as mjw
    except Exception as exc:  # noqa: BLE001 - ImportError, or warp failing to load its library
        res["mujoco_warp"] = f"not installed ({short_error(exc, 200)})"
        res["mjx_impl_warp"] = _mjx_impl_warp(cfg)
        log(f"  mjwarp: {res['mujoco_warp']}; mjx impl='warp': {res['mjx_impl_warp']}")
        return res
    import mujoco

    from flexjax.bench.fingerprint import package_version

    wp.init()
    device = wp.get_preferred_device()
    spec, prm, choice, m = c_model(cfg.arm.segments, cfg.arm.joint_type, "pd", cfg.arm.spring_layout, cfg.arm.margin)
    substeps = choice.substeps
    res.update({
        "mujoco_warp": "installed", "versions": {"mujoco_warp": package_version("mujoco-warp"),
                                                 "warp": getattr(wp, "__version__", None)},
        "device": str(device), "device_name": getattr(device, "name", str(device)),
        "segments": cfg.arm.segments, "joint_type": cfg.arm.joint_type, "spring_layout": cfg.arm.spring_layout,
        "substeps": substeps, "physics_dt": choice.physics_dt, "margin": cfg.arm.margin,
        "control_note": "actuators as MuJoCo position servos (kp, kd, torque limit of the plant servo, no "
                        "integral), random held targets in [-0.3, 0.3] rad; one control step = substeps "
                        "mujoco_warp.step calls" + (", captured as one CUDA graph" if device.is_cuda else ""),
        "rows": [], "skipped": [],
    })
    model = mjw.put_model(m)
    rng = np.random.default_rng(0)
    d0 = mujoco.MjData(m)
    mujoco.mj_forward(m, d0)

    def make(batch: int):
        data = mjw.put_data(m, d0, nworld=batch)
        targets = rng.uniform(-0.3, 0.3, (batch, m.nu))
        wp.copy(data.ctrl, wp.array(targets.astype(np.float32), dtype=data.ctrl.dtype, device=device))
        return data, targets

    def control_step(data) -> None:
        for _ in range(substeps):
            mjw.step(model, data)

    def launcher(data) -> Callable[[], None]:
        """One control step as one call: a captured CUDA graph on a GPU, the plain calls elsewhere."""
        control_step(data)  # compiles the kernels (graph capture cannot)
        if not device.is_cuda:
            return lambda: control_step(data)
        with wp.ScopedCapture(device=device) as capture:
            control_step(data)
        return lambda: wp.capture_launch(capture.graph)

    # one world against C MuJoCo: same model, targets and step count
    t0 = time.perf_counter()
    data, targets = make(2)
    step = launcher(data)
    for _ in range(CHECK_CONTROL_STEPS - 1):  # the launcher ran one control step already
        step()
    wp.synchronize_device(device)
    res["first_compile_s"] = time.perf_counter() - t0
    ref = mujoco.MjData(m)
    ref.ctrl[:] = targets[1]
    for _ in range(CHECK_CONTROL_STEPS * substeps):
        mujoco.mj_step(m, ref)
    qpos = data.qpos.numpy()[1]
    res["check_vs_c_mujoco"] = {
        "control_steps": CHECK_CONTROL_STEPS, "max_abs_qpos": float(np.max(np.abs(qpos - ref.qpos))),
        "max_abs_qpos_change": float(np.max(np.abs(ref.qpos - d0.qpos)))}
    log(f"  mjwarp on {device}: one world vs C MuJoCo after {CHECK_CONTROL_STEPS} control steps, "
        f"max |dqpos| {res['check_vs_c_mujoco']['max_abs_qpos']:.2e} (motion {res['check_vs_c_mujoco']['max_abs_qpos_change']:.2e})")

    for b in sorted(cfg.physics_batch_sizes()):
        if past_deadline(deadline):
            res["skipped"].append({"batch": b, "why": "time budget"})
            continue
        try:
            data, _ = make(b)
            t0 = time.perf_counter()
            step = launcher(data)
            wp.synchronize_device(device)
            setup = time.perf_counter() - t0
            times = []
            for _ in range(cfg.repeats):
                t0 = time.perf_counter()
                for _ in range(cfg.steps):
                    step()
                wp.synchronize_device(device)
                times.append(time.perf_counter() - t0)
        except Exception as exc:  # noqa: BLE001 - warp's out-of-memory is a RuntimeError
            res["skipped"].append({"batch": b, "why": short_error(exc, 300)})
            log(f"  mjwarp batch {b}: {short_error(exc, 200)}; sweep stops")
            break
        t = statistics.median(times)
        control = b * cfg.steps / t
        finite = bool(np.all(np.isfinite(data.qpos.numpy())) and np.all(np.isfinite(data.qvel.numpy())))
        res["rows"].append({
            "batch": b, "steps": cfg.steps, "setup_s": setup, "median_s": t, "min_s": min(times), "times_s": times,
            "control_steps_per_s": control, "physics_steps_per_s": control * substeps,
            "sim_s_per_wall_s": control * spec.control_dt, "finite": finite})
        log(f"  mjwarp batch {b:>6}: {t * 1e3:.1f} ms, {control:.3g} control steps/s, "
            f"{control * substeps:.3g} physics steps/s")
        del data, step
    res["benchmarked"] = bool(res["rows"])
    return res
