"""Timed runs (a warm-up, then the median of repeats) and what XLA reports of memory."""

from __future__ import annotations

import statistics
import time
from typing import Any, Callable

from flexjax.bench.lock import exclusive_device

__all__ = ["timed_runs", "block", "memory_analysis", "peak_bytes"]


def block(tree):
    """``jax.block_until_ready(tree)``."""
    import jax

    return jax.block_until_ready(tree)


def timed_runs(run: Callable[[], Any], repeats: int, log: Callable[[str], None] | None = None) -> dict:
    """Warm-up + ``repeats`` timed calls of ``run`` (which must block), under :func:`exclusive_device`.
    With ``log``, the warm-up's time is logged as soon as it is known (for calls of a minute, whose
    timed repeat a stage limit may cut off)."""
    with exclusive_device(log):
        t0 = time.perf_counter()
        run()
        if log is not None:
            log(f"  warm-up call {time.perf_counter() - t0:.3f} s")
        times = []
        for _ in range(repeats):
            t0 = time.perf_counter()
            run()
            times.append(time.perf_counter() - t0)
    return {"median_s": statistics.median(times), "min_s": min(times), "times_s": times}


def memory_analysis(compiled) -> dict | None:
    """Per-executable memory (bytes) from XLA; deterministic, unlike the process peak."""
    try:
        m = compiled.memory_analysis()
    except Exception:  # noqa: BLE001 - not every backend implements it
        return None
    if m is None:
        return None
    out = {}
    for k in ("argument_size_in_bytes", "output_size_in_bytes", "temp_size_in_bytes",
              "alias_size_in_bytes", "generated_code_size_in_bytes"):
        v = getattr(m, k, None)
        if v is not None:
            out[k] = int(v)
    return out


def peak_bytes() -> int | None:
    """Process-wide peak device memory so far (cumulative; never reset by JAX)."""
    import jax

    try:
        stats = jax.devices()[0].memory_stats()
    except Exception:  # noqa: BLE001
        return None
    return int(stats["peak_bytes_in_use"]) if stats and "peak_bytes_in_use" in stats else None
