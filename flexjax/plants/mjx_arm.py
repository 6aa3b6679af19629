"""The MJX segment-model arm on the one step API.

    plant = ArmPlant(spec, nominal_params, action_mode="target")
    state = plant.init(params, key)
    state = plant.step(params, state, action)   # one control period (substeps inside)
    y     = plant.observe(params, state)

``params`` (:class:`flexjax.model.params.ArmParams`) are written into the
``mjx.Model`` through :func:`flexjax.model.layout.model_arrays`, so each env of a
``vmap`` may carry its own tip mass, stiffness, damping, ... and ``jax.grad``
flows into all of them. ``plant.bind(params)`` does that mapping once and
returns :class:`BoundArmParams`, which ``init``, ``step`` and ``observe`` take in
place of the params (same numbers); the rollouts of :mod:`flexjax.plants.rollout`
and :mod:`flexjax.control.closed_loop` bind the params before their scan
(:func:`flexjax.plants.base.bind`), so the mapping is traced once per rollout,
not in every ``step`` and ``observe``. The static structure (segment count, joint
type) and the physics step come from the spec and the nominal params given at
construction; the step is re-checked for stability there.

Action modes:
  * ``"torque"``: output torques [nj] in N m, clipped to ``torque_limit``.
  * ``"target"``: motor-side target angles [nj] in rad, tracked by the built-in
    PI servo with velocity feedback, evaluated every physics substep
    (conditional-integration anti-windup, torque clipped to ``torque_limit``).

Dynamics (how a substep and the sensors are computed):
  * ``"auto"`` (default): ``"chain"`` for hinge joints (every model the
    builder writes with them is a chain it models), ``"mjx"`` for
    ``joint_type="ball"`` (:func:`resolve_dynamics`). The plant's ``dynamics``
    reads the resolved choice after construction.
  * ``"mjx"``: ``mjx.step``.
  * ``"chain"``: :mod:`flexjax.plants.chain_dynamics`, MuJoCo's Euler step for
    a serial hinge chain by the articulated-body algorithm, on the same
    ``mjx.Model`` (same numbers, checked against C MuJoCo); ``observe``
    computes the same sensors from the same sweeps, so no MJX runs per step
    (``init`` still builds the ``mjx.Data``). Only ``qpos``,
    ``qvel``, ``ctrl`` and ``time`` of ``state.data`` advance; its derived fields
    (frames, mass matrix, ...) are those of the state that came in, so read
    them from ``observe`` or ``mjx.forward``, as after ``mjx.step`` (whose
    derived fields are one substep old) one should anyway.
  * ``"fused"``: the whole control step (every substep and the servo) as one
    kernel, :mod:`flexjax.plants.fused_dynamics` (a Pallas kernel on a GPU,
    ``fused_backend``); the chain step's physics, state and sensors. Forward
    mode only through the GPU kernel (``jax.grad`` needs ``"chain"`` there).
"""

from __future__ import annotations

import dataclasses
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from flexjax._util import validate
from flexjax.model.layout import Layout, model_arrays
from flexjax.model.mjcf import SENSORS_PER_LINK, build_model
from flexjax._util.mjx_import import import_mjx
from flexjax.model.params import ArmParams, section_moduli, validate_params
from flexjax.plants import SMALL_SUMS, chain_dynamics, dynamics_for, fused_dynamics
from flexjax._util.precision import PHYSICS_MATMUL_PRECISION, check_matmul_precision, exact_matmuls
from flexjax.model.spec import ArmSpec
from flexjax.model.timestep import TimestepChoice, choose_timestep

ACTION_MODES = ("torque", "target")


def resolve_dynamics(dynamics: str, spec: ArmSpec) -> str:
    """``"mjx"`` or ``"chain"`` for ``dynamics`` on the arm of ``spec``. ``"auto"`` takes the chain
    step, the faster one (docs/design.md, "the chain step"), for hinge joints: the segment model that
    :func:`flexjax.model.mjcf.build_model` writes is then a serial hinge chain with nothing else
    :func:`flexjax.plants.chain_dynamics.unsupported` names (tests/test_chain_dynamics.py checks it
    for every joint type). Decided from the spec alone, so that no JAX backend starts (``flexjax
    train`` sets XLA's flags from it first)."""
    return dynamics_for(dynamics, spec.joint_type)


