"""Gradient-based tuning of controller parameters through simulated rollouts.

Generic loop::

    result = tune(loss_fn, init_params, optimizer=optax.adam(0.05), steps=100)

``loss_fn(params) -> scalar`` is any differentiable function of a params
pytree. With ``log_space=True`` the optimiser works on ``z = log(params)``
(every leaf must be > 0; gains and rates spanning decades then get steps of
comparable relative size and stay positive). Each iteration prints cost,
gradient norm (w.r.t. z) and params; ``result.history`` keeps them and
:func:`save_result` writes JSON + a cost-vs-iteration plot atomically.

Concrete problems:

* **Adaptive DSFB** (SPEC §2): hub PI servo + strain feedback u = PI(hub) - k(t) eps
  with the leaky law dk/dt = alpha eps^2 - beta k, tuned over a batch of
  scenarios (tip masses x move sizes), on the modal beam plant (default, cheap)
  or on the MJX segment arm (small model). :func:`dsfb_loss`.
* **LQR weights** (SPEC §4): Q = C'C + a G'G, R = p through the
  differentiable CARE, scored by :func:`lqr_metric`.

Gradient strategies of the closed loop (:func:`closed_loop`, ``gradient=``):

* ``"full"``: backprop through the whole horizon (stores every step);
* ``"remat"``: the same gradient, but each control step is wrapped in
  ``jax.checkpoint`` (memory O(state) per step, one extra forward);
* ``"truncated"``: the horizon is cut into windows of ``window`` steps and the
  state carried into each later window is ``stop_gradient``-ed. Memory and
  (for chaotic/unstable loops) gradient variance drop, but the gradient is
  **biased**: it ignores how the parameters shaped the state at each window
  start (e.g. the adapted gain k and the vibration left over from earlier
  windows), so it under-counts long-range effects; the bias vanishes as
  ``window -> T`` (``window = T`` equals ``"full"`` exactly);
* ``"forward"``: forward-mode AD (:mod:`flexjax.fit.autodiff`): one tangent per
  tuned parameter rides along the plain rollout, so nothing is stored or
  recomputed and there is no reverse pass. Exact like ``"full"``; the cheaper
  choice for a few parameters over long horizons (on a GPU, PERF_NOTES entry 17).
"""

from __future__ import annotations

import dataclasses
import functools
import math
from typing import Any, Callable, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from flexjax.fit import autodiff, costs
from flexjax._util import validate
from flexjax.control.base import closed_loop_step, compose
from flexjax.control.dsfb import DSFBConfig, DSFBParams, dsfb
from flexjax.control.servo import ServoConfig, ServoParams, pid_servo
from flexjax.plants.rollout import checkpoint_body
from flexjax._util.xla_flags import FUSION_ON

GRADIENTS = ("full", "remat", "truncated", "forward")


# =============================================================================
# generic optimiser loop
# =============================================================================


class TuneResult(NamedTuple):
    """Outcome of :func:`tune`.

    Attributes:
      params: params after the last step (natural space).
      best_params: params with the lowest cost seen.
      cost: cost at ``params``. best_cost: the lowest cost seen.
      history: list of dicts ``{iter, cost, grad_norm, params}`` (cost and
        gradient evaluated at the params of that iteration, before its update).
    """

    params: Any
    best_params: Any
    cost: float
    best_cost: float
    history: list


def to_plain(tree) -> Any:
    """Params pytree -> nested dicts/lists of floats (for JSON and printing)."""
    if dataclasses.is_dataclass(tree) and not isinstance(tree, type):
        return {f.name: to_plain(getattr(tree, f.name)) for f in dataclasses.fields(tree)}
    if isinstance(tree, dict):
        return {str(k): to_plain(v) for k, v in tree.items()}
    if isinstance(tree, (list, tuple)):
        return [to_plain(v) for v in tree]
    if tree is None:
        return None
    arr = np.asarray(tree, dtype=float)
    return arr.item() if arr.ndim == 0 else arr.tolist()


