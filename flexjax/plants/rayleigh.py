r"""Rayleigh chord model of planar flexible-link arms (docs/physics.md).

Each link ``i`` of length ``l`` is described by its chord (the line from its root
to its tip) at absolute angle ``theta_i`` and by the end rotations ``phi_i`` (root)
and ``psi_i`` (tip) of its elastic deflection relative to that chord. The
deflection is the static (cubic) shape under those end rotations,

    y(x) = x (x - l) [ (phi + psi) x - phi l ] / l^2,      0 <= x <= l,

with ``y(0) = y(l) = 0``, ``y'(0) = phi``, ``y'(l) = psi`` (both positive in the
sense of positive theta, i.e. counter-clockwise, measured from the chord). Then

    y''(x) = [6 (phi + psi) x - 2 (2 phi + psi) l] / l^2,
    V_i = EI/2 int_0^l y''^2 dx = (EI / l) (2 phi^2 + 2 phi psi + 2 psi^2)
        = 1/2 [phi psi] (EI/l) [[4, 2], [2, 4]] [phi psi]^T,

the rotational block of the standard Euler-Bernoulli beam-element stiffness
matrix (end displacements relative to the chord are zero by construction).

Coordinates (the states are q and q_dot): per link, ``[theta_i, phi_i, psi_i]``,
stacked link after link, ``q`` has ``3 n_links`` entries. Each link root is
clamped to its joint's output, so the joint angle (the motor's, relative to the
tangent of the link it sits on) is

    q_j1 = theta_1 + phi_1,    q_ji = (theta_i + phi_i) - (theta_{i-1} + psi_{i-1}),

and the joint torques enter through the virtual work ``tau . delta q_j``. The tip
end rotation ``psi`` is free (no moment at a free tip), so it is a coordinate with
its own, usually small, inertia from the link mass and the payload's rotary
inertia. (With a massless link the psi equation becomes static, psi = -phi / 2,
and the order drops; that limit is not special-cased here, so ``rho`` must be > 0.)

Kinematics are exact for the assumed field (no small-angle approximation in the
chord angles; lateral deflection only, no foreshortening): a point ``x`` of link
``i`` is at ``p_i + x e1(theta_i) + y(x) e2(theta_i)``, the joints and the tip sit at
the chord ends. The kinetic energy integrates ``rho |r_dot|^2`` over each link with
6-point Gauss-Legendre (exact: the integrand is a polynomial of degree 6 in x),
plus point masses at the joints (``m_joint``, carried by the previous link), the
reflected rotor inertias ``J_joint`` acting on the relative joint rates (the
dominant N^2 term of a geared motor), the tip mass and the tip rotary inertia
(rotating with the tip tangent ``theta_n + psi_n``). Gravity ``gravity`` acts
along -y of the plane (0 = horizontal plane). Lagrange's equations come from
autodiff of ``L = T - V``:

    M(q) q_dd = Q + dL/dq - (d/dq dL/dq_dot) q_dot,   M = d^2 T / dq_dot^2,

exact for the model. Dissipation: viscous joint damping ``b_joint`` on the relative
joint rates and stiffness-proportional structural damping ``c_struct`` (force
``-c K_e [phi_dot, psi_dot]``).

Integration: RK4 with ``substeps`` per control period, chosen from the largest
eigenvalue magnitude of the linearisation at rest so that ``|lambda| h <=
max_omega_dt`` (default 0.2: RK4 then loses about (omega h)^6 / 72 = 1e-6 of the
fastest mode's energy per step, and it is far inside the stability limit of about
2.8 on the imaginary axis); a forced substep count whose linearisation is unstable under
RK4 (``|R(lambda h)| > 1``) raises ``ValueError``. The linearisation is at rest;
fast rotation changes the frequencies somewhat (the safety margin covers it).

Root strain of link ``i``: ``eps_i = (h_i / 2) y_i''(0) = -(h_i / l_i)(2 phi_i + psi_i)``,
the axial strain of the face on the -y side of the link (tensile positive), the
same convention as :mod:`flexjax.plants.modal`.
"""

from __future__ import annotations

