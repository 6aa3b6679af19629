"""Tuning the adaptive strain feedback (DSFB) gains alpha, beta by gradient through the closed loop.

Hub PI servo + strain feedback u = PI(hub) - k(t) eps with the leaky law
dk/dt = alpha eps^2 - beta k, tuned over a batch of scenarios (tip masses x
move sizes), on the modal beam plant (default, cheap) or on the MJX segment
arm (small model). How the closed loop is differentiated is the config's
``gradient`` (an adjoint name, :mod:`flexjax.plants.adjoint`).
"""

from __future__ import annotations

import dataclasses
import math
import jax
import jax.numpy as jnp
import numpy as np

from flexjax._util import validate
from flexjax._util.xla_flags import FUSION_ON
from flexjax.control.base import compose
from flexjax.control.closed_loop import closed_loop
from flexjax.control.dsfb import DSFBConfig, DSFBParams, dsfb
from flexjax.control.servo import ServoConfig, ServoParams, pid_servo
from flexjax.fit import costs
from flexjax.fit.optimize import tune
from flexjax.plants.adjoint import ADJOINTS, as_adjoint
from flexjax.plants.modal_prepared import PreparedModalPlant

GRADIENTS = ADJOINTS  # the gradient strategies a DSFB problem may use


class _FlatStrain:
    """MJX arm adapter: ``strain`` [nl, 2] flattened to [2 nl] for DSFB indexing."""

    def __init__(self, plant):
        self.plant = plant
        self.action_size = plant.action_size

    def step(self, params, state, action):
        return self.plant.step(params, state, action)

    def observe(self, params, state):
        y = dict(self.plant.observe(params, state))
        y["strain"] = y["strain"].reshape(-1)
        return y


@dataclasses.dataclass(frozen=True)
class DSFBTuneConfig:
    """Adaptive-DSFB tuning problem (docs/control.md) on a one-joint arm.

    Each scenario: from rest, a step of the hub reference to ``move`` [rad]
    with tip mass ``m`` [kg]; ``T`` control steps. Cost per scenario =
    ``cost(ys, u, dt)``; scenarios are combined by ``aggregate``.

    Attributes:
      plant: ``"modal"`` (the modal beam, 3 modes) or ``"mjx"``
        (abduljabbar_one_link with ``segments`` segments, torque mode).
      tip_masses, moves: scenario grid (all pairs) [kg], [rad].
      T: horizon in control steps; dt: control period [s].
      kp, ki, kd, u_max: hub PI servo (N m/rad, N m/(rad s), N m s/rad, N m).
        The hub (3.2e-4 kg m^2) is light against the beam, so the hub angle
        follows the root slope almost instantly; rate feedback kd must stay
        small (kd dt / hub_inertia < ~2) or the sampled loop chatters.
      strain_sign: sign making ``u = -k * sign * eps`` damp the first mode
        (the modal strain is tensile-positive on the trailing face, so a
        positive hub torque first produces negative strain: sign = -1 damps;
        checked in the tests).
      cost: :class:`flexjax.fit.costs.Cost` (strain energy + settling, strain
        normalised by 1e-3 so the terms are O(1), + control effort).
      aggregate: ``"mean"`` or ``"worst"`` (soft, ``temperature``).
      gradient, window: closed-loop gradient strategy (:func:`closed_loop`).
      segments: MJX segments per link (small: compile time).
    """

    plant: str = "modal"
    tip_masses: tuple[float, ...] = (0.02453, 0.06, 0.12)
    moves: tuple[float, ...] = (0.2, 0.4)
    T: int = 1000
    dt: float = 0.002
    kp: float = 1.0
    ki: float = 0.2
    kd: float = 0.2
    u_max: float = 1.0
    strain_sign: float = -1.0
    cost: costs.Cost = costs.Cost(
        (("strain_energy", 1.0, {"scale": 1e-3}), ("settling", 1.0, {"scale": 1e-3}), ("effort", 10.0))
    )
    aggregate: str = "mean"
    temperature: float = 1.0
    gradient: str = "full"
    window: int | None = None
    segments: int = 2

    def __post_init__(self):
        validate.choice("plant", self.plant, ("modal", "mjx"))
        if not self.tip_masses or not self.moves:
            raise ValueError("tip_masses, moves: need at least one scenario each")
        validate.nonnegative("tip_masses", self.tip_masses)
        validate.in_range("moves", self.moves, -math.pi, math.pi)
        validate.integer("T", self.T, 1)
        validate.positive("dt", self.dt)
        for name in ("kp", "ki", "kd"):
            validate.nonnegative(name, getattr(self, name))
        validate.positive("u_max", self.u_max)
        validate.choice("aggregate", self.aggregate, ("mean", "worst"))
        validate.choice("gradient", self.gradient, GRADIENTS)
        if self.window is not None:
            validate.integer("window", self.window, 1, self.T)
        if self.gradient == "truncated" and (self.window is None or self.T % self.window):
            raise ValueError(f"window: gradient='truncated' needs a window dividing T = {self.T}, got {self.window!r}")
        validate.integer("segments", self.segments, 1, 16)

    def scenarios(self):
        """(tip_mass [B], move [B]) for every pair of the grid."""
        m, mv = np.meshgrid(np.asarray(self.tip_masses, float), np.asarray(self.moves, float), indexing="ij")
        return m.reshape(-1), mv.reshape(-1)