def format_values(tree) -> str:
    leaves = [np.asarray(x, dtype=float).reshape(-1) for x in jax.tree_util.tree_leaves(tree)]
    flat = np.concatenate(leaves) if leaves else np.zeros(0)
    return "[" + ", ".join(f"{v:.4g}" for v in flat) + "]"


def _mask(params, log_space):
    if isinstance(log_space, bool):
        return jax.tree_util.tree_map(lambda _: log_space, params)
    return log_space


def to_unconstrained(params, log_space=True):
    """Natural params -> optimiser variables z (log of the masked leaves)."""
    mask = _mask(params, log_space)
    for leaf, m in zip(jax.tree_util.tree_leaves(params), jax.tree_util.tree_leaves(mask)):
        if m and not isinstance(leaf, jax.core.Tracer) and np.any(np.asarray(leaf) <= 0):
            raise ValueError(f"init_params: log-space leaves must be > 0, got {np.asarray(leaf).tolist()}")
    return jax.tree_util.tree_map(lambda x, m: jnp.log(x) if m else jnp.asarray(x, float), params, mask)


def to_natural(z, log_space=True):
    """Optimiser variables z -> natural params (exp of the masked leaves)."""
    mask = _mask(z, log_space)
    return jax.tree_util.tree_map(lambda x, m: jnp.exp(x) if m else x, z, mask)


def make_optimizer(name: str = "adam", learning_rate: float = 0.05):
    """``"adam"`` (optax.adam) or ``"lbfgs"`` (optax.lbfgs with zoom line search)."""
    import optax

    validate.choice("optimizer", name, ("adam", "lbfgs"))
    validate.in_range("learning_rate", learning_rate, 0.0, 10.0, lo_open=True)
    return optax.adam(learning_rate) if name == "adam" else optax.lbfgs()