import dataclasses
import math
from typing import ClassVar

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from flexjax._util import validate
from flexjax._util.validate import is_concrete
from flexjax.plants.linear import fold_if_concrete, run_compiled
from flexjax._util.precision import PHYSICS_MATMUL_PRECISION, check_matmul_precision, exact_matmuls

_GL_X, _GL_W = np.polynomial.legendre.leggauss(6)
_GL_X = 0.5 * (_GL_X + 1.0)
_GL_W = 0.5 * _GL_W
_MAX_LINKS = 4


@struct.dataclass
class RayleighParams:
    """Physical parameters of an n-link planar chord-model arm (SI).

    Per-link arrays have shape [n_links].

    Attributes:
      length: link lengths l [m].
      EI: bending stiffness [N m^2].
      rho: linear density [kg/m].
      thickness: bending-direction thickness (or diameter) h for the strain [m].
      J_joint: reflected rotor inertia of each joint, on the relative joint rate [kg m^2].
      m_joint: point mass at the root of each link (joint housing carried by the
        previous link; entry 0 sits on the fixed base and has no effect) [kg].
      tip_mass: payload point mass at the tip [kg].
      J_tip: payload rotary inertia about the tip [kg m^2].
      b_joint: viscous joint damping [N m s/rad].
      c_struct: stiffness-proportional structural damping [s].
      gravity: gravitational acceleration along -y [m/s^2] (0: horizontal plane).
    """

    length: jax.Array
    EI: jax.Array
    rho: jax.Array
    thickness: jax.Array
    J_joint: jax.Array
    m_joint: jax.Array
    tip_mass: jax.Array
    J_tip: jax.Array
    b_joint: jax.Array
    c_struct: jax.Array
    gravity: jax.Array


def default_params(n_links: int = 1) -> RayleighParams:
    """Nominal parameters.

    ``n_links = 1``: the modal beam (L = 1 m, EI = 0.1667 N m^2, rho =
    9.812e-2 kg/m, tip 2.453e-2 kg, hub 3.2063e-4 kg m^2), so it can be compared with
    the modal model. ``n_links = 2``: links 1 and 2 of the two-link arm as solid
    rods (steel 7900 kg/m^3, d = 10 mm; aluminium 2700 kg/m^3, d = 8 mm; 0.44 m each):
    link 2 then weighs 0.060 kg as in the paper's table, link 1 0.27 kg (the table's
    0.027 kg is inconsistent with a solid steel rod); joints 2 and 3 of that arm with
    reflected rotor inertias J_m N^2 = 0.37 and 0.084 kg m^2 (N = 100), the 0.4 kg
    joint-3 motor carried at the end of link 1, and the 0.1 kg, 0.04 m cube payload
    (J_tip = m h^2 / 6). Undamped, horizontal plane. ``n_links > 2`` repeats link 2.
    """
    validate.integer("n_links", n_links, 1, _MAX_LINKS)
    f = lambda *v: jnp.asarray(v, dtype=jnp.result_type(float))  # noqa: E731
    if n_links == 1:
        return RayleighParams(
            length=f(1.0),
            EI=f(6.4e9 * 2.5e-3 * (5e-3) ** 3 / 12.0),
            rho=f(9.812e-2),
            thickness=f(5e-3),
            J_joint=f(3.2063e-4),
            m_joint=f(0.0),
            tip_mass=jnp.asarray(2.453e-2),
            J_tip=jnp.asarray(0.0),
            b_joint=f(0.0),
            c_struct=f(0.0),
            gravity=jnp.asarray(0.0),
        )
    d1, d2 = 0.010, 0.008
    link = dict(
        length=(0.44, 0.44),
        EI=(193e9 * math.pi * d1**4 / 64, 72.6e9 * math.pi * d2**4 / 64),
        rho=(7900 * math.pi * d1**2 / 4, 2700 * math.pi * d2**2 / 4),
        thickness=(d1, d2),
        J_joint=(0.037e-3 * 100**2, 0.0084e-3 * 100**2),
        m_joint=(0.0, 0.4),
        b_joint=(0.0, 0.0),
        c_struct=(0.0, 0.0),
    )
    ext = {k: f(*(v + (v[1],) * (n_links - 2))) for k, v in link.items()}
    return RayleighParams(
        **ext,
        tip_mass=jnp.asarray(0.1),
        J_tip=jnp.asarray(0.1 * 0.04**2 / 6),
        gravity=jnp.asarray(0.0),
    )