def dsfb_controller(cfg: DSFBTuneConfig, law: str = "leaky"):
    """Hub PI servo + DSFB (``law`` 'leaky' | 'fixed' | 'integral') on joint 0."""
    servo = pid_servo(ServoConfig(dt=cfg.dt, n_joints=1, antiwindup="backcalc"))
    strain = dsfb(DSFBConfig(dt=cfg.dt, law=law, strain_index=(0,), strain_sign=(cfg.strain_sign,)))
    return compose(servo, strain)


def servo_cparams(cfg: DSFBTuneConfig) -> ServoParams:
    from flexjax.control.servo import servo_params

    return servo_params(kp=[cfg.kp], ki=[cfg.ki], kd=[cfg.kd], u_max=[cfg.u_max])


def make_dsfb_problem(cfg: DSFBTuneConfig, law: str = "leaky"):
    """Build ``loss(dsfb_params, tip_masses [B], moves [B], servo=None) -> scalar``.

    ``dsfb_params`` is a dict with any of ``alpha, beta, k0, k_fixed`` (and
    optionally ``kp, ki`` to tune the servo too; others stay at ``cfg``).
    Returns ``(loss, per_scenario)`` where ``per_scenario`` gives the cost [B].
    """
    ctrl = dsfb_controller(cfg, law)
    base_servo = servo_cparams(cfg)
    if cfg.plant == "modal":
        from flexjax.plants.modal import ModalBeamParams

        plant = PreparedModalPlant(3, cfg.dt)
        base = ModalBeamParams()

        def one(dp, m, move):
            mats = plant.prepare(base.replace(tip_mass=m))
            return _scenario_cost(cfg, plant, mats, plant.init(mats), ctrl, dp, base_servo, move)
    else:
        from flexjax.model.params import abduljabbar_one_link
        from flexjax.plants.mjx_arm import ArmPlant

        # the layout the tuning figures were measured with (the preset defaults to 4 fitted segments)
        spec, prm = abduljabbar_one_link(segments=cfg.segments, spring_layout="uniform")
        arm = ArmPlant(spec.replace(control_dt=cfg.dt), prm, action_mode="torque")
        plant = _FlatStrain(arm)

        def one(dp, m, move):
            p = prm.replace(tip_mass=jnp.asarray(m))
            return _scenario_cost(cfg, plant, p, arm.init(p), ctrl, dp, base_servo, move)

    def per_scenario(dp, tip_masses, moves):
        return jax.vmap(lambda m, mv: one(dp, m, mv))(jnp.asarray(tip_masses), jnp.asarray(moves))

    def loss(dp, tip_masses, moves):
        return costs.aggregate(per_scenario(dp, tip_masses, moves), cfg.aggregate, cfg.temperature)

    return loss, per_scenario


def _scenario_cost(cfg, plant, params, pstate, ctrl, dp, base_servo, move):
    dflt = dict(k_fixed=0.0, alpha=0.0, beta=0.0, k0=1.0)
    dflt.update({k: v for k, v in dp.items() if k in dflt})
    dcp = DSFBParams(**{k: jnp.asarray(v, float) for k, v in dflt.items()})
    scp = base_servo.replace(**{k: jnp.reshape(dp[k], (1,)) for k in ("kp", "ki", "kd") if k in dp})
    refs = jnp.full((cfg.T, 1), move)
    ys, us = closed_loop(plant, params, ctrl, (scp, dcp), pstate, refs, cfg.gradient, cfg.window)
    return cfg.cost(ys, us, cfg.dt)


def tune_dsfb(cfg: DSFBTuneConfig, init=None, steps: int = 40, learning_rate: float = 0.1, progress=print):
    """Tune alpha, beta (and any other keys of ``init``, e.g. k0, kp, ki) of the
    adaptive DSFB over ``cfg``'s scenarios with Adam in log space.

    Returns :class:`TuneResult` (params: dict of the tuned keys).
    """
    validate.integer("steps", steps, 1)
    validate.in_range("learning_rate", learning_rate, 0.0, 10.0, lo_open=True)  # a step in log space
    init = dict(alpha=1e6, beta=1.0, k0=5.0) if init is None else dict(init)
    loss, _ = make_dsfb_problem(cfg)
    m, mv = cfg.scenarios()
    import optax

    options = FUSION_ON if cfg.plant == "modal" else None
    return tune(lambda p: loss(p, m, mv), init, optax.adam(learning_rate), steps, True, progress,
                compiler_options=options, ad_mode=as_adjoint(cfg.gradient, cfg.window).ad_mode)
