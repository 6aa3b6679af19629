"""The benchmark sections, one module each; every one is ``bench_<name>(cfg, log, deadline) -> dict``."""

from flexjax._util.lazy import lazy_exports

_MODULES = """
flexjax.bench.sections.modal: bench_modal
flexjax.bench.sections.steps: bench_steps
flexjax.bench.sections.mujoco: bench_mujoco c_model
flexjax.bench.sections.mjwarp: bench_mjwarp
flexjax.bench.sections.physics: bench_physics physics_inputs servo_step_inputs
flexjax.bench.sections.grad: bench_grad strain_cost
flexjax.bench.sections.trpo: bench_trpo
flexjax.bench.sections.ppo: bench_ppo
flexjax.bench.sections.compile: bench_compile
"""

_EXPORTS, __getattr__, __dir__ = lazy_exports(__name__, _MODULES)
__all__ = [*_EXPORTS]
