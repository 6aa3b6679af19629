r"""Truncated modal model of a one-link flexible arm (the modal beam, docs/physics.md).

A uniform Euler-Bernoulli beam of length ``L``, bending stiffness ``EI`` and
linear density ``rho`` is clamped to a hub of inertia ``hub_inertia`` that turns on a
pin at ``x = 0``; a point tip mass ``tip_mass`` (no rotary inertia) sits at
``x = L``. Motion is in a horizontal plane (no gravity), deflections are small.
With ``y(x, t)`` the lateral displacement measured from the fixed line through
the pin, the hub angle is ``y'(0, t)`` and the actuator torque ``tau`` acts on it:

    rho y_tt + EI y_xxxx = 0,                       0 < x < L
    y(0) = 0,   hub_inertia y_xtt(0) - EI y_xx(0) = tau   (hub)
    EI y_xx(L) = 0,   tip_mass y_tt(L) - EI y_xxx(L) = 0 (tip)

Two formulations (``ModalBeamParams.formulation``) differ in where the hub
inertia enters:

* ``"pinned"`` (default; the source's model: "the mode shapes and the
  corresponding natural frequencies for the pinned-tip mass beam are derived
  and used in this study"): assumed modes of the pinned-free beam with tip mass
  (``mu_h = 0`` below). The hub's lumped inertia enters through the rigid-body
  mode only (its kinetic energy is taken as ``hub_inertia theta_t^2 / 2``), so the
  flexible frequencies and shapes do not depend on ``hub_inertia``; the flexible modes
  are orthogonal to the rigid mode ``x`` in ``int rho f g dx + tip_mass f(L) g(L)``.
  The torque still does work on the root slope ``y'(0)`` (so the flexible modes
  are driven), and the hub angle and rate outputs are that slope and its rate.
* ``"coupled"``: the beam clamped to a free hub of inertia ``hub_inertia`` (the
  boundary-value problem above, solved exactly): the hub inertia also enters
  every flexible mode through the root condition. Its flexible frequencies fall
  with ``hub_inertia`` from the pinned-free ones (``hub_inertia -> 0``) to the clamped-free
  ones (``hub_inertia -> inf``: the hub then cannot turn in a mode).

Both share the rigid mode. Their flexible modes agree while ``mu_h lam_i^3 << 1``
(``mu_h = hub_inertia / (rho L^3)``: the hub's inertia small against the beam's at the
mode's wavelength), so they part first in the higher modes. For the published beam
(``mu_h = 3.27e-3``, ``mu_t = 0.25``) the pinned model's first three flexible
frequencies are 15.88, 55.30, 120.00 rad/s and the coupled model's 15.31, 47.24,
87.00 rad/s (3.6, 14.6, 27.5 % lower).

Mode set of the coupled model: the *unconstrained* ("pinned-free with hub
inertia") modes. The eigenfunctions of the homogeneous problem are the rigid
mode ``x`` (frequency 0) and flexible modes ``phi_i`` whose ``beta_i L =
lambda_i`` solve the frequency equation det M(lambda) = 0 for ``phi(xi) = c0 sin(lam xi) + c1 cos(lam xi) +
c2 exp(-lam xi) + c3 exp(-lam (1 - xi))`` (``xi = x / L``; the exponential basis keeps
the 4x4 matrix well conditioned) with rows

    phi(0) = 0
    phi''(0) + mu_h lam^3 phi'(0) = 0          mu_h = hub_inertia / (rho L^3)
    phi''(1) = 0
    phi'''(1) + mu_t lam phi(1) = 0             mu_t = tip_mass / (rho L)

(derivatives in xi) and ``omega_i = lam_i^2 sqrt(EI / (rho L^4))``. All modes are
orthogonal in the mass inner product ``<f, g> = hub_inertia f'(0) g'(0) +
int rho f g dx + tip_mass f(L) g(L)``, so with ``y = x theta + sum_i phi_i(x) q_i``
and each ``phi_i`` scaled to unit generalised mass ``<phi_i, phi_i> = 1``
(``phi_i`` in 1/sqrt(kg), ``q_i`` in m sqrt(kg)), the equations decouple (the
pinned formulation: the same with ``hub_inertia = 0`` in the frequency equation and
the inner product, and ``hub_inertia`` kept in ``J_tot``):

    J_tot theta_tt = tau,          J_tot = hub_inertia + rho L^3 / 3 + tip_mass L^2
    q_i,tt + 2 zeta omega_i q_i,t + omega_i^2 q_i = phi_i'(0) tau

(the torque does work on the hub slope ``y'(0) = theta + sum phi_i'(0) q_i``).
``theta`` is therefore the rigid-mode coordinate, not the hub angle; the hub angle
is ``theta + sum phi_i'(0) q_i``. Modal damping ``zeta`` acts on the flexible modes
only. Outputs: tip ``y_t = L theta + sum phi_i(L) q_i`` (C row), its rate (G row),
and the surface strain at the gauge ``eps = (h/2) y''(x_g) = (h/2) sum phi_i''(x_g)
q_i`` (Cs row; the axial strain of the face on the -y side, the side that trails a
positive rotation, tensile positive). The gauge sits at ``x_g = gauge_x``, by
default 0.02 m from the pin (the MJX preset's ``strain_lever``): the pinned-free
modes have no curvature at the pin (``phi_i''(0) = 0``), so a gauge on the pin
would read nothing of the vibration in the pinned formulation (the root moment
of that model is the rigid mode's ``J_beam tau / J_tot`` alone).

The sign of each mode is fixed by ``phi_i(L) > 0``.

Root finding is done in JAX (grid scan for sign changes, bisection, then one
Newton step whose derivative is the implicit-function derivative
``d lam / d p = -(dD/dp) / (dD/dlam)``), so natural frequencies, mode shapes, the
state-space model and the exact ZOH step are all jit-, vmap- and grad-able in the
parameters. The scan starts at ``lam = 0.05`` (below that the rigid root at 0
dominates); that admits tip masses up to about ``mu_t ~ 5e5``. Adding inertia only
lowers the flexible roots, so the n-th root lies below the pinned-free one
(about (n + 1/4) pi) and the scan stops at (n + 1/2) pi.

Default hub inertia ``hub_inertia = 3.2063e-4`` kg m^2: the exponent is illegible in the
source (docs/physics.md); 3.2063e-4 was chosen; keep it a parameter to identify.
"""

