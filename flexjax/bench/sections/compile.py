"""``compile``: cold vs persistent-cache compile of one plant step, each in a fresh process."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import tempfile
import time
from typing import Any, Callable

from flexjax.bench.config import BenchConfig

__all__ = ["bench_compile"]


def bench_compile(cfg: BenchConfig, log: Callable[[str], None], deadline: float | None) -> dict:
    """Cold vs cached compile of one preset plant step, each in a fresh process."""
    segments = cfg.compile_segments or cfg.arm.segments
    res: dict[str, Any] = {"segments": segments, "joint_type": cfg.arm.joint_type,
                           "spring_layout": cfg.arm.spring_layout, "runs": []}
    with tempfile.TemporaryDirectory(prefix="flexjax-jax-cache-") as cache:
        env = dict(os.environ)
        env.update(JAX_COMPILATION_CACHE_DIR=cache, JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS="0",
                   JAX_PERSISTENT_CACHE_MIN_ENTRY_SIZE_BYTES="0")
        if cfg.float64:
            env["JAX_ENABLE_X64"] = "1"
        probe = json.dumps({"segments": segments, "joint_type": cfg.arm.joint_type, "dynamics": cfg.arm.dynamics,
                            "spring_layout": cfg.arm.spring_layout})
        for label in ("cold", "cached"):
            t0 = time.perf_counter()
            proc = subprocess.run([sys.executable, "-m", "flexjax.bench.probe", "--compile-probe", probe], env=env,
                                  capture_output=True, text=True, check=False)
            wall = time.perf_counter() - t0
            if proc.returncode != 0:
                raise RuntimeError(f"compile probe ({label}) failed:\n{proc.stderr[-3000:]}")
            row = json.loads(proc.stdout.strip().splitlines()[-1])
            row.update(run=label, process_wall_s=wall)
            res["runs"].append(row)
            log(f"  compile {label}: trace+lower {row['trace_lower_s']:.1f} s, compile {row['compile_s']:.1f} s, "
                f"process {wall:.1f} s")
        res["cache_files"] = len(os.listdir(cache))
    res["dynamics"] = res["runs"][0]["dynamics"]  # as the probe's plant resolved cfg.arm.dynamics
    cold, cached = res["runs"]
    res["targets"] = {"cold_lt_60s": cold["step_total_s"] < 60, "cached_lt_5s": cached["step_total_s"] < 5}
    return res
