"""Runs the selected sections in order, writing the JSON after each, under one progress bar.

    cfg = BenchConfig(sections=("physics", "modal"), batch_sizes=(1, 64), steps=100)
    result = run_bench(cfg, out="bench.json")      # dict; JSON written after every section

Sections run in :data:`~flexjax.bench.config.SECTIONS` order, so the cheap CPU-only ones finish
first and a time budget cuts the expensive ones. Every timing excludes compilation, which is
reported on its own. Timed runs are a warm-up plus the median of ``repeats`` runs, each ended by
``block_until_ready``. Out-of-memory (XLA ``RESOURCE_EXHAUSTED``) at a batch size is recorded and
stops that sweep; any other error is recorded with its traceback under ``errors`` and the next
section runs.
"""

from __future__ import annotations

import dataclasses
import time
import traceback
from typing import Any, Callable

from flexjax._util.progress import bars_enabled, progress
from flexjax.bench.common import past_deadline, short_error
from flexjax.bench.config import SECTIONS, BenchConfig
from flexjax.bench.fingerprint import environment
from flexjax.bench.sections.compile import bench_compile
from flexjax.bench.sections.grad import bench_grad
from flexjax.bench.sections.mjwarp import bench_mjwarp
from flexjax.bench.sections.modal import bench_modal
from flexjax.bench.sections.mujoco import bench_mujoco
from flexjax.bench.sections.physics import bench_physics
from flexjax.bench.sections.ppo import bench_ppo
from flexjax.bench.sections.steps import bench_steps
from flexjax.bench.sections.trpo import bench_trpo

__all__ = ["run_bench", "summarize"]

_RUNNERS = {
    "modal": bench_modal, "steps": bench_steps, "mujoco": bench_mujoco, "mjwarp": bench_mjwarp, "physics": bench_physics,
    "grad": bench_grad, "trpo": bench_trpo, "ppo": bench_ppo, "compile": bench_compile,
}


def summarize(result: dict) -> dict:
    """Headline numbers: largest MJX batch, MJX / C physics throughput at batch >= 4096."""
    s: dict[str, Any] = {}
    phys = result["sections"].get("physics") or {}
    c = result["sections"].get("mujoco") or {}
    rows = phys.get("rows") or []
    if rows:
        best = max(rows, key=lambda r: r["physics_steps_per_s"])
        s["mjx_largest_batch"] = phys.get("largest_batch")
        s["mjx_best"] = {k: best[k] for k in ("batch", "physics_steps_per_s", "control_steps_per_s")}
        # a diverged (NaN) simulation runs at full speed: never report its throughput unflagged
        s["mjx_all_finite"] = all(r["finite"] for r in rows)
    if rows and c.get("rows"):
        c_best = max(r["physics_steps_per_s"] for r in c["rows"])
        s["c_best_physics_steps_per_s"] = c_best
        big = [r for r in rows if r["batch"] >= 4096]
        if big:
            r = max(big, key=lambda r: r["physics_steps_per_s"])
            s["mjx_over_c_at_batch_ge_4096"] = {"batch": r["batch"], "ratio": r["physics_steps_per_s"] / c_best}
        else:
            s["mjx_over_c_at_batch_ge_4096"] = None
            s["mjx_over_c_best"] = best["physics_steps_per_s"] / c_best
    warp = result["sections"].get("mjwarp") or {}
    if rows and warp.get("rows"):
        # the same batch in both, the flexjax step's rows (and --also-dynamics rows) over MuJoCo Warp's
        ours = {(r.get("dynamics", phys.get("dynamics")), r["batch"]): r["control_steps_per_s"]
                for r in rows + [r for r in phys.get("dynamics_rows", []) if "control_steps_per_s" in r]}
        s["over_mujoco_warp"] = [
            {"dynamics": dyn, "batch": b, "ratio": v / w["control_steps_per_s"]}
            for (dyn, b), v in sorted(ours.items(), key=lambda kv: (str(kv[0][0]), kv[0][1]))
            for w in warp["rows"] if w["batch"] == b]
    return s


def run_bench(cfg: BenchConfig, out=None, log: Callable[[str], None] = print, quiet: bool = False) -> dict:
    """Run the selected sections; return (and, with ``out``, write) the result dict.

    The JSON is rewritten atomically after every section, so a run cut short
    by a wall-clock limit still leaves every finished section on disk.
    ``cfg.float64`` runs it in float64 for this call only (``jax.enable_x64``).
    A progress bar over the sections is drawn on a terminal unless ``quiet``
    (:func:`flexjax._util.progress.progress`); ``log`` lines then print above it.
    """
    import jax

    if cfg.float64:
        with jax.enable_x64(True):
            return _run_bench(cfg, out, log, quiet)
    return _run_bench(cfg, out, log, quiet)


def _run_bench(cfg: BenchConfig, out, log: Callable[[str], None], quiet: bool) -> dict:
    from flexjax._util import io

    t_start = time.perf_counter()
    deadline = t_start + cfg.time_budget_s if cfg.time_budget_s else None
    result: dict[str, Any] = {
        "meta": {**environment(), "started": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
                 "settings": dataclasses.asdict(cfg)},
        "sections": {}, "errors": {}, "skipped_sections": [],
    }
    order = [s for s in SECTIONS if s in cfg.sections]
    with progress(total=len(order), desc="bench", unit="section", quiet=quiet) as bar:
        if log is print and bars_enabled(quiet):
            log = bar.write  # printed lines go above the bar, not through it
        log(f"flexjax bench on {result['meta']['device_kind']} ({result['meta']['platform']}), "
            f"jax {result['meta']['versions']['jax']}, mujoco {result['meta']['versions']['mujoco']}")
        for name in order:
            bar.set_postfix_str(name)
            if past_deadline(deadline):
                result["skipped_sections"].append(name)
                log(f"[{name}] skipped: time budget")
                bar.update()
                continue
            log(f"[{name}]")
            t0 = time.perf_counter()
            try:
                result["sections"][name] = _RUNNERS[name](cfg, log, deadline)
                result["sections"][name]["section_wall_s"] = time.perf_counter() - t0
            except Exception as exc:  # noqa: BLE001 - one failing section must not lose the others
                result["errors"][name] = traceback.format_exc()
                log(f"  {name} failed: {short_error(exc)}")
            result["summary"] = summarize(result)
            result["meta"]["wall_s"] = time.perf_counter() - t_start
            if out is not None:
                io.write_json(out, result)
            bar.update()
    result["meta"]["finished"] = time.strftime("%Y-%m-%dT%H:%M:%S%z")
    if out is not None:
        io.write_json(out, result)
    return result
