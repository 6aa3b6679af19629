"""``modal``: bending frequencies per segment count and joint type against Euler-Bernoulli and a
converged model, with the arm's highest mode, its substeps and the C MuJoCo cost of a control step."""

from __future__ import annotations

import time
from typing import Any, Callable

import numpy as np

from flexjax.bench.common import sasaki_arm
from flexjax.bench.config import BenchConfig
from flexjax.bench.sections.mujoco import c_model

__all__ = ["bench_modal"]


def bench_modal(cfg: BenchConfig, log: Callable[[str], None], deadline: float | None) -> dict:
    import mujoco

    from flexjax.model.convergence import clamped_link
    from flexjax.model.params import second_moments
    from flexjax.model.spring_layout import FITTED
    from flexjax.model.timestep import bending_frequencies, cantilever_frequencies

    res: dict[str, Any] = {"link": 1, "reference_segments": cfg.modal_reference_segments, "rows": []}
    for jt in cfg.modal_joint_types or (cfg.arm.joint_type,):
        spec, prm = sasaki_arm(2, jt)
        tip_mass = float(prm.tip_mass)
        ei = float(np.asarray(prm.youngs_modulus)[1] * np.asarray(second_moments(spec, prm))[1, 0])
        mpl = float(np.asarray(prm.link_mass)[1] / np.asarray(prm.link_length)[1])
        eb = cantilever_frequencies(float(np.asarray(prm.link_length)[1]), ei, mpl, tip_mass)
        conv = bending_frequencies(*clamped_link(spec, prm, 1, cfg.modal_reference_segments, tip_mass, jt, "uniform"))
        res.setdefault("euler_bernoulli_hz", {})[jt] = eb.tolist()
        res.setdefault("converged_hz", {})[jt] = conv.tolist()
        for layout in cfg.modal_spring_layouts:
            for n in sorted(cfg.modal_segments):
                if layout == "fitted" and n not in FITTED:
                    continue
                f = bending_frequencies(*clamped_link(spec, prm, 1, n, tip_mass, jt, layout))
                _, _, choice, m = c_model(n, jt, spring_layout=layout)
                d = mujoco.MjData(m)
                k = max(200, 20 * choice.substeps)
                t0 = time.perf_counter()
                for _ in range(k):
                    mujoco.mj_step(m, d)
                step_s = (time.perf_counter() - t0) / k
                row = {
                    "segments": n, "joint_type": jt, "spring_layout": layout, "bending_hz": f.tolist(),
                    "error_vs_euler_bernoulli": (f / eb[: len(f)] - 1).tolist(),
                    "error_vs_converged": (f / conv[: len(f)] - 1).tolist(),
                    "arm_highest_mode_hz": choice.f_max_hz, "substeps": choice.substeps,
                    "physics_dt": choice.physics_dt, "nv": int(m.nv),
                    "c_mj_step_s": step_s, "c_control_step_s": step_s * choice.substeps,
                    "c_realtime_factor_one_core": 0.002 / (step_s * choice.substeps),
                }
                res["rows"].append(row)
                log(f"  modal {jt} {layout:>7} n={n:>2}: {', '.join(f'{x:.2f}' for x in f)} Hz, err vs EB "
                    f"{', '.join(f'{100 * e:+.1f}%' for e in row['error_vs_euler_bernoulli'])}; "
                    f"arm f_max {choice.f_max_hz:.0f} Hz, {choice.substeps} substeps, "
                    f"C {row['c_control_step_s'] * 1e6:.0f} us / control step")
    return res
