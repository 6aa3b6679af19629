r"""One-link composite arm behind a compliant geared servo (the flexible-joint link, docs/physics.md).

Quanser-style rotary flexible link/joint, linear model. States
``x = [theta, alpha, theta_dot, alpha_dot]``: servo (hub) output angle ``theta``
and deflection ``alpha`` of the link relative to the hub [rad]; input: motor
voltage ``V`` [V]. Two inertias joined by one torsional spring:

    T = 1/2 J_eq theta_dot^2 + 1/2 J_link (theta_dot + alpha_dot)^2
    U = 1/2 K_eff alpha^2
    Q_theta = tau - B_eq theta_dot,      Q_alpha = -B_link alpha_dot
    tau = eta_g K_g eta_m k_t (V - K_g k_m theta_dot) / R_m   (DC motor, inductance neglected)

so that, with ``B_eff = B_eq + eta_g K_g^2 eta_m k_t k_m / R_m`` (viscous + back-EMF),

    J_eq theta_dd = tau_V - B_eff theta_dot + K_eff alpha + B_link alpha_dot
    alpha_dd = -theta_dd - (K_eff alpha + B_link alpha_dot) / J_link

with ``tau_V = eta_g K_g eta_m k_t V / R_m``.

Joint compliance ``kc`` (the published cases 0 = rigid joint, 1, 5): the gearbox is a
torsional spring ``K_joint = K_stiff / kc`` in series with the link stiffness
``K_stiff`` (``kc`` is the gearbox compliance in units of the link compliance).
With no inertia between gearbox output and link root the two springs act as one,

    K_eff = K_stiff K_joint / (K_stiff + K_joint) = K_stiff / (1 + kc),

and ``alpha`` is the total (gearbox + link) deflection. ``kc = 0`` recovers the rigid
joint; the state dimension does not change.

Consistency of the published numbers (documented choice): with ``K_stiff = 0.7883``
N m/rad and payload inertia ``J_link = 0.06751`` kg m^2 the link mode with the hub
held fixed is ``sqrt(K/J_link) / 2 pi = 0.544`` Hz, not the quoted 3.2 Hz. The
quoted 3.2 Hz matches the free-hub two-inertia mode
``sqrt(K (1/J_eq + 1/J_link)) / 2 pi``: 3.145 Hz with the default (Quanser SRV02,
high gear) ``J_eq = 2.08e-3`` kg m^2, exactly 3.2 Hz for ``J_eq = 2.008e-3``. Both
values are kept as given; :func:`link_frequencies` returns both frequencies.
``B_eq = 0.199`` is taken as N m s/rad at the output shaft (units unclear in the source).
"""

from __future__ import annotations

import dataclasses
from typing import ClassVar

import jax
import jax.numpy as jnp
from flax import struct

from flexjax._util import validate
from flexjax._util.validate import is_concrete
from flexjax.plants.linear import LinearState, fold_if_concrete, zoh
from flexjax._util.precision import PHYSICS_MATMUL_PRECISION, check_matmul_precision, exact_matmuls


@struct.dataclass
class FlexJointParams:
    """Parameters of the servo + flexible link (SI).

    Attributes:
      Rm: armature resistance [ohm].
      kt: motor torque constant [N m/A].
      km: back-EMF constant [V s/rad].
      Kg: gear ratio [-].
      eta_g: gearbox efficiency [-].
      eta_m: motor efficiency [-].
      B_eq: equivalent viscous damping at the output shaft [N m s/rad].
      J_eq: hub (servo output) inertia [kg m^2].
      J_link: link + payload inertia about the joint axis [kg m^2].
      K_stiff: link stiffness [N m/rad].
      kc: joint (gearbox) compliance coefficient [-]; K_joint = K_stiff / kc, 0 = rigid.
      B_link: link viscous damping [N m s/rad].
      length: link length [m] (for the tip displacement output).
    """

    Rm: jax.Array = 2.6
    kt: jax.Array = 7.67e-3
    km: jax.Array = 7.67e-3
    Kg: jax.Array = 70.0
    eta_g: jax.Array = 0.9
    eta_m: jax.Array = 0.69
    B_eq: jax.Array = 0.199
    J_eq: jax.Array = 2.08e-3
    J_link: jax.Array = 0.06751
    K_stiff: jax.Array = 0.7883
    kc: jax.Array = 0.0
    B_link: jax.Array = 0.0
    length: jax.Array = 1.0

    @property
    def K_eff(self) -> jax.Array:
        """Series stiffness of gearbox and link K_stiff / (1 + kc) [N m/rad]."""
        return self.K_stiff / (1.0 + self.kc)

    @property
    def torque_gain(self) -> jax.Array:
        """Stall torque per volt eta_g K_g eta_m k_t / R_m [N m/V]."""
        return self.eta_g * self.Kg * self.eta_m * self.kt / self.Rm

    @property
    def B_eff(self) -> jax.Array:
        """Viscous plus back-EMF damping at the output shaft [N m s/rad]."""
        return self.B_eq + self.torque_gain * self.Kg * self.km