from __future__ import annotations

import dataclasses
from typing import ClassVar, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from flexjax._util import validate
from flexjax._util.validate import is_concrete
from flexjax.plants.linear import LinearState, fold_if_concrete, zoh
from flexjax._util.precision import PHYSICS_MATMUL_PRECISION, check_matmul_precision, exact_matmuls

_GL_X, _GL_W = np.polynomial.legendre.leggauss(48)
# Gauss-Legendre nodes/weights mapped to [0, 1]; 48 nodes integrate the
# generalised-mass integrand (frequency <= 2 lam ~ 25 rad per unit xi) to
# machine precision for the supported mode counts.
_GL_X = 0.5 * (_GL_X + 1.0)
_GL_W = 0.5 * _GL_W

_LAM_MIN = 0.05
_MAX_MODES = 10
FORMULATIONS = ("pinned", "coupled")


@struct.dataclass
class ModalBeamParams:
    """Physical parameters of the hub-beam-tip-mass arm (all SI).

    Attributes:
      length: beam length L [m].
      youngs_modulus: Young's modulus E [N/m^2].
      width: cross-section width b (out of the bending plane) [m].
      thickness: cross-section thickness h (in the bending plane) [m];
        I = b h^3 / 12 and the strain gauge sits at h/2.
      rho: linear density [kg/m].
      tip_mass: tip point mass [kg].
      hub_inertia: hub inertia about the pin [kg m^2] (exponent of the source value
        illegible; default 3.2063e-4).
      zeta: modal damping ratio of the flexible modes [-].
      gauge_x: position of the strain gauge along the beam [m] (0 <= gauge_x
        <= length; default 0.02 m, near the root but off the pin).
      formulation: ``"pinned"`` (default; the source's assumed modes of the
        pinned beam with tip mass, hub inertia in the rigid mode only) or
        ``"coupled"`` (beam clamped to a free hub: the hub inertia enters the
        flexible modes too). Static (not a pytree leaf): see the module docstring.
    """

    length: jax.Array = 1.0
    youngs_modulus: jax.Array = 6.4e9
    width: jax.Array = 2.5e-3
    thickness: jax.Array = 5e-3
    rho: jax.Array = 9.812e-2
    tip_mass: jax.Array = 2.453e-2
    hub_inertia: jax.Array = 3.2063e-4
    zeta: jax.Array = 0.05
    gauge_x: jax.Array = 0.02
    formulation: str = struct.field(pytree_node=False, default="pinned")

    @property
    def EI(self) -> jax.Array:
        """Bending stiffness E b h^3 / 12 [N m^2]."""
        return self.youngs_modulus * self.width * self.thickness**3 / 12.0