def check_params(params: RayleighParams, n_links: int) -> None:
    """Raise ``ValueError`` if concrete ``params`` are malformed or out of range."""
    for name in ("length", "EI", "rho", "thickness", "J_joint", "m_joint", "b_joint", "c_struct"):
        if jnp.shape(getattr(params, name)) != (n_links,):
            raise ValueError(f"{name}: expected shape ({n_links},), got {jnp.shape(getattr(params, name))}")
    if not is_concrete(params):
        return
    for name in ("length", "EI", "rho", "thickness"):
        validate.positive(name, getattr(params, name))
    for name in ("J_joint", "m_joint", "b_joint", "c_struct", "tip_mass", "J_tip", "gravity"):
        validate.nonnegative(name, getattr(params, name))


# ---- shape and energy -------------------------------------------------------------------


def deflection(x, l, phi, psi):
    """Cubic chord-relative deflection y(x) [m] for end rotations phi, psi [rad]."""
    return x * (x - l) * ((phi + psi) * x - phi * l) / l**2


def curvature(x, l, phi, psi):
    """y''(x) [1/m] of :func:`deflection`."""
    return (6.0 * (phi + psi) * x - 2.0 * (2.0 * phi + psi) * l) / l**2


def elastic_energy(EI, l, phi, psi):
    """Strain energy (EI/2) int y''^2 dx = (EI/l)(2 phi^2 + 2 phi psi + 2 psi^2) [J]."""
    return EI / l * (2.0 * phi**2 + 2.0 * phi * psi + 2.0 * psi**2)


# RK4 as stages k_i = f(y + c_i h k_{i-1}), y' = y + h/6 sum w_i k_i: rows (c_i, w_i).
_RK4_TABLEAU = np.array([[0.0, 1.0], [0.5, 2.0], [0.5, 2.0], [1.0, 1.0]])


def rk4_step(deriv, y, h):
    """One classical RK4 step with the four stages as one ``lax.scan`` body.

    ``deriv(c, y_stage) -> (dy, aux)`` is traced once instead of four times
    (the AD-derived Rayleigh dynamics: a quarter of the program), with the same
    arithmetic as the unrolled stages; ``c`` is the stage's time fraction.

    Args:
      deriv: stage derivative; ``dy`` has ``y``'s structure.
      y: state pytree.
      h: step [s].

    Returns:
      ``(y + h/6 sum w_i k_i, aux of the first stage (c = 0))``.
    """
    leaves = jax.tree_util.tree_leaves(y)
    tableau = jnp.asarray(_RK4_TABLEAU, jnp.result_type(*leaves))
    zero = jax.tree_util.tree_map(jnp.zeros_like, y)

    def stage(carry, coeffs):
        k, acc = carry
        c, w = coeffs[0], coeffs[1]
        k, aux = deriv(c, jax.tree_util.tree_map(lambda a, b: a + c * h * b, y, k))
        return (k, jax.tree_util.tree_map(lambda a, b: a + w * b, acc, k)), aux

    (_, acc), aux = jax.lax.scan(stage, (zero, zero), tableau)
    y_next = jax.tree_util.tree_map(lambda a, b: a + h / 6 * b, y, acc)
    return y_next, jax.tree_util.tree_map(lambda a: a[0], aux)


def joint_matrix(n: int) -> np.ndarray:
    """S [n, 3n] with q_joint = S q."""
    S = np.zeros((n, 3 * n))
    for i in range(n):
        S[i, 3 * i] = S[i, 3 * i + 1] = 1.0
        if i > 0:
            S[i, 3 * (i - 1)] = S[i, 3 * (i - 1) + 2] = -1.0
    return S