def tune(
    loss_fn: Callable[[Any], jax.Array],
    init_params: Any,
    optimizer: Any = None,
    steps: int = 100,
    log_space: bool | Any = True,
    progress: Callable[[str], None] | None = print,
    every: int = 1,
    tol_grad: float = 0.0,
    compiler_options: dict | None = None,
    ad_mode: str = "auto",
) -> TuneResult:
    """Minimise ``loss_fn`` over a params pytree by a gradient method.

    Args:
      loss_fn: ``params -> scalar`` (jax-differentiable, jit-able).
      init_params: starting params pytree.
      optimizer: an optax transformation, ``"adam"``/``"lbfgs"`` or None
        (adam, learning rate 0.05 in z). L-BFGS (``optax.lbfgs``) is detected
        and given the value and a value function for its line search.
      steps: number of iterations (>= 1).
      log_space: True (optimise log of every leaf; leaves > 0), False
        (identity), or a pytree of bools like ``init_params``.
      progress: callable receiving one line per printed iteration (None: quiet).
      every: print every ``every`` iterations.
      tol_grad: stop early when ||grad_z|| < tol_grad.
      compiler_options: of the jitted step (``flexjax._util.xla_flags.compiler_options(plant)``:
        CPU fusion back on for an analytic plant).
      ad_mode: ``"reverse"``, ``"forward"`` (:func:`flexjax.fit.autodiff.value_and_grad`:
        forward for a few params over a long horizon, no residuals stored) or
        ``"auto"`` (forward on a GPU for up to 32 params, else reverse:
        :func:`flexjax.fit.autodiff.resolve_mode`). A loss through a ``custom_vjp``
        needs ``"reverse"``.

    Returns:
      :class:`TuneResult`.
    """
    import optax

    validate.integer("steps", steps, 1)
    validate.integer("every", every, 1)
    validate.choice("ad_mode", ad_mode, autodiff.AD_CHOICES)
    if optimizer is None:
        optimizer = make_optimizer("adam")
    elif isinstance(optimizer, str):
        optimizer = make_optimizer(optimizer)
    mask = _mask(init_params, log_space)
    z = to_unconstrained(init_params, mask)
    ad_mode = autodiff.resolve_mode(ad_mode, z)
    f = lambda z: loss_fn(to_natural(z, mask))  # noqa: E731
    opt_state = optimizer.init(z)
    # L-BFGS's state carries its line-search info; it needs value and value_fn.
    is_lbfgs = "ScaleByLBFGSState" in repr(jax.tree_util.tree_structure(opt_state)) or any(
        type(s).__name__ == "ScaleByLBFGSState" for s in jax.tree_util.tree_leaves(opt_state, is_leaf=lambda s: hasattr(s, "_fields"))
    )

    if is_lbfgs:
        # reverse mode reuses the value and gradient of the line search's last point
        vg = optax.value_and_grad_from_state(f) if ad_mode == "reverse" else _stateless(autodiff.value_and_grad(f, "forward"))

        @functools.partial(jax.jit, compiler_options=compiler_options)
        def step(z, s):
            value, grad = vg(z, state=s)
            updates, s = optimizer.update(grad, s, z, value=value, grad=grad, value_fn=f)
            return optax.apply_updates(z, updates), s, value, grad
    else:
        vg = autodiff.value_and_grad(f, ad_mode)

        @functools.partial(jax.jit, compiler_options=compiler_options)
        def step(z, s):
            value, grad = vg(z)
            updates, s = optimizer.update(grad, s, z)
            return optax.apply_updates(z, updates), s, value, grad

    history, best_cost, best_z = [], math.inf, z
    for i in range(steps):
        z_new, opt_state, value, grad = step(z, opt_state)
        cost = float(value)
        gnorm = float(optax.tree.norm(grad) if hasattr(optax, "tree") else optax.global_norm(grad))
        natural = to_natural(z, mask)
        history.append(dict(iter=i, cost=cost, grad_norm=gnorm, params=to_plain(natural)))
        if progress is not None and (i % every == 0 or i == steps - 1):
            progress(f"iter {i:4d}  cost {cost:.6e}  |grad| {gnorm:.3e}  params {format_values(natural)}")
        if not np.isfinite(cost):
            raise ValueError(f"loss_fn: non-finite cost {cost} at iteration {i}, params {format_values(natural)}")
        if cost < best_cost:
            best_cost, best_z = cost, z
        z = z_new
        if gnorm < tol_grad:
            break
    final_cost = float(f(z))
    if final_cost < best_cost:
        best_cost, best_z = final_cost, z
    return TuneResult(to_natural(z, mask), to_natural(best_z, mask), final_cost, best_cost, history)


def _stateless(vg):
    return lambda z, state: vg(z)  # noqa: ARG005 - the signature of optax.value_and_grad_from_state's result


def save_result(result: TuneResult, out_dir, name: str = "tune", extra: dict | None = None):
    """Write ``<name>.json`` (history, final/best params and costs, ``extra``) and
    ``<name>_cost.png`` (cost vs iteration, log scale) atomically. Returns paths."""
    import pathlib

    from flexjax._util import io
    from flexjax.viz import plots

    out = pathlib.Path(out_dir)
    payload = dict(
        params=to_plain(result.params), best_params=to_plain(result.best_params), cost=result.cost,
        best_cost=result.best_cost, history=result.history, **(extra or {}),
    )
    p_json = io.write_json(out / f"{name}.json", payload)
    it = np.array([h["iter"] for h in result.history])
    c = np.array([h["cost"] for h in result.history])
    positive = bool(np.all(c > 0))
    p_png = plots.lines(out / f"{name}_cost.png", it, {"cost": c}, "iteration", "cost", title=name, logy=positive)
    return p_json, p_png


# =============================================================================
# closed loop with selectable gradient strategy
# =============================================================================