@struct.dataclass
class ArmState:
    """State of the MJX arm: MuJoCo data, servo integrator [nj], time [] (s)."""

    data: Any
    servo_integral: jax.Array
    time: jax.Array


@struct.dataclass
class BoundArmParams:
    """Params with the ``mjx.Model`` they map to (:meth:`ArmPlant.bind`); ``init``, ``step`` and
    ``observe`` take it in place of the :class:`~flexjax.model.params.ArmParams`.

    ``model`` is the plant's model with every params-dependent array written (sensors on;
    ``step`` turns them off, a static option). A pytree: it goes through ``jit``, ``vmap``,
    ``grad`` and scans like the params it holds.
    """

    params: ArmParams
    model: Any


@struct.dataclass
class ArmMinimalState:
    """The part of an :class:`ArmState` that determines its future (see ``ArmPlant.minimal_state``)."""

    qpos: jax.Array
    qvel: jax.Array
    ctrl: jax.Array
    data_time: jax.Array
    servo_integral: jax.Array
    time: jax.Array


@dataclasses.dataclass(frozen=True, eq=False)
class ArmPlant:
    """MJX flexible arm (see module docstring).

    Args:
      spec: static structure.
      params: nominal params; they fix the physics step (from the highest mode)
        and the compiled model's defaults. Per-call params override all values.
      action_mode: ``"torque"`` or ``"target"``.
      margin: stability margin of the chosen step (omega_max dt <= 2 margin).
      dynamics: ``"auto"``, ``"mjx"`` or ``"chain"`` (module docstring); ``"auto"`` is replaced by
        the one it resolves to.
      chain_sums: how the chain step writes its 3- and 6-term sums
        (:attr:`flexjax.plants.chain_dynamics.ChainStructure.sums`: ``"reduce"`` or ``"unrolled"``); same
        physics, a different program for XLA (docs/design.md, "the chain step's small sums").
      fused_backend: how ``dynamics="fused"`` runs its kernel
        (:data:`flexjax.plants.fused_dynamics.BACKENDS`; ``"auto"``: Pallas on a GPU, XLA elsewhere).
      fused_program: the shape of that kernel's program
        (:data:`flexjax.plants.fused_dynamics.PROGRAMS`): ``"looped"`` (default: loops over the hinges,
        the same size for any chain, compiles in seconds on a GPU) or ``"unrolled"`` (straight-line per
        substep: too large for Triton at a 22-hinge arm; docs/design.md, "The fused kernel").
    """

    spec: ArmSpec
    params: ArmParams
    action_mode: str = "target"
    margin: float = 0.5
    dynamics: str = "auto"
    chain_sums: str = "reduce"
    fused_backend: str = "auto"
    fused_program: str = "looped"
    matmul_precision: str | None = PHYSICS_MATMUL_PRECISION  # static: flexjax._util.precision

    def __post_init__(self):
        check_matmul_precision(self.matmul_precision)
        validate.choice("action_mode", self.action_mode, ACTION_MODES)
        validate.choice("chain_sums", self.chain_sums, SMALL_SUMS)
        object.__setattr__(self, "dynamics", resolve_dynamics(self.dynamics, self.spec))
        validate_params(self.spec, self.params)
        if self.spec.clamped:
            raise ValueError("spec.clamped: a clamped link has no actuated joints; use it for modal analysis only")
        mjx = import_mjx()

        # one model: the modal analysis that chooses the step reads it, then it takes that step
        mj_model = build_model(self.spec, self.params, timestep=self.spec.control_dt)
        choice = choose_timestep(self.spec, self.params, self.margin, include_servo=self.action_mode == "target",
                                 model=mj_model)
        mj_model.opt.timestep = choice.physics_dt
        layout = Layout.of(self.spec)
        sensor_model = mjx.put_model(mj_model)
        # Stepping needs no sensors; observe() evaluates them once per control step.
        import mujoco

        step_model = sensor_model.replace(
            opt=sensor_model.opt.replace(disableflags=sensor_model.opt.disableflags | mujoco.mjtDisableBit.mjDSBL_SENSOR)
        )
        chain = (chain_dynamics.chain_structure(mj_model, sums=self.chain_sums)
                 if self.dynamics in ("chain", "fused") else None)
        fused = None
        if self.dynamics == "fused":
            validate.choice("fused_backend", self.fused_backend, fused_dynamics.BACKENDS)
            validate.choice("fused_program", self.fused_program, fused_dynamics.PROGRAMS)
            fused = fused_dynamics.fused_structure(mj_model, chain, choice.substeps, self.action_mode,
                                                   layout.motor_qpos(), layout.motor_dofs(), self.fused_program)
        site_ids = {
            "tip": mj_model.site("tip").id,
            "gauge": [mj_model.site(f"link{i}_gauge").id for i in range(self.spec.n_links)],
            "root": [mj_model.site(f"link{i}_root").id for i in range(self.spec.n_links)],
        }
        for name, value in dict(
            timestep_choice=choice, mj_model=mj_model, layout=layout, _sensor_model=sensor_model,
            _step_model=step_model, _site_ids=site_ids, _chain=chain, _fused=fused,
        ).items():
            object.__setattr__(self, name, value)

    # --- static facts ----------------------------------------------------------
    @property
    def control_dt(self) -> float:
        return self.spec.control_dt

    @property
    def substeps(self) -> int:
        return self.timestep_choice.substeps

    @property
    def physics_dt(self) -> float:
        return self.timestep_choice.physics_dt

    @property
    def action_size(self) -> int:
        return self.spec.n_joints

    @property
    def cpu_fusion(self) -> bool:
        """Whether a jit of this plant's code may turn XLA's CPU fusion on (:func:`flexjax._util.xla_flags.compiler_options`):
        the chain dynamics has no MJX tree scans, whose fusion is exponential in the chain depth."""
        return self.dynamics in ("chain", "fused")

    def default_params(self) -> ArmParams:
        return self.params

    def check_params(self, params: ArmParams | BoundArmParams, what: str = "params") -> None:
        """Refuse params this plant cannot simulate faithfully; raise ``ValueError`` naming the field.

        Every field in range (:func:`flexjax.model.params.validate_params`: finite, masses >= 0,
        lengths > 0, ...), and the physics step, chosen from the plant's own params, still stable
        for these: their highest mode (servo feedback included) must not need more substeps than
        the plant takes. Skipped for traced params (under ``jit`` / ``grad``: call it on the
        concrete params first, as :func:`flexjax.plants.rollout.rollout` and the reach env do).
        """
        if isinstance(params, BoundArmParams):
            params = params.params
        if not validate.is_concrete(params):
            return
        validate_params(self.spec, params)
        if self.spec.physics_dt is not None:  # a forced step: choose_timestep refuses an unstable one
            choose_timestep(self.spec, params, self.margin, include_servo=self.action_mode == "target")
            return
        need = choose_timestep(self.spec, params, self.margin, include_servo=self.action_mode == "target")
        if need.substeps > self.substeps:
            raise ValueError(
                f"{what}: their highest mode ({need.omega_max / (2 * np.pi):.1f} Hz, servo feedback included) "
                f"needs {need.substeps} physics substeps per control step at margin {self.margin}, but this plant "
                f"takes {self.substeps} (chosen for the params it was built with); build the plant with these "
                "params (ArmPlant(spec, params)) or with the stiffest params it will simulate")

    # --- params -> model ---------------------------------------------------------
    def bind(self, params: ArmParams | BoundArmParams) -> BoundArmParams:
        """``params`` with the model they map to, computed once (traceable; a :class:`BoundArmParams`
        is returned as it is). ``step`` and ``observe`` of the result give the numbers of ``params``."""
        if isinstance(params, BoundArmParams):
            return params
        return BoundArmParams(params=params, model=self._mapped(self._sensor_model, params))

    def model(self, params: ArmParams | BoundArmParams, with_sensors: bool = False):
        """``mjx.Model`` with every params-dependent array replaced (traceable); for
        :class:`BoundArmParams` the bound one (sensors off unless ``with_sensors``)."""
        return self._unbind(params, with_sensors)[1]

    def _unbind(self, params, with_sensors: bool):
        """(ArmParams, model) of params or bound params; the mapping runs only for plain params."""
        if isinstance(params, BoundArmParams):
            model = params.model
            if not with_sensors:
                model = model.replace(opt=model.opt.replace(disableflags=self._step_model.opt.disableflags))
            return params.params, model
        return params, self._mapped(self._sensor_model if with_sensors else self._step_model, params)

    def _mapped(self, base, params: ArmParams):
        arr = model_arrays(self.spec, params, self.layout)
        site_pos = base.site_pos.at[self._site_ids["tip"], 2].set(arr["tip_site_z"])
        site_pos = site_pos.at[jnp.array(self._site_ids["gauge"]), 2].set(arr["gauge_site_z"])
        dtype = base.body_mass.dtype
        cast = lambda x: jnp.asarray(x, dtype)  # noqa: E731
        return base.replace(
            body_mass=cast(arr["body_mass"]),
            body_inertia=cast(arr["body_inertia"]),
            body_ipos=cast(arr["body_ipos"]),
            body_pos=cast(arr["body_pos"]),
            jnt_stiffness=cast(arr["jnt_stiffness"]),
            dof_damping=cast(arr["dof_damping"]),
            dof_armature=cast(arr["dof_armature"]),
            site_pos=cast(site_pos),
            opt=base.opt.replace(gravity=cast(params.gravity)),
        )

    # --- the step API ----------------------------------------------------------------
    @exact_matmuls
    def init(self, params: ArmParams | BoundArmParams, key: jax.Array | None = None, qpos=None) -> ArmState:
        """Rest state at the reference posture (all joint angles zero) or ``qpos``; ``params``
        plain or bound (:meth:`bind`)."""
        mjx = import_mjx()

        del key  # deterministic; randomise through params or qpos
        data = mjx.make_data(self.model(params))
        # make_data commits its arrays to a device; step() outputs are
        # uncommitted. Mixing the two makes jit compile step() twice.
        data = jax.tree_util.tree_map(_uncommitted, data)
        if qpos is not None:
            data = data.replace(qpos=jnp.asarray(qpos, data.qpos.dtype))
        nj = self.spec.n_joints
        return ArmState(data=data, servo_integral=jnp.zeros(nj, data.qpos.dtype), time=jnp.zeros((), data.qpos.dtype))

    # --- the state a gradient checkpoint saves (flexjax.plants.rollout) -----------------------
    def minimal_state(self, state: ArmState) -> ArmMinimalState:
        """What ``step`` and ``observe`` read from a state: positions, velocities, the last
        torques (``observe``'s forward pass applies them), times and the servo integrator.

        Every other ``mjx.Data`` field (frames, inertias, the mass matrix, ...)
        is recomputed from these by the next ``mjx.forward``; saving only this
        per control step is what keeps a rollout's gradient memory small.
        """
        d = state.data
        return ArmMinimalState(qpos=d.qpos, qvel=d.qvel, ctrl=d.ctrl, data_time=d.time,
                               servo_integral=state.servo_integral, time=state.time)

    def restore_state(self, params: ArmParams | BoundArmParams, m: ArmMinimalState) -> ArmState:
        """The state that :meth:`minimal_state` came from, as far as ``step`` and ``observe`` see it."""
        data = self.init(params).data.replace(qpos=m.qpos, qvel=m.qvel, ctrl=m.ctrl, time=m.data_time)
        return ArmState(data=data, servo_integral=m.servo_integral, time=m.time)

    def motor_angles(self, data) -> jax.Array:
        return data.qpos[jnp.array(self.layout.motor_qpos())]

    def link_angles(self, data) -> jax.Array:
        """Output-side joint angles [nj] = motor angle + drive twist."""
        q = self.motor_angles(data)
        if self.spec.drive_compliance:
            q = q + data.qpos[jnp.array(self.layout.drive_qpos())]
        return q

    def _servo(self, params, integral, target, data):
        motor_dofs = jnp.array(self.layout.motor_dofs())
        error = target - self.motor_angles(data)
        new_integral = integral + error * self.physics_dt
        raw = params.servo_kp * error + params.servo_ki * new_integral - params.servo_kd * data.qvel[motor_dofs]
        torque = jnp.clip(raw, -params.torque_limit, params.torque_limit)
        # Anti-windup: freeze the integrator while the output saturates.
        saturated = jnp.abs(raw) > params.torque_limit
        return torque, jnp.where(saturated, integral, new_integral)

    @exact_matmuls
    def step(self, params: ArmParams | BoundArmParams, state: ArmState, action: jax.Array) -> ArmState:
        """Advance one control period: ``substeps`` MJX steps with a held action [nj]; ``params``
        plain or bound (:meth:`bind`: the params->model mapping is then not traced again)."""
        mjx = import_mjx()

        params, model = self._unbind(params, with_sensors=False)
        action = jnp.asarray(action, state.data.qpos.dtype)

        def torque_of(data, integral):
            if self.action_mode == "torque":
                return jnp.clip(action, -params.torque_limit, params.torque_limit), integral
            return self._servo(params, integral, action, data)

        if self.dynamics == "fused":
            d = state.data
            p = fused_dynamics.pack_params(self._fused, model, params.servo_kp, params.servo_ki, params.servo_kd,
                                           params.torque_limit)
            s = fused_dynamics.pack_state(d.qpos, d.qvel, d.ctrl, state.servo_integral, d.time)
            s = fused_dynamics.control_step(self._fused, p, s, action, backend=self.fused_backend)
            qpos, qvel, ctrl, integral, t = fused_dynamics.unpack_state(self._fused, s)
            data = d.replace(qpos=qpos, qvel=qvel, ctrl=ctrl, time=t)
        elif self.dynamics == "chain":
            # only what the chain step reads and writes is carried through the substeps
            def substep(carry, _):
                qpos, qvel, _, t, integral = carry
                torque, integral = torque_of(state.data.replace(qpos=qpos, qvel=qvel), integral)
                qpos, qvel, t = chain_dynamics.euler_step(model, self._chain, qpos, qvel, torque, t)
                return (qpos, qvel, torque, t, integral), None

            d = state.data
            (qpos, qvel, ctrl, t, integral), _ = jax.lax.scan(
                substep, (d.qpos, d.qvel, d.ctrl, d.time, state.servo_integral), None, length=self.substeps)
            data = d.replace(qpos=qpos, qvel=qvel, ctrl=ctrl, time=t)
        else:
            def substep(carry, _):
                data, integral = carry
                torque, integral = torque_of(data, integral)
                data = mjx.step(model, data.replace(ctrl=torque))
                return (data, integral), None

            (data, integral), _ = jax.lax.scan(substep, (state.data, state.servo_integral), None, length=self.substeps)
        return ArmState(data=data, servo_integral=integral, time=state.time + self.control_dt)

    @exact_matmuls
    def observe(self, params: ArmParams | BoundArmParams, state: ArmState) -> dict[str, jax.Array]:
        """Sensors at the current state; ``params`` plain or bound (:meth:`bind`).

        Returns a dict:
          ``q`` [nj] output-side joint angles (rad), ``q_motor`` [nj] encoder
          angles, ``qd`` [nj] output-side rates (rad/s), ``strain`` [nl, 2]
          root bending strain eps = M / (Z E) from the root torque sensor
          (column 0: bending in the y direction, moment about x; column 1: x),
          ``strain_paper`` [nl] the paper's force-sensor formula
          eps = Fy * strain_lever / (Z E) (Z = pi d^3 / 32 for a round rod),
          ``force`` [nl, 3] and ``torque`` [nl, 3] raw root sensors (site frame),
          ``tip`` [3] and ``tip_vel`` [3] (world, m and m/s), ``time`` [] s.

        Signs. The sensors give the force and moment that link i receives at
        its root from the body below, in the root frame (z along the link, x the
        axis of its last pitch joint, y = z x x). So, with "bent toward +y" for
        the link's distal part displaced along +y (the -y face in tension, the
        +y face in compression):

          * ``strain[i, 0]`` > 0: the -y face in tension (bent toward +y);
          * ``strain[i, 1]`` > 0: the +x face in tension (bent toward -x);
          * ``strain_paper[i]`` > 0: the +y face in tension, for a load across
            the link (gravity, a quasi-static swing): it has the opposite sign
            of ``strain[i, 0]`` under such a load.

        E.g. a positive shoulder pitch leans the arm toward -y, gravity bends
        link 1 further that way: ``strain_paper[0]`` > 0, ``strain[0, 0]`` < 0.
        (tests/test_static_strain.py checks each sign against which face the
        first segment spring opens.) The source's strain gauge reads the
        opposite sign of ``strain_paper`` for the same move (docs/train.md).
        """
        params, model = self._unbind(params, with_sensors=True)
        data = state.data
        nl = self.spec.n_links
        if self.dynamics in ("chain", "fused"):
            ids = self._site_ids
            r = chain_dynamics.site_sensors(model, self._chain, data.qpos, data.qvel, data.ctrl,
                                            ids["gauge"] + ids["root"] + [ids["tip"]])
            force, torque, tip, tip_vel = r["force"][:nl], r["torque"][nl : 2 * nl], r["pos"][-1], r["linvel"][-1]
        else:
            mjx = import_mjx()
            # mjx.forward returns before sensor_acc when there are no constraints,
            # so the force/torque sensors are evaluated explicitly.
            sensordata = mjx.sensor_acc(model, mjx.forward(model, data)).sensordata
            per_link = sensordata[: nl * SENSORS_PER_LINK].reshape(nl, SENSORS_PER_LINK)
            force, torque = per_link[:, :3], per_link[:, 3:]
            tip = sensordata[nl * SENSORS_PER_LINK : nl * SENSORS_PER_LINK + 3]
            tip_vel = sensordata[nl * SENSORS_PER_LINK + 3 : nl * SENSORS_PER_LINK + 6]
        ez = params.youngs_modulus[:, None] * section_moduli(self.spec, params)
        strain = jnp.stack([torque[:, 0], torque[:, 1]], axis=-1) / ez
        strain_paper = force[:, 1] * params.strain_lever / ez[:, 0]
        motor_dofs = jnp.array(self.layout.motor_dofs())
        qd = data.qvel[motor_dofs]
        if self.spec.drive_compliance:
            qd = qd + data.qvel[jnp.array(self.layout.drive_dofs())]
        return dict(
            q=self.link_angles(data), q_motor=self.motor_angles(data), qd=qd, strain=strain,
            strain_paper=strain_paper, force=force, torque=torque, tip=tip, tip_vel=tip_vel, time=state.time,
        )


def _uncommitted(x):
    if isinstance(x, jax.core.Tracer) or not isinstance(x, jax.Array):
        return x
    return jnp.array(np.asarray(x))


def make_plant(spec: ArmSpec, params: ArmParams, **kwargs) -> ArmPlant:
    """Build an :class:`ArmPlant`; kwargs as its constructor."""
    return ArmPlant(spec, params, **kwargs)


def as_numpy_params(params: ArmParams) -> ArmParams:
    """Params with numpy leaves (for builders and validation)."""
    return jax.tree_util.tree_map(np.asarray, params)


__all__ = ["ArmPlant", "ArmState", "BoundArmParams", "make_plant", "TimestepChoice", "as_numpy_params"]