def check_params(params: ModalBeamParams) -> None:
    """Raise ``ValueError`` if concrete ``params`` are outside the model's range."""
    validate.choice("formulation", params.formulation, FORMULATIONS)
    if not is_concrete(params):
        return
    for name in ("length", "youngs_modulus", "width", "thickness", "rho"):
        validate.positive(name, getattr(params, name))
    validate.nonnegative("tip_mass", params.tip_mass)
    validate.nonnegative("hub_inertia", params.hub_inertia)
    validate.in_range("zeta", params.zeta, 0.0, 1.0, hi_open=True)
    validate.in_range("gauge_x", params.gauge_x, 0.0, float(np.asarray(params.length)))
    mu_t = np.asarray(params.tip_mass) / (np.asarray(params.rho) * np.asarray(params.length))
    validate.in_range("tip_mass / (rho * length)", mu_t, 0.0, 5e5)


class Modes(NamedTuple):
    """Flexible modes of the hub-beam-tip-mass problem, n = n_modes.

    In the pinned formulation the shapes are the pinned-free beam's with tip
    mass (independent of ``hub_inertia``) and ``J_total`` still includes ``hub_inertia``.

    Attributes:
      omega: natural frequencies [n] [rad/s].
      lam: roots beta_i L of the frequency equation [n] [-].
      coef: mode-shape coefficients [n, 4] of
        ``phi(x) = c0 sin(lam x/L) + c1 cos(lam x/L) + c2 exp(-lam x/L)
        + c3 exp(-lam (1 - x/L))``, scaled to unit generalised mass [1/sqrt(kg)].
      phi_tip: phi_i(L) [n] [1/sqrt(kg)].
      dphi_root: phi_i'(0) [n] [1/(m sqrt(kg))] (hub slope per unit q_i).
      ddphi_root: phi_i''(0) [n] [1/(m^2 sqrt(kg))] (root curvature per unit q_i).
      J_total: rigid-mode inertia hub_inertia + rho L^3/3 + tip_mass L^2 [kg m^2].
      ddphi_gauge: phi_i''(gauge_x) [n] [1/(m^2 sqrt(kg))] (curvature at the strain gauge).
    """

    omega: jax.Array
    lam: jax.Array
    coef: jax.Array
    phi_tip: jax.Array
    dphi_root: jax.Array
    ddphi_root: jax.Array
    J_total: jax.Array
    ddphi_gauge: jax.Array


def _basis(lam, xi, deriv):
    """Basis [4, ...] and its xi-derivative of order ``deriv`` divided by lam**deriv."""
    s, c = jnp.sin(lam * xi), jnp.cos(lam * xi)
    e0, e1 = jnp.exp(-lam * xi), jnp.exp(-lam * (1.0 - xi))
    rows = {
        0: (s, c, e0, e1),
        1: (c, -s, -e0, e1),
        2: (-s, -c, e0, e1),
        3: (-c, s, -e0, e1),
    }[deriv]
    return jnp.stack(jnp.broadcast_arrays(*rows))


def _det3(m):
    return (
        m[0, 0] * (m[1, 1] * m[2, 2] - m[1, 2] * m[2, 1])
        - m[0, 1] * (m[1, 0] * m[2, 2] - m[1, 2] * m[2, 0])
        + m[0, 2] * (m[1, 0] * m[2, 1] - m[1, 1] * m[2, 0])
    )


def _bc_matrix(lam, mu_h, mu_t):
    """4x4 boundary-condition matrix; rows scaled by positive factors (same roots)."""
    zero = jnp.zeros_like(lam)
    one = jnp.ones_like(lam)
    r0 = _basis(lam, zero, 0)
    g = mu_h * lam**3
    r1 = (_basis(lam, zero, 2) + g * _basis(lam, zero, 1)) / (1.0 + g)
    r2 = _basis(lam, one, 2)
    k = mu_t * lam
    r3 = (_basis(lam, one, 3) + k * _basis(lam, one, 0)) / (1.0 + k)
    return jnp.stack([r0, r1, r2, r3])


def _cofactors_row0(m):
    """Cofactors of row 0: a null vector of ``m`` when det(m) = 0, and det = m[0] . v."""
    sub = m[1:]
    cols = [jnp.concatenate([sub[:, :j], sub[:, j + 1 :]], axis=1) for j in range(4)]
    return jnp.stack([(-1.0) ** j * _det3(c) for j, c in enumerate(cols)])


