"""``mjwarp``: whether MuJoCo Warp (``mujoco_warp`` / ``mjx`` ``impl='warp'``) is usable."""

from __future__ import annotations

from typing import Any, Callable

from flexjax._util.mjx_import import import_mjx
from flexjax.bench.common import short_error
from flexjax.bench.config import BenchConfig
from flexjax.bench.sections.mujoco import c_model

__all__ = ["bench_mjwarp"]


def bench_mjwarp(cfg: BenchConfig, log: Callable[[str], None], deadline: float | None) -> dict:
    """Availability of MuJoCo Warp; benchmarking it needs a warp-capable plant (not yet)."""
    res: dict[str, Any] = {}
    try:
        import mujoco_warp  # noqa: F401

        res["mujoco_warp"] = "installed"
    except Exception as exc:  # noqa: BLE001 - ImportError, or warp failing to load
        res["mujoco_warp"] = f"not installed ({short_error(exc, 200)})"
    try:
        mjx = import_mjx()

        _, _, _, m = c_model(1, cfg.arm.joint_type)
        mjx.put_model(m, impl="warp")
        res["mjx_impl_warp"] = "put_model(impl='warp') works"
    except Exception as exc:  # noqa: BLE001
        res["mjx_impl_warp"] = f"unavailable ({short_error(exc, 300)})"
    res["benchmarked"] = False
    log(f"  mjwarp: {res['mujoco_warp']}; mjx impl='warp': {res['mjx_impl_warp']}")
    return res
