"""The settings of one ``flexjax bench`` run (:class:`BenchConfig`) and the choices they take."""

from __future__ import annotations

import dataclasses

from flexjax._util import validate
from flexjax.fit.autodiff import AD_MODES as GRAD_MODES
from flexjax.model.spring_layout import SPRING_LAYOUTS
from flexjax.model.stability import MAX_FORCED_FRACTION
from flexjax.plants import SMALL_SUMS as CHAIN_SUMS
from flexjax.plants.arm_config import ArmConfig

__all__ = ["SECTIONS", "GRAD_WRT", "GRAD_MODES", "MUJOCO_CONTROLS", "CHAIN_SUMS", "BenchConfig", "default_config"]

SECTIONS = ("modal", "steps", "mujoco", "mjwarp", "physics", "grad", "trpo", "ppo", "compile")
GRAD_WRT = ("servo_gains", "tip_mass")
MUJOCO_CONTROLS = ("torque", "pd")


@dataclasses.dataclass(frozen=True)
class BenchConfig:
    """Settings of one benchmark run (all recorded in the JSON).

    Attributes:
      sections: which sections to run (subset of :data:`SECTIONS`).
      arm: the ``sasaki_two_link`` arm and how it is stepped
        (:class:`~flexjax.plants.arm_config.ArmConfig`): its segments, joint type and spring layout
        for every section on the arm; its dynamics (the JSON holds the resolved choice) for the
        physics, grad, trpo, ppo and compile sections; its chain sums for physics and grad; its
        margin (omega_max dt <= 2 margin) for the mujoco, physics and grad sections, so that a
        ratio compares the same step.
      step_margins: the steps section's margins: each one's substeps and its closed-loop
        deviation from a fine step in C MuJoCo (:mod:`flexjax.model.step_accuracy`).
      batch_sizes: MJX physics sweep, ascending; stops at the first OOM.
      steps: control steps (2 ms each) per timed rollout.
      repeats: timed runs after the warm-up (the median is reported).
      per_env_params: the physics sweep vmaps params too (else one shared params).
      compare_batch: batch of the extra physics runs (per-env params vs shared,
        observations on vs off); clipped to the largest batch that fit; 0: none.
      mujoco_batch_sizes: C MuJoCo sweep (None: ``batch_sizes``).
      mujoco_threads: C MuJoCo threads (None: ``os.cpu_count()``).
      mujoco_max_seconds: skip a C batch whose predicted run time exceeds this.
      mujoco_control: ``torque`` (open-loop torques, the brief's) or ``pd`` (the
        actuators become MuJoCo position servos with the servo's kp / kd).
      grad_batch_sizes: batch sizes of the gradient section.
      grad_steps: control steps of the differentiated rollout (1000 = 2 s).
      grad_wrt: ``servo_gains`` (kp, kd) or ``tip_mass``.
      grad_mode: ``reverse`` (``jax.value_and_grad``, ``jax.checkpoint`` per control step) or
        ``forward`` (one tangent per parameter through the plain rollout, :mod:`flexjax.fit.autodiff`).
      rl_num_envs: parallel envs of the PPO / TRPO sections.
      rl_iterations: timed training iterations after the compiling one.
      rl_unroll_length: env steps per env per iteration (PPO unroll, TRPO rollout).
      rl_segments: segments of the RL env (None: ``segments``).
      trpo_value_batch: TRPO value minibatch (the published 64 makes the value
        fit thousands of sequential Adam steps at 4096 envs; see BENCHMARKS.md).
      modal_segments, modal_joint_types, modal_spring_layouts: modal table rows
        (joint types None: ``(joint_type,)``; a fitted row exists only where
        the fitted table has that segment count).
      modal_reference_segments: the "converged" segment model.
      compile_segments: segments of the compile-cache probe (None: ``segments``).
      float64: run JAX in float64.
      time_budget_s: skip sections (and batch sizes) once this much wall time
        has passed since the start (None: no limit).
    """

    sections: tuple[str, ...] = ("modal", "mujoco", "mjwarp", "physics", "grad", "trpo", "ppo")
    arm: ArmConfig = dataclasses.field(default_factory=ArmConfig)
    step_margins: tuple[float, ...] = (0.5, 0.7, 0.85)
    batch_sizes: tuple[int, ...] = (1, 64, 1024, 4096, 16384, 65536)
    steps: int = 100
    repeats: int = 3
    per_env_params: bool = False
    compare_batch: int = 4096
    mujoco_batch_sizes: tuple[int, ...] | None = None
    mujoco_threads: int | None = None
    mujoco_max_seconds: float = 5.0
    mujoco_control: str = "torque"
    grad_batch_sizes: tuple[int, ...] = (1, 64, 1024)
    grad_steps: int = 1000
    grad_wrt: str = "servo_gains"
    grad_mode: str = "reverse"
    rl_num_envs: int = 4096
    rl_iterations: int = 3
    rl_unroll_length: int = 20
    rl_segments: int | None = None
    trpo_value_batch: int = 4096
    modal_segments: tuple[int, ...] = (2, 3, 5, 8, 11)
    modal_joint_types: tuple[str, ...] | None = None
    modal_spring_layouts: tuple[str, ...] = ("uniform", "fitted")
    modal_reference_segments: int = 24
    compile_segments: int | None = None
    float64: bool = False
    time_budget_s: float | None = None

    def __post_init__(self):
        if not self.sections:
            raise ValueError("sections: need at least one")
        for s in self.sections:
            validate.choice("sections", s, SECTIONS)
        if not isinstance(self.arm, ArmConfig):
            raise ValueError(f"arm: expected an ArmConfig, got {self.arm!r}")
        for mg in self.step_margins:
            validate.in_range("step_margins", mg, 0.0, MAX_FORCED_FRACTION, lo_open=True)
        for layout in self.modal_spring_layouts:
            validate.choice("modal_spring_layouts", layout, SPRING_LAYOUTS)
        for name in ("batch_sizes", "grad_batch_sizes", "modal_segments"):
            values = getattr(self, name)
            if not values:
                raise ValueError(f"{name}: need at least one value")
            for v in values:
                validate.integer(name, v, 1)
        if self.mujoco_batch_sizes is not None:
            for v in self.mujoco_batch_sizes:
                validate.integer("mujoco_batch_sizes", v, 1)
        validate.integer("steps", self.steps, 1)
        validate.integer("repeats", self.repeats, 1)
        validate.integer("compare_batch", self.compare_batch, 0)
        if self.mujoco_threads is not None:
            validate.integer("mujoco_threads", self.mujoco_threads, 1)
        validate.positive("mujoco_max_seconds", self.mujoco_max_seconds)
        validate.choice("mujoco_control", self.mujoco_control, MUJOCO_CONTROLS)
        validate.integer("grad_steps", self.grad_steps, 1)
        validate.choice("grad_wrt", self.grad_wrt, GRAD_WRT)
        validate.choice("grad_mode", self.grad_mode, GRAD_MODES)
        validate.integer("rl_num_envs", self.rl_num_envs, 1)
        validate.integer("rl_iterations", self.rl_iterations, 1)
        validate.integer("rl_unroll_length", self.rl_unroll_length, 1)
        if self.rl_segments is not None:
            validate.integer("rl_segments", self.rl_segments, 1, 64)
        validate.integer("trpo_value_batch", self.trpo_value_batch, 1)
        for jt in self.modal_joint_types or ():
            validate.choice("modal_joint_types", jt, ("hinge2", "hinge3", "ball"))
        validate.integer("modal_reference_segments", self.modal_reference_segments, 1, 64)
        if self.compile_segments is not None:
            validate.integer("compile_segments", self.compile_segments, 1, 64)
        if self.time_budget_s is not None:
            validate.positive("time_budget_s", self.time_budget_s)


def default_config() -> BenchConfig:
    return BenchConfig()

