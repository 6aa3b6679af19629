"""``steps``: closed-loop accuracy of larger physics steps in C MuJoCo."""

from __future__ import annotations

from typing import Callable

from flexjax.bench.common import sasaki_arm
from flexjax.bench.config import BenchConfig

__all__ = ["bench_steps"]


def bench_steps(cfg: BenchConfig, log: Callable[[str], None], deadline: float | None) -> dict:
    """Accuracy of larger physics steps (:func:`flexjax.model.step_accuracy.step_margin_errors`)."""
    from flexjax.model.step_accuracy import step_margin_errors

    spec, prm = sasaki_arm(cfg.arm.segments, cfg.arm.joint_type, cfg.arm.spring_layout)
    res = step_margin_errors(spec, prm, margins=tuple(sorted(cfg.step_margins)))
    res.update(segments=cfg.arm.segments, joint_type=cfg.arm.joint_type, spring_layout=cfg.arm.spring_layout)
    for r in res["rows"]:
        log(f"  margin {r['margin']:.2f}: {r['substeps']:>3} substeps (omega dt {r['stability_number']:.2f}), "
            f"vs {res['reference_substeps']} substeps: tip {r['tip_max_m'] * 1e3:.3f} mm max, "
            f"root moment {100 * r['moment_rel_rms']:.3f} % RMS")
    return res