def check_params(params: FlexJointParams) -> None:
    """Raise ``ValueError`` if concrete ``params`` are outside the model's range."""
    if not is_concrete(params):
        return
    for name in ("Rm", "kt", "km", "Kg", "J_eq", "J_link", "K_stiff", "length"):
        validate.positive(name, getattr(params, name))
    for name in ("eta_g", "eta_m"):
        validate.in_range(name, getattr(params, name), 0.0, 1.0, lo_open=True)
    for name in ("B_eq", "kc", "B_link"):
        validate.nonnegative(name, getattr(params, name))


def linear_system(params: FlexJointParams):
    """Continuous model ``xdot = A x + B V``.

    Returns:
      (A [4, 4], B [4, 1]) for x = [theta, alpha, theta_dot, alpha_dot] and input
      voltage [V].
    """
    K, Je, Jl, Bl = params.K_eff, params.J_eq, params.J_link, params.B_link
    Be, g = params.B_eff, params.torque_gain
    z = jnp.zeros_like(jnp.asarray(K * Je * Be * g, dtype=jnp.result_type(float)))
    o = z + 1.0
    A = jnp.array(
        [
            [z, z, o, z],
            [z, z, z, o],
            [z, K / Je, -Be / Je, Bl / Je],
            [z, -K * (1.0 / Je + 1.0 / Jl), Be / Je, -Bl * (1.0 / Je + 1.0 / Jl)],
        ]
    )
    B = jnp.stack([z, z, g / Je, -g / Je])[:, None]
    return A, B


def link_frequencies(params: FlexJointParams):
    """Undamped link-mode frequencies [Hz].

    Returns:
      (f_clamped, f_free): hub held fixed ``sqrt(K_eff / J_link) / 2 pi`` and hub
      free ``sqrt(K_eff (1/J_eq + 1/J_link)) / 2 pi``.
    """
    K = params.K_eff
    f_clamped = jnp.sqrt(K / params.J_link) / (2 * jnp.pi)
    f_free = jnp.sqrt(K * (1.0 / params.J_eq + 1.0 / params.J_link)) / (2 * jnp.pi)
    return f_clamped, f_free


@jax.jit(static_argnames="dt")
def _discretize(params: FlexJointParams, dt: float):
    return zoh(*linear_system(params), dt)


@dataclasses.dataclass(frozen=True)
class FlexJointPlant:
    """Flexible-joint servo link on the plant API (exact zero-order-hold step).

    Args:
      control_dt: control period [s].

    Action: motor voltage [1] [V]. State: ``LinearState(x [4], t)``.
    """

    cpu_fusion: ClassVar[bool] = True  # jit its code with XLA's CPU fusion on (flexjax._util.xla_flags)

    control_dt: float = 0.002
    matmul_precision: str | None = PHYSICS_MATMUL_PRECISION  # static: flexjax._util.precision

    def __post_init__(self):
        check_matmul_precision(self.matmul_precision)
        validate.positive("control_dt", self.control_dt)

    @property
    def action_size(self) -> int:
        return 1

    def default_params(self) -> FlexJointParams:
        """Lab-rig class values of the flexible-joint link (see module docstring)."""
        return FlexJointParams()

    @exact_matmuls
    def init(self, params: FlexJointParams, key: jax.Array, x0: jax.Array | None = None) -> LinearState:
        """Rest state (or ``x0`` [4]); ``key`` is unused."""
        check_params(params)
        del key
        dtype = jnp.result_type(float)
        if x0 is None:
            x = jnp.zeros((4,), dtype)
        else:
            if jnp.shape(x0) != (4,):
                raise ValueError(f"x0: expected shape (4,), got {jnp.shape(x0)}")
            x = jnp.asarray(x0, dtype)
        return LinearState(x=x, t=jnp.zeros((), dtype))

    def discretize(self, params: FlexJointParams):
        """Exact ZOH matrices (Ad [4, 4], Bd [4, 1])."""
        # Folded to constants when params are (an experiment's fixed arm): see fold_if_concrete.
        return fold_if_concrete(_discretize, params, self.control_dt)

    @exact_matmuls
    def step(self, params: FlexJointParams, state: LinearState, action: jax.Array) -> LinearState:
        """Advance one control period, voltage ``action`` [1] [V] held constant."""
        Ad, Bd = self.discretize(params)
        u = jnp.reshape(action, (1,))
        return LinearState(x=Ad @ state.x + Bd @ u, t=state.t + self.control_dt)

    @exact_matmuls
    def observe(self, params: FlexJointParams, state: LinearState, action: jax.Array | None = None):
        """Sensors: theta, alpha [rad], rates [rad/s], link_angle theta+alpha [rad],
        tip arc displacement length*(theta+alpha) [m], and, if ``action`` (voltage) is
        given, motor current [A] and output torque [N m]."""
        x = state.x
        y = dict(
            x=x,
            theta=x[0],
            alpha=x[1],
            theta_dot=x[2],
            alpha_dot=x[3],
            link_angle=x[0] + x[1],
            tip=params.length * (x[0] + x[1]),
            t=state.t,
        )
        if action is not None:
            V = jnp.reshape(action, ())
            y["current"] = (V - params.Kg * params.km * x[2]) / params.Rm
            y["torque"] = params.torque_gain * (V - params.Kg * params.km * x[2])
        return y

