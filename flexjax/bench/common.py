"""What the benchmark sections share: the arm and env they build, out-of-memory handling, the time budget."""

from __future__ import annotations

import dataclasses
import gc
import time

__all__ = ["is_oom", "short_error", "stop_sweep_on_oom", "past_deadline", "sasaki_arm", "reach_env"]


def is_oom(exc: BaseException) -> bool:
    """Whether ``exc`` is XLA running out of device memory."""
    text = f"{type(exc).__name__}: {exc}"
    return any(s in text for s in ("RESOURCE_EXHAUSTED", "Out of memory", "out of memory", "OOM"))


def stop_sweep_on_oom(exc: BaseException, res: dict, batch: int, what: str, log) -> None:
    """Record an out-of-memory batch in ``res`` (the caller then stops its sweep); re-raise anything else."""
    if not is_oom(exc):
        raise exc
    res["oom"] = {"batch": batch, "error": short_error(exc)}
    log(f"  {what} batch {batch}: out of memory, sweep stops")
    gc.collect()


def short_error(exc: BaseException, limit: int = 600) -> str:
    """``Type: message``, cut to ``limit`` characters."""
    text = f"{type(exc).__name__}: {exc}"
    return text if len(text) <= limit else text[:limit] + " ..."


def past_deadline(deadline: float | None) -> bool:
    """Whether the ``time.perf_counter()`` deadline (None: none) has passed."""
    return deadline is not None and time.perf_counter() > deadline


def sasaki_arm(segments: int, joint_type: str, spring_layout: str = "fitted"):
    """``(spec, params)`` of the ``sasaki_two_link`` preset the sections measure."""
    from flexjax.model.params import sasaki_two_link

    return sasaki_two_link(segments=segments, joint_type=joint_type, spring_layout=spring_layout)


def reach_env(cfg):
    """The reach env of the RL sections: the bench's arm, with ``rl_segments`` if given."""
    from flexjax.rl.envs.reach import ReachConfig, ReachEnv

    arm = dataclasses.replace(cfg.arm, segments=cfg.rl_segments or cfg.arm.segments)
    return ReachEnv(ReachConfig(arm=arm))