def _kinematics(params: RayleighParams, q):
    """Positions: link quadrature points [n, K, 2], link roots [n, 2], tip [2]."""
    n = q.shape[0] // 3
    qq = q.reshape(n, 3)
    base = jnp.zeros(2, q.dtype)
    pts, roots = [], []
    for i in range(n):
        th, ph, ps = qq[i, 0], qq[i, 1], qq[i, 2]
        l = params.length[i]
        e1 = jnp.stack([jnp.cos(th), jnp.sin(th)])
        e2 = jnp.stack([-jnp.sin(th), jnp.cos(th)])
        x = l * jnp.asarray(_GL_X)
        y = deflection(x, l, ph, ps)
        roots.append(base)
        pts.append(base + x[:, None] * e1 + y[:, None] * e2)
        base = base + l * e1
    return jnp.stack(pts), jnp.stack(roots), base


def kinetic_energy(params: RayleighParams, q, qd):
    """Kinetic energy T(q, q_dot) [J]; q, q_dot [3 n_links]."""
    n = q.shape[0] // 3
    (pts, roots, tip), (vpts, vroots, vtip) = jax.jvp(lambda s: _kinematics(params, s), (q,), (qd,))
    w = jnp.asarray(_GL_W)
    t_link = 0.5 * jnp.sum(params.rho * params.length * jnp.sum(w * jnp.sum(vpts**2, -1), -1))
    t_joint = 0.5 * jnp.sum(params.m_joint * jnp.sum(vroots**2, -1))
    qj_dot = jnp.asarray(joint_matrix(n)) @ qd
    t_rotor = 0.5 * jnp.sum(params.J_joint * qj_dot**2)
    tip_rate = qd[3 * (n - 1)] + qd[3 * (n - 1) + 2]
    t_tip = 0.5 * params.tip_mass * jnp.sum(vtip**2) + 0.5 * params.J_tip * tip_rate**2
    return t_link + t_joint + t_rotor + t_tip


def potential_energy(params: RayleighParams, q):
    """Elastic plus gravitational potential V(q) [J]."""
    n = q.shape[0] // 3
    qq = q.reshape(n, 3)
    v_el = jnp.sum(elastic_energy(params.EI, params.length, qq[:, 1], qq[:, 2]))
    pts, roots, tip = _kinematics(params, q)
    w = jnp.asarray(_GL_W)
    height = (
        jnp.sum(params.rho * params.length * jnp.sum(w * pts[..., 1], -1))
        + jnp.sum(params.m_joint * roots[:, 1])
        + params.tip_mass * tip[1]
    )
    return v_el + params.gravity * height


def generalised_force(params: RayleighParams, qd, tau):
    n = qd.shape[0] // 3
    S = jnp.asarray(joint_matrix(n), qd.dtype)
    qj_dot = S @ qd
    Q = S.T @ (tau - params.b_joint * qj_dot)
    qq = qd.reshape(n, 3)
    k = params.EI / params.length
    f_phi = -params.c_struct * k * (4.0 * qq[:, 1] + 2.0 * qq[:, 2])
    f_psi = -params.c_struct * k * (2.0 * qq[:, 1] + 4.0 * qq[:, 2])
    return Q + jnp.stack([jnp.zeros_like(f_phi), f_phi, f_psi], -1).reshape(-1)


def accelerations(params: RayleighParams, q, qd, tau):
    """q_dd [3n] from Lagrange's equations; tau: joint torques [n] [N m]."""
    lag = lambda q_, qd_: kinetic_energy(params, q_, qd_) - potential_energy(params, q_)  # noqa: E731
    M = jax.hessian(kinetic_energy, argnums=2)(params, q, qd)
    dl_dq = jax.grad(lag, 0)(q, qd)
    mix = jax.jacfwd(jax.grad(lag, 1), 0)(q, qd)
    rhs = generalised_force(params, qd, tau) + dl_dq - mix @ qd
    return jnp.linalg.solve(M, rhs)


def linear_system(params: RayleighParams):
    """Linearisation at rest (q = 0, q_dot = 0, tau = 0).

    State ``[q, q_dot]`` (6 n_links), input joint torques [n_links].

    Returns:
      (A [6n, 6n], B [6n, n]).
    """
    return fold_if_concrete(_linear_system, params)


