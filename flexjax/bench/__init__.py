"""bench: the benchmark sections behind ``flexjax bench`` (a table and JSON).

Sections (each selectable, run in this order so the cheap CPU-only ones finish first and a time
budget cuts the expensive ones), one module each under :mod:`flexjax.bench.sections`:

* ``modal``     segment count x joint type: first 3 bending frequencies of the
                clamped link 2 vs Euler-Bernoulli and vs a converged (24-segment)
                model, highest mode of the arm, substeps, and the C MuJoCo cost of
                one control step, so a faster discretisation is never bought with
                wrong physics unknowingly (numpy / C MuJoCo only).
* ``steps``     closed-loop accuracy of larger physics steps in C MuJoCo.
* ``mujoco``    the same arm in C MuJoCo on all CPU cores (``mujoco.rollout``).
* ``mjwarp``    whether MuJoCo Warp (``mujoco_warp`` / ``mjx`` ``impl='warp'``) is usable.
* ``physics``   MJX throughput of ``jit(vmap(rollout))`` per batch size.
* ``grad``      one gradient of a closed-loop strain cost through a 2 s rollout.
* ``trpo``, ``ppo``  training throughput on :class:`~flexjax.rl.envs.reach.ReachEnv`.
* ``compile``   cold vs persistent-cache compile time of one plant step, each in
                a fresh subprocess (the cache only helps a *new* process).

The rest of the package: :mod:`~flexjax.bench.config` (:class:`BenchConfig`),
:mod:`~flexjax.bench.runner` (:func:`run_bench`), :mod:`~flexjax.bench.table` (:func:`format_table`),
:mod:`~flexjax.bench.fingerprint` (the device and versions recorded), :mod:`~flexjax.bench.lock`
(one timed run at a time on a shared machine), :mod:`~flexjax.bench.timing` and
:mod:`~flexjax.bench.probe` (the compile probe's fresh process).
"""

from flexjax._util.lazy import lazy_exports

_MODULES = """
flexjax.bench.config: BenchConfig SECTIONS
flexjax.bench.runner: run_bench summarize
flexjax.bench.table: format_table
flexjax.bench.fingerprint: environment
flexjax.bench.lock: exclusive_device
flexjax.bench.timing: timed_runs
"""

_EXPORTS, __getattr__, __dir__ = lazy_exports(__name__, _MODULES)
__all__ = [*_EXPORTS]
