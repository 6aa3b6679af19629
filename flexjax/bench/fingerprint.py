"""The environment fingerprint of a benchmark run: device, host and software versions."""

from __future__ import annotations

import os
import platform

import numpy as np

__all__ = ["environment", "package_version"]


def package_version(dist: str) -> str | None:
    """The installed version of distribution ``dist`` (None: not installed)."""
    from importlib import metadata

    try:
        return metadata.version(dist)
    except metadata.PackageNotFoundError:
        return None


def environment() -> dict:
    """Device and software versions."""
    import jax

    dev = jax.devices()[0]
    try:
        import jaxlib

        jaxlib_version = jaxlib.__version__
    except Exception:  # noqa: BLE001
        jaxlib_version = package_version("jaxlib")
    try:
        import mujoco

        mujoco_version = mujoco.__version__
    except ImportError:
        mujoco_version = None
    return {
        "device_kind": dev.device_kind,
        "platform": dev.platform,
        "device_count": jax.device_count(),
        "devices": [str(d) for d in jax.devices()],
        "cpu_count": os.cpu_count(),
        "cpu": platform.processor() or platform.machine(),
        "hostname": platform.node(),
        "versions": {
            "python": platform.python_version(),
            "jax": jax.__version__,
            "jaxlib": jaxlib_version,
            "mujoco": mujoco_version,
            # MJX ships inside the mujoco wheel since 3.x; a separate mujoco-mjx
            # distribution, when installed, is what `from mujoco import mjx` uses.
            "mjx": package_version("mujoco-mjx") or mujoco_version,
            "mujoco_warp": package_version("mujoco-warp") or package_version("mujoco_warp"),
            "brax": package_version("brax"),
            "flax": package_version("flax"),
            "optax": package_version("optax"),
            "numpy": np.__version__,
            "flexjax": package_version("flexjax"),
        },
        "x64": bool(jax.config.jax_enable_x64),
        # CPU timings on a shared machine mean little without the load
        "load_average": list(os.getloadavg()) if hasattr(os, "getloadavg") else None,
    }