def closed_loop(plant, params, controller, cparams, pstate, refs, gradient: str = "full", window: int | None = None):
    """Closed-loop rollout ``T = len(refs)`` control steps.

    Args:
      plant: step-API plant; params: its params.
      controller: :class:`flexjax.control.base.Controller`; cparams its params.
      pstate: initial plant state. refs: references ``[T, ...]``.
      gradient: ``"full"`` | ``"remat"`` | ``"truncated"`` | ``"forward"`` (module
        docstring; ``"forward"`` builds the plain scan of ``"full"``, the mode of
        differentiation is the caller's: ``tune(..., ad_mode="forward")``).
      window: window length for ``"truncated"`` (must divide T).

    Returns:
      ``(ys, us)``: observations before each step ``[T, ...]``, actions ``[T, nu]``.
    """
    validate.choice("gradient", gradient, GRADIENTS)
    step = closed_loop_step(plant, controller)
    body = lambda carry, ref: step(params, cparams, carry, ref)  # noqa: E731
    if gradient == "remat":
        body = checkpoint_body(plant, params, body, state_index=0)
    carry = (pstate, controller.init(cparams))
    T = refs.shape[0]
    if gradient != "truncated":
        _, (ys, us) = jax.lax.scan(body, carry, refs)
        return ys, us
    if window is None:
        raise ValueError("window: required for gradient='truncated'")
    validate.integer("window", window, 1, T)
    if T % window:
        raise ValueError(f"window: {window} must divide the horizon T = {T}")

    def outer(carry, refs_w):
        carry, out = jax.lax.scan(body, carry, refs_w)
        # cut the dependence of later windows on this window's params (bias:
        # see the module docstring); the first window keeps d/d(init state).
        return jax.lax.stop_gradient(carry), out

    _, (ys, us) = jax.lax.scan(outer, carry, refs.reshape((T // window, window) + refs.shape[1:]))
    flat = lambda x: x.reshape((T,) + x.shape[2:])  # noqa: E731
    return jax.tree_util.tree_map(flat, ys), flat(us)


# =============================================================================
# modal plant with the matrices computed once per rollout
# =============================================================================


@dataclasses.dataclass(frozen=True)
class PreparedModalPlant:
    """The modal beam on the step API with ``params`` = precomputed matrices.

    :meth:`ModalBeamPlant.step` recomputes the modal analysis and the ZOH
    exponential every step; in a tuning loop the beam is fixed over the
    rollout, so :meth:`prepare` computes them once (still differentiable in
    the :class:`ModalBeamParams`) and :meth:`step`/:meth:`observe` are plain
    matrix products. Observations as :meth:`ModalBeamPlant.observe`, plus
    ``q``/``qd`` = hub angle/rate as [1] (for the PI servo) and ``strain`` [1].
    """

    n_modes: int = 3
    control_dt: float = 0.002

    @property
    def action_size(self) -> int:
        return 1

    def prepare(self, params) -> dict:
        from flexjax.plants.modal import ModalBeamPlant, hub_rows, linear_system

        Ad, Bd = ModalBeamPlant(self.n_modes, self.control_dt).discretize(params)
        _, _, C, G, Cs = linear_system(params, self.n_modes)
        H, Hd = hub_rows(params, self.n_modes)
        return dict(Ad=Ad, Bd=Bd, out=jnp.concatenate([C, G, H, Hd, Cs], axis=0))

    def init(self, mats, x0=None):
        from flexjax.plants.linear import LinearState

        n = 2 + 2 * self.n_modes
        x = jnp.zeros(n) if x0 is None else jnp.asarray(x0, float)
        return LinearState(x=x, t=jnp.zeros(()))

    def step(self, mats, state, action):
        from flexjax.plants.linear import LinearState

        x = mats["Ad"] @ state.x + mats["Bd"] @ jnp.reshape(action, (1,))
        return LinearState(x=x, t=state.t + self.control_dt)

    def observe(self, mats, state):
        tip, tip_vel, hub, hub_rate, strain = mats["out"] @ state.x
        return dict(
            x=state.x, tip=tip, tip_vel=tip_vel, hub_angle=hub, hub_rate=hub_rate, strain=strain[None],
            q=hub[None], qd=hub_rate[None], t=state.t,
        )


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


# =============================================================================
# (a) adaptive DSFB over a batch of scenarios
# =============================================================================


@dataclasses.dataclass(frozen=True)
class DSFBTuneConfig:
    """Adaptive-DSFB tuning problem (SPEC §2) on a one-joint arm.

    Each scenario: from rest, a step of the hub reference to ``move`` [rad]
    with tip mass ``m`` [kg]; ``T`` control steps. Cost per scenario =
    ``cost(ys, u, dt)``; scenarios are combined by ``aggregate``.

    Attributes:
      plant: ``"modal"`` (SPEC §4 beam, 3 modes) or ``"mjx"``
        (abduljabbar_one_link with ``segments`` segments, torque mode).
      tip_masses, moves: scenario grid (all pairs) [kg], [rad].
      T: horizon in control steps; dt: control period [s].
      kp, ki, kd, u_max: hub PI servo (N m/rad, N m/(rad s), N m s/rad, N m).
        The hub (3.2e-4 kg m^2) is light against the beam, so the hub angle
        follows the root slope almost instantly; rate feedback kd must stay
        small (kd dt / J_hub < ~2) or the sampled loop chatters.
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
            mats = plant.prepare(base.replace(m_tip=m))
            return _scenario_cost(cfg, plant, mats, plant.init(mats), ctrl, dp, base_servo, move)
    else:
        from flexjax.model.params import abduljabbar_one_link
        from flexjax.plants.mjx_arm import ArmPlant

        spec, prm = abduljabbar_one_link(segments=cfg.segments)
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
                compiler_options=options, ad_mode=ad_mode_of(cfg.gradient))


def ad_mode_of(gradient: str) -> str:
    """The AD mode (:data:`flexjax.fit.autodiff.AD_MODES`) of a closed-loop gradient strategy."""
    return "forward" if gradient == "forward" else "reverse"


# =============================================================================
# (b) LQR weights through the differentiable CARE
# =============================================================================


@dataclasses.dataclass(frozen=True)
class LQRTuneConfig:
    """Closed-loop metric for tuning the SPEC §4 LQR weights (a, p).

    From x(0) with q1(0) = ``q1_0`` (first flexible mode excited, as SPEC §4)
    the continuous closed loop u = -K(a, p) x is sampled exactly every ``dt``
    for ``T`` s and scored by

        J = sum_k dt (y_k^2 + c ydot_k^2 + w u_k^2) + lam * softpeak(|u|)^2

    (tip position y [m], velocity ydot [m/s], torque u [N m]; softpeak =
    :func:`flexjax.fit.costs.peak_torque`). With lam = 0 and T -> inf the optimum
    is the LQR itself, a = c, p = w (a built-in check); the peak-torque
    (actuator-effort) penalty lam > 0 moves the optimum to a larger p and a,
    still interior. Defaults c = 0.01, w = 1e-3, lam = 3e-3.
    """

    q1_0: float = 0.15
    T: float = 2.0
    dt: float = 0.002
    c: float = 0.01
    w: float = 1e-3
    lam: float = 3e-3
    temperature: float = 0.01
    n_modes: int = 3

    def __post_init__(self):
        validate.positive("T", self.T)
        validate.positive("dt", self.dt)
        for name in ("c", "w", "lam"):
            validate.nonnegative(name, getattr(self, name))
        validate.positive("temperature", self.temperature)
        validate.integer("n_modes", self.n_modes, 1, 10)

    @property
    def steps(self) -> int:
        return int(round(self.T / self.dt))


def lqr_metric(weights, cfg: LQRTuneConfig = LQRTuneConfig(), beam=None):
    """Closed-loop metric J (see :class:`LQRTuneConfig`) of LQR(a, p).

    Args:
      weights: dict with ``a`` (s^2) and ``p`` (1/(N m)^2 scale), scalars > 0.
      beam: :class:`ModalBeamParams` (default SPEC §4).

    Differentiable in a, p (implicit CARE VJP) and in the beam params.
    """
    from flexjax.control.lqr import lqr, output_weights
    from flexjax.plants.modal import ModalBeamParams, linear_system

    beam = ModalBeamParams() if beam is None else beam
    A, B, C, G, _ = linear_system(beam, cfg.n_modes)
    K, _, _ = lqr(A, B, output_weights(C, G, weights["a"]), jnp.reshape(weights["p"], (1, 1)), eigs=False)
    Ad = jax.scipy.linalg.expm((A - B @ K) * cfg.dt)
    x0 = jnp.zeros(A.shape[0]).at[2].set(cfg.q1_0)
    _, xs = jax.lax.scan(lambda x, _: (Ad @ x, x), x0, None, length=cfg.steps)
    y, yd, u = xs @ C[0], xs @ G[0], -(xs @ K.T)
    ys = dict(y=y, yd=yd)
    integral = cfg.dt * jnp.sum(y**2 + cfg.c * yd**2) + cfg.w * costs.effort(ys, u, cfg.dt)
    return integral + cfg.lam * costs.peak_torque(ys, u, cfg.dt, cfg.temperature) ** 2


LQR_REFERENCE = dict(a=0.01, p=0.1)  # SPEC §4 reference weights


def tune_lqr(cfg: LQRTuneConfig = LQRTuneConfig(), init=None, steps: int = 60, progress=print):
    """Tune (a, p) by L-BFGS in log space on :func:`lqr_metric`. Returns :class:`TuneResult`."""
    init = dict(LQR_REFERENCE) if init is None else dict(init)
    init = {k: jnp.asarray(v, float) for k, v in init.items()}
    # reverse: the metric goes through the Riccati solver's custom_vjp, which forward mode cannot
    return tune(lambda w: lqr_metric(w, cfg), init, "lbfgs", steps, True, progress, tol_grad=1e-10,
                compiler_options=FUSION_ON, ad_mode="reverse")


def nelder_mead_lqr(cfg: LQRTuneConfig = LQRTuneConfig(), init=None, xatol: float = 1e-4):
    """Derivative-free check: scipy Nelder-Mead on the same metric in (log a, log p).

    Returns dict(a, p, cost, nfev).
    """
    import scipy.optimize

    init = dict(LQR_REFERENCE) if init is None else init
    f = jax.jit(lambda z: lqr_metric(dict(a=jnp.exp(z[0]), p=jnp.exp(z[1])), cfg))
    res = scipy.optimize.minimize(
        lambda z: float(f(jnp.asarray(z))), np.log([init["a"], init["p"]]), method="Nelder-Mead",
        options=dict(xatol=xatol, fatol=1e-12, maxiter=2000),
    )
    return dict(a=float(np.exp(res.x[0])), p=float(np.exp(res.x[1])), cost=float(res.fun), nfev=int(res.nfev))


def grid_lqr(cfg: LQRTuneConfig = LQRTuneConfig(), a_range=(1e-4, 1.0), p_range=(1e-4, 10.0), n: int = 21):
    """Log-spaced grid search on the same metric. Returns dict(a, p, cost, step) where
    ``step`` is the grid's log-spacing (its resolution) in (ln a, ln p)."""
    la = np.linspace(np.log(a_range[0]), np.log(a_range[1]), n)
    lp = np.linspace(np.log(p_range[0]), np.log(p_range[1]), n)
    f = jax.jit(jax.vmap(lambda x, y: lqr_metric(dict(a=jnp.exp(x), p=jnp.exp(y)), cfg)))
    A_, P_ = np.meshgrid(la, lp, indexing="ij")
    J = np.asarray(f(jnp.asarray(A_.ravel()), jnp.asarray(P_.ravel()))).reshape(n, n)
    i, j = np.unravel_index(np.nanargmin(J), J.shape)
    return dict(a=float(np.exp(la[i])), p=float(np.exp(lp[j])), cost=float(J[i, j]),
                step=(float(la[1] - la[0]), float(lp[1] - lp[0])), grid=J)
