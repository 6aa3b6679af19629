"""The settings of one ``flexjax bench`` run (:class:`BenchConfig`) and the choices they take."""

from __future__ import annotations

import dataclasses

from flexjax._util import validate
from flexjax.fit.autodiff import AD_MODES as GRAD_MODES
from flexjax.model.spring_layout import SPRING_LAYOUTS
from flexjax.model.stability import MAX_FORCED_FRACTION
from flexjax.plants import SMALL_SUMS as CHAIN_SUMS
from flexjax.plants import DYNAMICS
from flexjax.plants.arm_config import ArmConfig

__all__ = ["SECTIONS", "GRAD_WRT", "GRAD_MODES", "MUJOCO_CONTROLS", "CHAIN_SUMS", "BenchConfig", "default_config"]

SECTIONS = ("modal", "steps", "mujoco", "mjwarp", "physics", "grad", "trpo", "ppo", "compile")
GRAD_WRT = ("servo_gains", "tip_mass")
MUJOCO_CONTROLS = ("torque", "pd")


def _ints(text: str) -> tuple[int, ...]:
    try:
        return tuple(int(x) for x in text.split(",") if x.strip())
    except ValueError:
        raise ValueError(f"expected comma-separated integers, got {text!r}") from None


def _floats(text: str) -> tuple[float, ...]:
    try:
        return tuple(float(x) for x in text.split(",") if x.strip())
    except ValueError:
        raise ValueError(f"expected comma-separated numbers, got {text!r}") from None


def _strs(text: str) -> tuple[str, ...]:
    return tuple(x.strip() for x in text.split(",") if x.strip())


def _field(default, help: str, **meta):
    """A field with its command-line flag's help (:mod:`flexjax.cli.config_args` derives the flags)."""
    return dataclasses.field(default=default, metadata=dict(help=help, **meta))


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
      batch_sizes: MJX physics sweep, ascending; stops at the first OOM (None: :data:`GPU_BATCH_SIZES`
        on a GPU, :data:`CPU_BATCH_SIZES` elsewhere; :meth:`physics_batch_sizes`).
      steps: control steps (2 ms each) per timed rollout.
      repeats: timed runs after the warm-up (the median is reported).
      per_env_params: the physics sweep vmaps params too (else one shared params).
      also_dynamics: further dynamics the physics sweep times at every batch beside
        ``arm.dynamics`` (same arm, inputs and per-env setting), with their ratio.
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

    sections: tuple[str, ...] = _field(("modal", "mujoco", "mjwarp", "physics", "grad", "trpo", "ppo"),
                                       f"comma-separated: {','.join(SECTIONS)}", parse=_strs)
    arm: ArmConfig = dataclasses.field(default_factory=ArmConfig)
    step_margins: tuple[float, ...] = _field((0.5, 0.7, 0.85), "steps section: margins whose closed-loop error vs a "
                                             "fine step is measured in C MuJoCo", parse=_floats)
    batch_sizes: tuple[int, ...] | None = _field(None, "MJX physics sweep; stops at the first OOM", parse=_ints,
                                                 default_text="1,64,1024,4096,16384,65536 on a GPU, 1,16,64 on a CPU")
    steps: int = _field(100, "control steps (2 ms) per timed rollout")
    repeats: int = _field(3, "timed runs after a warm-up; median reported")
    per_env_params: bool = _field(False, "vmap params in the physics sweep (default shared)", negatable=False)
    compare_batch: int = _field(4096, "batch of the per-env-params and with-observations comparison runs (0: none)")
    also_dynamics: tuple[str, ...] = _field((), "physics sweep: also time these dynamics (e.g. fused) at every batch, "
                                               "in the same process, with the ratio to --dynamics", parse=_strs)
    mujoco_batch_sizes: tuple[int, ...] | None = _field(None, "C MuJoCo sweep (default: --batch-sizes)", parse=_ints)
    mujoco_threads: int | None = _field(None, "C MuJoCo threads (default: all cores)")
    mujoco_max_seconds: float = _field(5.0, "skip C MuJoCo batches predicted to take longer than this per run")
    mujoco_control: str = _field("torque", "C MuJoCo controls: open-loop torques, or MuJoCo position servos with the "
                                           "plant's kp/kd", choices=MUJOCO_CONTROLS)
    grad_batch_sizes: tuple[int, ...] = _field((1, 64, 1024), "batch sizes of the gradient section", parse=_ints)
    grad_steps: int = _field(1000, "control steps of the differentiated rollout (2 s)")
    grad_wrt: str = _field("servo_gains", "what the gradient is taken with respect to", choices=GRAD_WRT)
    grad_mode: str = _field("reverse", "reverse: jax.value_and_grad with jax.checkpoint per control step; forward: "
                                       "one tangent per parameter through the plain rollout (nothing stored; few "
                                       "parameters)", choices=GRAD_MODES)
    rl_num_envs: int = _field(4096, "parallel envs of the PPO / TRPO sections")
    rl_iterations: int = _field(3, "timed training iterations after the compiling one")
    rl_unroll_length: int = _field(20, "env steps per env per iteration")
    rl_segments: int | None = _field(None, "segments of the RL env (default --segments)")
    trpo_value_batch: int = _field(4096, "TRPO value minibatch")
    modal_segments: tuple[int, ...] = _field((2, 3, 5, 8, 11), "modal table segment counts", parse=_ints)
    modal_joint_types: tuple[str, ...] | None = _field(None, "comma-separated (default: --joint-type)", parse=_strs)
    modal_spring_layouts: tuple[str, ...] = ("uniform", "fitted")
    modal_reference_segments: int = _field(24, "segments of the converged modal model")
    compile_segments: int | None = _field(None, "segments of the compile-cache probe (default --segments)")
    float64: bool = _field(False, "run JAX in float64", negatable=False)
    time_budget_s: float | None = _field(None, "seconds; sections / batch sizes not started by then are skipped "
                                               "(JSON is kept per section)", flag="--time-budget",
                                        metavar="SECONDS")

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
            if values is None and name == "batch_sizes":
                continue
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
        for d in self.also_dynamics:
            validate.choice("also_dynamics", d, DYNAMICS)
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


    def physics_batch_sizes(self) -> tuple[int, ...]:
        """``batch_sizes``, or for None the default sweep of the device JAX runs on: up to 65536 on a
        GPU, a few small batches on a CPU (where one run at 1024 envs takes tens of seconds)."""
        if self.batch_sizes is not None:
            return tuple(self.batch_sizes)
        import jax

        return GPU_BATCH_SIZES if jax.default_backend() == "gpu" else CPU_BATCH_SIZES


GPU_BATCH_SIZES = (1, 64, 1024, 4096, 16384, 65536)
CPU_BATCH_SIZES = (1, 16, 64)


def default_config() -> BenchConfig:
    return BenchConfig()