@jax.jit
def frequency_determinant(lam, mu_h, mu_t):
    """Frequency-equation determinant D(lam) (scaled; roots are beta L).

    Args:
      lam: beta L [-], scalar.
      mu_h: hub_inertia / (rho L^3) [-].
      mu_t: tip_mass / (rho L) [-].
    """
    m = _bc_matrix(lam, mu_h, mu_t)
    return jnp.dot(m[0], _cofactors_row0(m))


def _roots(mu_h, mu_t, n_modes):
    """First ``n_modes`` positive roots of D, differentiable in (mu_h, mu_t)."""
    lam_max = (n_modes + 0.5) * np.pi
    grid = jnp.linspace(_LAM_MIN, lam_max, 128 * (n_modes + 1))
    d_of = lambda lam: frequency_determinant(lam, mu_h, mu_t)  # noqa: E731
    mu_h_s, mu_t_s = jax.lax.stop_gradient(mu_h), jax.lax.stop_gradient(mu_t)
    d_s = lambda lam: frequency_determinant(lam, mu_h_s, mu_t_s)  # noqa: E731
    vals = jax.vmap(d_s)(grid)
    change = jnp.sign(vals[:-1]) * jnp.sign(vals[1:]) <= 0
    idx = jnp.nonzero(change, size=n_modes, fill_value=0)[0]
    lo, hi, f_lo = grid[idx], grid[idx + 1], vals[idx]

    def bisect(_, carry):
        lo, hi, f_lo = carry
        mid = 0.5 * (lo + hi)
        f_mid = jax.vmap(d_s)(mid)
        left = jnp.sign(f_mid) * jnp.sign(f_lo) <= 0
        return (jnp.where(left, lo, mid), jnp.where(left, mid, hi), jnp.where(left, f_lo, f_mid))

    lo, hi, _ = jax.lax.fori_loop(0, 60, bisect, (lo, hi, f_lo))
    lam_s = jax.lax.stop_gradient(0.5 * (lo + hi))
    # One Newton step: polishes the value and, because lam_s carries no gradient,
    # its derivative is exactly the implicit one -D_p / D_lam. D and D_lam come from
    # one jvp (one copy of the determinant in the program instead of two); D_lam is
    # held constant so that only D carries the params' gradient.
    d_val, d_lam = jax.vmap(lambda lam: jax.jvp(d_of, (lam,), (jnp.ones_like(lam),)))(lam_s)
    return lam_s - d_val / jax.lax.stop_gradient(d_lam)


def modal_analysis(params: ModalBeamParams, n_modes: int = 3) -> Modes:
    """Natural frequencies and mass-normalised mode shapes of the flexible modes.

    Args:
      params: beam parameters (may be traced; differentiable).
      n_modes: number of flexible modes (static int, 1..10).

    Returns:
      :class:`Modes` with arrays of length ``n_modes``.
    """
    validate.integer("n_modes", n_modes, 1, _MAX_MODES)
    validate.choice("formulation", params.formulation, FORMULATIONS)
    return fold_if_concrete(_modal_analysis, params, n_modes)


@jax.jit(static_argnames="n_modes")
def _modal_analysis(params: ModalBeamParams, n_modes: int) -> Modes:
    L, rho, EI = params.length, params.rho, params.EI
    # Hub inertia in the flexible modes: the coupled model only (pinned: rigid mode only).
    J_flex = params.hub_inertia if params.formulation == "coupled" else jnp.zeros_like(params.hub_inertia)
    mu_h = J_flex / (rho * L**3)
    mu_t = params.tip_mass / (rho * L)
    lam = _roots(mu_h, mu_t, n_modes)
    omega = lam**2 * jnp.sqrt(EI / (rho * L**4))
    coef = jax.vmap(lambda l: _cofactors_row0(_bc_matrix(l, mu_h, mu_t)))(lam)  # [n, 4]

    def values(l, c, xi, deriv):
        return jnp.tensordot(c, _basis(l, xi, deriv), axes=1) * (l / L) ** deriv

    xi = jnp.asarray(_GL_X)
    w = jnp.asarray(_GL_W)

    def gen_mass(l, c):
        phi_q = values(l, c, xi, 0)
        return (
            J_flex * values(l, c, 0.0, 1) ** 2
            + rho * L * jnp.sum(w * phi_q**2)
            + params.tip_mass * values(l, c, 1.0, 0) ** 2
        )

    m = jax.vmap(gen_mass)(lam, coef)
    tip_raw = jax.vmap(lambda l, c: values(l, c, 1.0, 0))(lam, coef)
    sign = jnp.where(tip_raw < 0, -1.0, 1.0)
    coef = coef * (sign / jnp.sqrt(m))[:, None]
    phi_tip = jax.vmap(lambda l, c: values(l, c, 1.0, 0))(lam, coef)
    dphi = jax.vmap(lambda l, c: values(l, c, 0.0, 1))(lam, coef)
    ddphi = jax.vmap(lambda l, c: values(l, c, 0.0, 2))(lam, coef)
    ddphi_g = jax.vmap(lambda l, c: values(l, c, params.gauge_x / L, 2))(lam, coef)
    J_total = params.hub_inertia + rho * L**3 / 3.0 + params.tip_mass * L**2
    return Modes(omega, lam, coef, phi_tip, dphi, ddphi, J_total, ddphi_g)