@jax.jit
def _linear_system(params: RayleighParams):
    n = params.length.shape[0]
    z = jnp.zeros(3 * n, jnp.result_type(params.EI.dtype, float))

    def f(s, tau):
        return jnp.concatenate([s[3 * n :], accelerations(params, s[: 3 * n], s[3 * n :], tau)])

    s0 = jnp.concatenate([z, z])
    tau0 = jnp.zeros(n, s0.dtype)
    return jax.jacfwd(f, 0)(s0, tau0), jax.jacfwd(f, 1)(s0, tau0)


@jax.jit
def _mass_stiffness_at_rest(params: RayleighParams):
    n = params.length.shape[0]
    z = jnp.zeros(3 * n, jnp.result_type(params.EI.dtype, float))
    return jax.hessian(kinetic_energy, argnums=2)(params, z, z), jax.hessian(potential_energy, argnums=1)(params, z)


def natural_frequencies(params: RayleighParams):
    """Undamped natural frequencies at rest [3n] [rad/s], ascending (rigid modes 0).

    From the generalised eigenproblem K0 v = omega^2 M0 v with M0 = d2T/dqd2 and
    K0 = d2V/dq2 at q = 0 (concrete params; numpy).
    """
    M0, K0 = (np.asarray(m) for m in run_compiled(_mass_stiffness_at_rest, params))
    w2 = np.sort(np.real(np.linalg.eigvals(np.linalg.solve(M0, K0))))
    return np.sqrt(np.clip(w2, 0.0, None))


def _rk4_growth(params: RayleighParams, h: float) -> tuple[float, float]:
    """(max |eig(A)|, max |R(eig(A) h)|) of RK4 on the linearisation at rest."""
    # now, even when called while tracing (init under jit with constant params)
    A, _ = run_compiled(_linear_system, params)
    lam = np.linalg.eigvals(np.asarray(A))
    z = lam * h
    R = 1 + z + z**2 / 2 + z**3 / 6 + z**4 / 24
    return float(np.max(np.abs(lam))), float(np.max(np.abs(R)))


def required_substeps(params: RayleighParams, control_dt: float, max_omega_dt: float = 0.2) -> int:
    """Smallest RK4 substep count with max |eig(A)| * h <= max_omega_dt (concrete params)."""
    validate.positive("control_dt", control_dt)
    validate.in_range("max_omega_dt", max_omega_dt, 0.0, 2.5, lo_open=True)
    lam_max, _ = _rk4_growth(params, control_dt)
    return max(1, int(math.ceil(lam_max * control_dt / max_omega_dt)))


def check_stable(params: RayleighParams, control_dt: float, substeps: int) -> None:
    """Raise ``ValueError`` if RK4 with this substep count is unstable on the linearisation."""
    h = control_dt / substeps
    lam_max, growth = _rk4_growth(params, h)
    if growth > 1.0 + 1e-9:
        need = required_substeps(params, control_dt)
        raise ValueError(
            f"substeps: {substeps} gives RK4 step {h:.3g} s, unstable for the fastest mode "
            f"|lambda| = {lam_max:.4g} rad/s (|lambda| h = {lam_max * h:.3g}, allowed <= ~2.8); "
            f"use substeps >= {need}"
        )


@struct.dataclass
class RayleighState:
    """State of the chord model.

    Attributes:
      q: coordinates [3 n_links]: per link [theta (chord angle), phi, psi] [rad].
      qd: their rates [3 n_links] [rad/s].
      t: time [s].
    """

    q: jax.Array
    qd: jax.Array
    t: jax.Array