def mode_shape(params: ModalBeamParams, modes: Modes, x: jax.Array, deriv: int = 0) -> jax.Array:
    """Mode shapes (or their x-derivatives) at positions ``x``.

    Args:
      params: beam parameters (for L).
      modes: output of :func:`modal_analysis`.
      x: positions along the beam [K] [m], 0 <= x <= L.
      deriv: derivative order 0..3 (static).

    Returns:
      [n_modes, K] values of d^deriv phi_i / dx^deriv [1/(m^deriv sqrt(kg))].
    """
    validate.integer("deriv", deriv, 0, 3)
    xi = jnp.asarray(x) / params.length
    return jax.vmap(
        lambda l, c: jnp.tensordot(c, _basis(l, xi, deriv), axes=1) * (l / params.length) ** deriv
    )(modes.lam, modes.coef)


def linear_system(params: ModalBeamParams, n_modes: int = 3):
    """Continuous state-space model of the truncated modal arm.

    State ``x = [theta, theta_dot, q1, q1_dot, ..., qn, qn_dot]`` (2 + 2n), input
    hub torque [N m].

    Returns:
      (A [N, N], B [N, 1], C [1, N] tip position [m], G [1, N] tip velocity
      [m/s], Cs [1, N] strain at the gauge [-]) with N = 2 + 2 n_modes.
    """
    validate.integer("n_modes", n_modes, 1, _MAX_MODES)
    return fold_if_concrete(_linear_system_of, params, n_modes)


@jax.jit(static_argnames="n_modes")
def _linear_system_of(params: ModalBeamParams, n_modes: int):
    return _linear_system(params, _modal_analysis(params, n_modes))


def _linear_system(params: ModalBeamParams, modes: Modes):
    n_modes = modes.omega.shape[0]
    n = 2 + 2 * n_modes
    A = jnp.zeros((n, n), modes.omega.dtype)
    B = jnp.zeros((n, 1), modes.omega.dtype)
    A = A.at[0, 1].set(1.0)
    B = B.at[1, 0].set(1.0 / modes.J_total)
    i = 2 + 2 * jnp.arange(n_modes)
    A = A.at[i, i + 1].set(1.0)
    A = A.at[i + 1, i].set(-modes.omega**2)
    A = A.at[i + 1, i + 1].set(-2.0 * params.zeta * modes.omega)
    B = B.at[i + 1, 0].set(modes.dphi_root)
    C = jnp.zeros((1, n), A.dtype).at[0, 0].set(params.length).at[0, i].set(modes.phi_tip)
    G = jnp.zeros((1, n), A.dtype).at[0, 1].set(params.length).at[0, i + 1].set(modes.phi_tip)
    Cs = jnp.zeros((1, n), A.dtype).at[0, i].set(0.5 * params.thickness * modes.ddphi_gauge)
    return A, B, C, G, Cs


def hub_rows(params: ModalBeamParams, n_modes: int = 3):
    """Rows giving hub angle and hub rate from the state.

    Returns:
      (H [1, N] hub angle [rad], Hd [1, N] hub rate [rad/s]).
    """
    validate.integer("n_modes", n_modes, 1, _MAX_MODES)
    return fold_if_concrete(_hub_rows_of, params, n_modes)


@jax.jit(static_argnames="n_modes")
def _hub_rows_of(params: ModalBeamParams, n_modes: int):
    return _hub_rows(_modal_analysis(params, n_modes))


def _hub_rows(modes: Modes):
    n_modes = modes.omega.shape[0]
    n = 2 + 2 * n_modes
    i = 2 + 2 * jnp.arange(n_modes)
    H = jnp.zeros((1, n), modes.omega.dtype).at[0, 0].set(1.0).at[0, i].set(modes.dphi_root)
    Hd = jnp.zeros((1, n), modes.omega.dtype).at[0, 1].set(1.0).at[0, i + 1].set(modes.dphi_root)
    return H, Hd


@jax.jit(static_argnames=("n_modes", "dt"))
def _step_matrices(params: ModalBeamParams, n_modes: int, dt: float):
    """What step and observe use, from one modal analysis: (Ad, Bd, C, G, Cs, H, Hd)."""
    modes = _modal_analysis(params, n_modes)
    A, B, C, G, Cs = _linear_system(params, modes)
    return (*zoh(A, B, dt), C, G, Cs, *_hub_rows(modes))


ModalBeamState = LinearState


@dataclasses.dataclass(frozen=True)
class ModalBeamPlant:
    """One-link flexible arm, truncated modal model, on the plant API.

    Args:
      n_modes: flexible modes kept (1..10; the source uses 3 -> 8 states).
      control_dt: control period [s].
      integrator: 'exact' (zero-order-hold matrix exponential; the only one,
        since it is exact and unconditionally stable for this LTI model).

    Action: hub torque [1] [N m]. State: ``LinearState(x [2 + 2n], t)``.
    """

    cpu_fusion: ClassVar[bool] = True  # jit its code with XLA's CPU fusion on (flexjax._util.xla_flags)

    n_modes: int = 3
    control_dt: float = 0.002
    integrator: str = "exact"
    matmul_precision: str | None = PHYSICS_MATMUL_PRECISION  # static: flexjax._util.precision

    def __post_init__(self):
        check_matmul_precision(self.matmul_precision)
        validate.integer("n_modes", self.n_modes, 1, _MAX_MODES)
        validate.positive("control_dt", self.control_dt)
        validate.choice("integrator", self.integrator, ("exact",))

    @property
    def action_size(self) -> int:
        return 1

    @property
    def state_size(self) -> int:
        return 2 + 2 * self.n_modes

    def default_params(self) -> ModalBeamParams:
        """The published values (see :class:`ModalBeamParams`)."""
        return ModalBeamParams()

    @exact_matmuls
    def init(self, params: ModalBeamParams, key: jax.Array, x0: jax.Array | None = None) -> LinearState:
        """Rest state (or ``x0`` [2 + 2n]); ``key`` is unused (deterministic start)."""
        check_params(params)
        del key
        dtype = jnp.result_type(float)
        if x0 is None:
            x = jnp.zeros((self.state_size,), dtype)
        else:
            if jnp.shape(x0) != (self.state_size,):
                raise ValueError(f"x0: expected shape ({self.state_size},), got {jnp.shape(x0)}")
            x = jnp.asarray(x0, dtype)
        return LinearState(x=x, t=jnp.zeros((), dtype))

    def discretize(self, params: ModalBeamParams):
        """Exact ZOH matrices (Ad [N, N], Bd [N, 1]) for one control period."""
        return self._matrices(params)[:2]

    def _matrices(self, params: ModalBeamParams):
        # Folded to constants when params are (an experiment's fixed arm): see fold_if_concrete.
        return fold_if_concrete(_step_matrices, params, self.n_modes, self.control_dt)

    @exact_matmuls
    def step(self, params: ModalBeamParams, state: LinearState, action: jax.Array) -> LinearState:
        """Advance one control period with the torque held constant.

        Args:
          action: hub torque [1] [N m].
        """
        Ad, Bd = self.discretize(params)
        u = jnp.reshape(action, (1,))
        return LinearState(x=Ad @ state.x + Bd @ u, t=state.t + self.control_dt)

    @exact_matmuls
    def observe(self, params: ModalBeamParams, state: LinearState) -> dict[str, jax.Array]:
        """Sensors: x, tip [m], tip_vel [m/s], hub_angle [rad], hub_rate [rad/s], strain [-], t [s]."""
        C, G, Cs, H, Hd = self._matrices(params)[2:]
        x = state.x
        return dict(
            x=x,
            tip=(C @ x)[0],
            tip_vel=(G @ x)[0],
            hub_angle=(H @ x)[0],
            hub_rate=(Hd @ x)[0],
            strain=(Cs @ x)[0],
            t=state.t,
        )