@dataclasses.dataclass(frozen=True)
class RayleighChordPlant:
    """Planar n-link Rayleigh chord model on the plant API.

    Args:
      n_links: number of links (1..4; 1 and 2 have presets).
      control_dt: control period [s].
      substeps: RK4 steps per control period; None chooses it from the default
        params (use :meth:`for_params` to choose it for other params). ``init``
        raises ``ValueError`` if it is unstable for the params given there.
      max_omega_dt: accuracy target max |lambda| h used when choosing substeps.

    Action: joint torques [n_links] [N m]. State: :class:`RayleighState`.
    """

    cpu_fusion: ClassVar[bool] = True  # jit its code with XLA's CPU fusion on (flexjax._util.xla_flags)

    n_links: int = 1
    control_dt: float = 0.002
    substeps: int | None = None
    max_omega_dt: float = 0.2
    matmul_precision: str | None = PHYSICS_MATMUL_PRECISION  # static: flexjax._util.precision

    def __post_init__(self):
        check_matmul_precision(self.matmul_precision)
        validate.integer("n_links", self.n_links, 1, _MAX_LINKS)
        validate.positive("control_dt", self.control_dt)
        validate.in_range("max_omega_dt", self.max_omega_dt, 0.0, 2.5, lo_open=True)
        if self.substeps is None:
            k = required_substeps(default_params(self.n_links), self.control_dt, self.max_omega_dt)
            object.__setattr__(self, "substeps", k)
        else:
            validate.integer("substeps", self.substeps, 1)

    @classmethod
    def for_params(cls, params: RayleighParams, control_dt: float = 0.002, max_omega_dt: float = 0.2):
        """Plant whose substep count is chosen for ``params`` (concrete)."""
        n = int(jnp.shape(params.length)[0])
        check_params(params, n)
        k = required_substeps(params, control_dt, max_omega_dt)
        return cls(n_links=n, control_dt=control_dt, substeps=k, max_omega_dt=max_omega_dt)

    @property
    def action_size(self) -> int:
        return self.n_links

    def default_params(self) -> RayleighParams:
        """See :func:`default_params`."""
        return default_params(self.n_links)

    @exact_matmuls
    def init(self, params: RayleighParams, key: jax.Array, q0=None, qd0=None) -> RayleighState:
        """Rest state (or ``q0``, ``qd0`` [3 n_links]); ``key`` unused.

        Raises ``ValueError`` for malformed params or (concrete params) an unstable
        substep count.
        """
        del key
        check_params(params, self.n_links)
        if is_concrete(params):
            check_stable(params, self.control_dt, self.substeps)
        dtype = jnp.result_type(float)
        n = 3 * self.n_links

        def vec(name, v):
            if v is None:
                return jnp.zeros((n,), dtype)
            if jnp.shape(v) != (n,):
                raise ValueError(f"{name}: expected shape ({n},), got {jnp.shape(v)}")
            return jnp.asarray(v, dtype)

        return RayleighState(q=vec("q0", q0), qd=vec("qd0", qd0), t=jnp.zeros((), dtype))

    @exact_matmuls
    def step(self, params: RayleighParams, state: RayleighState, action: jax.Array) -> RayleighState:
        """RK4 over ``substeps`` substeps with the torques [n_links] [N m] held."""
        tau = jnp.reshape(action, (self.n_links,))
        h = self.control_dt / self.substeps

        def deriv(c, s):
            q, qd = s
            return (qd, accelerations(params, q, qd, tau)), None

        def rk4(_, s):
            return rk4_step(deriv, s, h)[0]

        q, qd = jax.lax.fori_loop(0, self.substeps, rk4, (state.q, state.qd))
        return RayleighState(q=q, qd=qd, t=state.t + self.control_dt)

    def energy(self, params: RayleighParams, state: RayleighState):
        """(kinetic, potential) energy [J]."""
        return kinetic_energy(params, state.q, state.qd), potential_energy(params, state.q)

    @exact_matmuls
    def observe(self, params: RayleighParams, state: RayleighState) -> dict[str, jax.Array]:
        """Sensors (SI, radians).

        Keys: q, qd [3n]; chord_angle, phi, psi [n]; joint_angle, joint_rate [n]
        (relative motor angles); tip, tip_vel [2] [m, m/s]; strain [n] root strain;
        t [s].
        """
        n = self.n_links
        q, qd = state.q, state.qd
        qq = q.reshape(n, 3)
        S = jnp.asarray(joint_matrix(n), q.dtype)
        (_, _, tip), (_, _, vtip) = jax.jvp(lambda s: _kinematics(params, s), (q,), (qd,))
        strain = 0.5 * params.thickness * curvature(0.0, params.length, qq[:, 1], qq[:, 2])
        return dict(
            q=q,
            qd=qd,
            chord_angle=qq[:, 0],
            phi=qq[:, 1],
            psi=qq[:, 2],
            joint_angle=S @ q,
            joint_rate=S @ qd,
            tip=tip,
            tip_vel=vtip,
            strain=strain,
            t=state.t,
        )
