"""Point-to-point moves: plain step vs trapezoid vs ZV/ZVD input shaping vs model feed-forward.

Two plants, the same comparison on each:

* **modal arm** (docs/physics.md, :class:`flexjax.plants.modal.ModalBeamPlant`, 3 modes,
  analytic and cheap): hub angle 0 -> 20°;
* **MJX two-link arm** (docs/physics.md, ``sasaki_two_link(calibrated=True)``, the drive
  springs flexjax/experiments/dsfb_two_link validated its DSFB gain on; torque mode;
  quick: 1 segment per link, full: 3): joints 2 and 3 by 20° each.

Feedback is a PI servo with velocity feedback (``control.servo.pid_servo``) on
the hub / motor angles, gains from a bandwidth ``w`` on the rigid inertia
(MJX: kp = J w², kd = 1.4 J w, ki = kp w / 10 on the
reflected motor inertia; modal arm: fixed gains, see MODAL_KP), optionally plus direct strain feedback
(``control.dsfb``, fixed gain; MJX: 0.45 N m per N m of measured root moment
ε·Z·E on joints 2 / 3, sign and units of flexjax/experiments/dsfb_two_link). Commands (all reach the same goal):

* ``step``: the goal as a step at ``T_START``;
* ``trapezoid``: a linear ramp over ``T_MOVE``;
* ``zv`` / ``zvd``: the step through a ZV / ZVD shaper (``flexjax.control.shaping``);
* ``feedforward``: a min-jerk plan over ``T_MOVE`` as the servo reference plus the
  model's feed-forward torque (``flexjax.control.feedforward``; two-degree-of-freedom
  control with :func:`flexjax.control.feedforward.with_feedforward`): the rigid-mode
  inertia ``J_total theta''`` for the modal arm (rigid/flexible partition) and
  rigid-body inverse dynamics (``mj_inverse``) for the MJX arm.

Shaper design (documented choice). The shapers cancel the *servo-loaded* first
mode, the one that rings after a move. For the beam, the free-hub first mode of
``modal_analysis`` (2.53 Hz) is not it: the stiff hub servo nearly clamps the hub
and the ringing mode is the clamped-like ~0.49 Hz mode. So the design frequency
and damping come from the eigenvalues of the linear model of
``modal.linear_system`` with the PI servo (and, for the DSFB rows, the strain
feedback) closed around it (the free-hub ``modal_analysis`` frequency is
reported next to it); each loop gets the shaper of its own mode. For the MJX
arm, ``modes.modal_frequencies`` (:mod:`flexjax.model.modes`) with the servo kp as joint stiffness gives
the frequencies and mode shapes; the design mode is the lowest one that lives
mostly on the pitch (x-axis) joints, and its damping ratio is the modal one,
``zeta = phi^T C phi / (2 omega phi^T M phi)`` with C the joint dampers plus the
servo kd (the PI loop's mode, also used with DSFB). ``T_MOVE`` for the trapezoid and the min-jerk plan is the ZV duration
(half the damped period), so they are as slow as the ZV-shaped step.

Robustness: shapers and feed-forward are designed on the nominal model and run
with the tip mass at 50 %, 100 % and 150 % of nominal.

Metrics per (plant, command, feedback, load): residual vibration = RMS of the
root strain about its mean after every command has ended (from
``T_START + ZVD duration + SETTLE_MARGIN`` to the end; µε), move time = 2 % settling
time of the tip angle (modal: tip / L, about the goal; MJX: the moved joints'
link angles, about their resting angle, the mean over the residual window: the
servo holds the motor angles at the goal and gravity sags the links on the
drive springs, reported as ``static_error_deg``) after ``T_START`` [s], inf
unless the band then holds for one design period before the end of the run;
peak |torque| [N m] (MJX: applied, after the torque limit). Writes ``modal_strain.png``,
``mjx_strain.png``, ``robustness.png``, ``metrics.json``, ``timeseries.npz``.
"""

from __future__ import annotations

import pathlib
import time

import jax
import jax.numpy as jnp
import numpy as np

from flexjax.control import feedforward as ff, shaping
from flexjax.viz import plots
from flexjax.model import params as P
from flexjax._util import io
from flexjax.control.base import compose
from flexjax.control.closed_loop import closed_loop
from flexjax.plants.base import ObservationWrapper
from flexjax.control.dsfb import DSFBConfig, DSFBParams, dsfb
from flexjax.control.servo import ServoConfig, pid_servo, servo_params
from flexjax.cli.experiments_registry import format_table
from flexjax.model.params import section_moduli
from flexjax.plants import modal
from flexjax.control.references import min_jerk_derivs, step as step_ref, trapezoid
from flexjax._util.xla_flags import compiler_options

# the spring layout these results were measured with (the presets default to 4 fitted segments)
LAYOUT = "uniform"

COMMANDS = ("step", "trapezoid", "zv", "zvd", "feedforward")
LOADS = {"tip x0.5": 0.5, "nominal": 1.0, "tip x1.5": 1.5}
T_START = 0.1  # s
SETTLE_MARGIN = 0.3  # s after the longest command before the residual window
SETTLE_FRAC = 0.02

MODAL_GOAL = float(np.deg2rad(20.0))  # hub angle [rad]
# Hub servo gains. The hub itself is light (3.2e-4 kg m^2) and the hub rate
# carries the high modes, so sampled rate feedback is unstable above kd ~ 0.5 at
# 2 ms (kd = 1.4 J_total w with w = 4 pi would be 1.0); these keep the sampled
# loop stable (checked in modal_setup) and leave the first mode lightly damped.
MODAL_KP, MODAL_KI, MODAL_KD = 2.0, 1.0, 0.1  # N m/rad, N m/(rad s), N m s/rad
# signed DSFB gains tried, u = +k * strain [N m per unit strain] (see _modal_dsfb_gain)
MODAL_DSFB_GRID = (-300.0, -100.0, -30.0, -10.0, 10.0, 30.0, 100.0)

MJX_GOAL = (0.0, float(np.deg2rad(20.0)), float(np.deg2rad(20.0)))  # joints 1..3 [rad]
MJX_SERVO_W = 40.0  # rad/s
# the paper's fixed gain in flexjax/experiments/dsfb_two_link's units: N m of torque per N m of
# measured root moment ε·Z·E (dimensionless), on joints 2 / 3 from links 1 / 2
MJX_DSFB_K = 0.45


def _f(x):
    return jnp.asarray(x, jnp.result_type(float))


# --- commands ------------------------------------------------------------------------------


def commands(goal, dt: float, T: int, omega: float, zeta: float, t_move: float):
    """Reference samples for every command but feed-forward, and the min-jerk plan.

    Args:
      goal: [nj] targets (rad). dt, T: control grid. omega, zeta: design mode
        (rad/s, -). t_move: ramp / min-jerk duration [s].

    Returns:
      dict name -> [T, nj] references; ``plan`` is the min-jerk ``t -> (q, q', q'')``.
    """
    goal = _f(goal)
    t = dt * jnp.arange(T, dtype=goal.dtype)
    step_r = step_ref(t, goal, T_START)
    out = dict(
        step=step_r,
        trapezoid=trapezoid(t, goal, t_move, 1e6, 1.0, delay=T_START),
        zv=shaping.shape_sampled(shaping.zv(omega, zeta), step_r, dt),
        zvd=shaping.shape_sampled(shaping.zvd(omega, zeta), step_r, dt),
    )
    plan = lambda tt: min_jerk_derivs(tt, jnp.zeros_like(goal), goal, T_START, t_move)  # noqa: E731
    out["feedforward"] = plan(t)[0]
    return out, plan


# --- modal arm ------------------------------------------------------------------------------------


def modal_setup(params: modal.ModalBeamParams | None = None, n_modes: int = 3,
                gains: tuple[float, float, float] = (MODAL_KP, MODAL_KI, MODAL_KD)):
    """Plant, servo gains and the servo-loaded design mode of the modal arm.

    Returns a dict: plant, params, servo (ServoParams), omega_design, zeta_design
    (first flexible closed-loop pair), omega_free (``modal_analysis``), J_total.
    """
    params = modal.ModalBeamParams() if params is None else params
    plant = modal.ModalBeamPlant(n_modes=n_modes)
    modes = modal.modal_analysis(params, n_modes)
    J = float(modes.J_total)
    kp, ki, kd = gains
    sp = servo_params(kp, ki, kd)
    A, B, _, _, _ = (np.asarray(m) for m in modal.linear_system(params, n_modes))
    H, Hd = (np.asarray(m) for m in modal.hub_rows(params, n_modes))
    Ad, Bd = (np.asarray(m) for m in plant.discretize(params))
    rho = float(np.max(np.abs(np.linalg.eigvals(Ad - Bd @ (kp * H + kd * Hd)))))
    if rho >= 1.0:
        raise ValueError(f"gains: the sampled PD loop is unstable (spectral radius {rho:.6f}); lower kd")
    setup = dict(plant=plant, params=params, servo=sp, omega_free=float(modes.omega[0]), J_total=J,
                 kp=kp, ki=ki, kd=kd)
    setup["omega_design"], setup["zeta_design"] = closed_loop_mode(setup, 0.0)
    return setup


def closed_loop_mode(setup, k_dsfb: float):
    """(omega [rad/s], zeta) of the slowest oscillatory pole pair of the continuous loop.

    The loop: modal arm + PI servo on the hub angle with rate feedback, u = kp e +
    z - kd hub_rate, z' = ki e, + DSFB u = k_dsfb * strain (the sign of
    :func:`modal_controller`). That pair is the servo-loaded first bending mode.
    """
    prm, n = setup["params"], setup["plant"].n_modes
    A, B, _, _, Cs = (np.asarray(m) for m in modal.linear_system(prm, n))
    H, Hd = (np.asarray(m) for m in modal.hub_rows(prm, n))
    N = A.shape[0]
    aug = np.zeros((N + 1, N + 1))
    aug[:N, :N] = A - B @ (setup["kp"] * H + setup["kd"] * Hd - k_dsfb * Cs)
    aug[:N, N] = B[:, 0]
    aug[N, :N] = -setup["ki"] * H[0]
    lam = np.linalg.eigvals(aug)
    if lam.real.max() >= 0:
        raise ValueError(f"closed_loop_mode: the loop is unstable for k_dsfb = {k_dsfb}")
    lam = lam[lam.imag > 1e-9]
    first = lam[np.argmin(np.abs(lam))]
    return float(abs(first)), float(-first.real / abs(first))


def _modal_dsfb_gain(setup) -> float:
    """Fixed DSFB gain from a small grid: the one that damps the design mode most.

    Signed gain k_cl with u = +k_cl * strain (which sign damps depends on the
    servo gains: the hub and the root strain are not collocated with the tip).
    Gains whose continuous or sampled (2 ms) loop is unstable are skipped.
    """
    prm, n = setup["params"], setup["plant"].n_modes
    H, Hd = (np.asarray(m) for m in modal.hub_rows(prm, n))
    Cs = np.asarray(modal.linear_system(prm, n)[4])
    Ad, Bd = (np.asarray(m) for m in setup["plant"].discretize(prm))
    best, best_z = 0.0, setup["zeta_design"]
    for k in MODAL_DSFB_GRID:
        rho = np.max(np.abs(np.linalg.eigvals(Ad - Bd @ (setup["kp"] * H + setup["kd"] * Hd - k * Cs))))
        if rho >= 1.0:
            continue
        try:
            _, z = closed_loop_mode(setup, k)
        except ValueError:
            continue
        if z > best_z:
            best, best_z = k, z
    return best


def modal_controller(dt: float, sign: float = -1.0):
    """compose(PI servo on the hub angle, fixed-gain DSFB u = -k * sign * strain)."""
    servo = pid_servo(ServoConfig(dt=dt, n_joints=1, antiwindup="none", q_key="hub_angle", qd_key="hub_rate"))
    strain_fb = dsfb(DSFBConfig(dt=dt, law="fixed", strain_index=(0,), strain_sign=(float(sign),), strain_key="strain"))
    return compose(servo, strain_fb)


def _dsfb_p(k):
    k = _f(k)
    return DSFBParams(k_fixed=k, alpha=0.0 * k, beta=0.0 * k, k0=1.0 + 0.0 * k)


def modal_rollout(plant, params, servo_p, k_dsfb, ref, tau_ff, sign: float = -1.0):
    """Closed loop on the modal arm. ref [T, 1] rad, tau_ff [T] N m, k_dsfb [] >= 0 N m;
    DSFB u = -k_dsfb * sign * strain.

    Returns dict of [T] series: tip [m], hub [rad], strain [-], u [N m]. Traceable
    in everything (the gradient tests differentiate through it).
    """
    ctrl = ff.with_feedforward(modal_controller(plant.control_dt, sign), tau_ff)
    ys, us = closed_loop(plant, params, ctrl, (servo_p, _dsfb_p(k_dsfb)), plant.init(params, None), ref)
    return dict(tip=ys["tip"], hub=ys["hub_angle"], strain=ys["strain"], u=us[:, 0])


def residual_rms(strain, t, t_from):
    """RMS of ``strain`` about its mean for t >= t_from (works on jnp arrays; differentiable)."""
    sel = jnp.asarray(np.asarray(t) >= t_from)
    x = jnp.where(sel, strain, 0.0)
    n = jnp.sum(sel)
    mean = jnp.sum(x) / n
    return jnp.sqrt(jnp.sum(jnp.where(sel, (strain - mean) ** 2, 0.0)) / n)


def settling_time(t, x, goal, t_start, frac=SETTLE_FRAC, center=None, hold=0.0):
    """First time after ``t_start`` from which |x - center| <= frac |goal| holds to the end (inf if never).

    ``center`` defaults to ``goal``; the MJX arm passes its resting angle (see :func:`run_mjx`).
    The band must hold for at least ``hold`` seconds before the end of the run, else inf
    (an oscillation that just passes through the band at the end has not settled).
    """
    t, x = np.asarray(t), np.asarray(x)
    center = goal if center is None else center
    bad = np.nonzero(np.abs(x - center) > frac * abs(goal))[0]
    if len(bad) == 0:
        return 0.0
    if bad[-1] + 1 >= len(t) or t[-1] - t[bad[-1] + 1] < hold:
        return float("inf")
    return float(t[bad[-1] + 1] - t_start)


def _timing(w_d: float, z_d: float, dt: float, tail: float):
    """Run timing from the design mode: (damped period t_d, ramp time t_move = t_d / 2, start of the
    residual window t_res, horizon = t_res + tail, control steps T, time grid t [T])."""
    t_d = 2 * np.pi / (w_d * np.sqrt(1 - z_d**2))
    t_res = T_START + t_d + SETTLE_MARGIN
    horizon = t_res + tail
    T = int(round(horizon / dt))
    return t_d, t_d / 2, t_res, horizon, T, np.arange(T) * dt


def run_modal(quick: bool):
    setup = modal_setup()
    plant, prm0 = setup["plant"], setup["params"]
    dt = plant.control_dt
    w_d, z_d = setup["omega_design"], setup["zeta_design"]
    t_d, t_move, t_res, horizon, T, t = _timing(w_d, z_d, dt, 2.0 if quick else 4.0)
    k_fb = _modal_dsfb_gain(setup)
    w_fb, z_fb = closed_loop_mode(setup, k_fb)
    # Shapers are designed per loop (DSFB moves the mode); the ramp timing stays.
    refs = {"PI": commands([MODAL_GOAL], dt, T, w_d, z_d, t_move)[0],
            "PI+DSFB": commands([MODAL_GOAL], dt, T, w_fb, z_fb, t_move)[0]}
    plan = commands([MODAL_GOAL], dt, T, w_d, z_d, t_move)[1]
    tau_ff = ff.modal_feedforward(setup["J_total"], lambda tt: tuple(v[..., 0] for v in plan(tt)), dt, T)
    # u = +k_fb strain  <=>  dsfb gain |k_fb| with strain_sign -sign(k_fb)
    sign = -1.0 if k_fb >= 0 else 1.0
    go = jax.jit(lambda prm, k, r, u_ff: modal_rollout(plant, prm, setup["servo"], k, r, u_ff, sign),
                 compiler_options=compiler_options(plant))
    results, series = {}, {"t": t}
    zeros = jnp.zeros(T)
    for load, scale in LOADS.items():
        prm = prm0.replace(tip_mass=_f(prm0.tip_mass * scale))
        for cmd in COMMANDS:
            for fb, k in (("PI", 0.0), ("PI+DSFB", abs(k_fb))):
                ys = jax.tree_util.tree_map(np.asarray, go(prm, k, refs[fb][cmd], tau_ff if cmd == "feedforward" else zeros))
                angle = ys["tip"] / float(prm.length)
                results[f"{cmd}/{fb}/{load}"] = dict(
                    residual_strain_rms_ue=float(residual_rms(ys["strain"], t, t_res)) * 1e6,
                    move_time_s=settling_time(t, angle, MODAL_GOAL, T_START, hold=t_d),
                    peak_torque_nm=float(np.max(np.abs(ys["u"]))),
                )
                if load == "nominal":
                    series[f"modal_{cmd}_{fb}_strain"] = ys["strain"]
                    series[f"modal_{cmd}_{fb}_tip_angle"] = angle
    design = dict(omega_design_rad_s=w_d, f_design_hz=w_d / (2 * np.pi), zeta_design=z_d,
                  f_free_hub_modal_analysis_hz=setup["omega_free"] / (2 * np.pi), t_move_s=t_move,
                  residual_window_from_s=t_res, horizon_s=horizon, dsfb_gain_nm_per_strain=k_fb,
                  f_design_with_dsfb_hz=w_fb / (2 * np.pi), zeta_design_with_dsfb=z_fb,
                  servo=dict(kp=setup["kp"], ki=setup["ki"], kd=setup["kd"]))
    return dict(design=design, cases=results), series


# --- MJX arm ----------------------------------------------------------------------------------------


def _mjx_servo(prm):
    J = np.asarray(prm.armature)
    kp = J * MJX_SERVO_W**2
    return servo_params(kp, kp * MJX_SERVO_W / 10.0, 1.4 * J * MJX_SERVO_W, u_max=np.asarray(prm.torque_limit))


def mjx_design_mode(plant, prm):
    """(omega [rad/s], zeta) of the lowest servo-loaded mode living on the pitch joints."""
    from flexjax.model import modes

    sp = _mjx_servo(prm)
    loaded = prm.replace(servo_kp=np.asarray(sp.kp))
    freqs, shapes = modes.modal_frequencies(plant.spec, loaded, model=plant.mj_model, include_servo=True)
    M = modes.mass_matrix(plant.mj_model)
    C = np.diag(np.asarray(plant.mj_model.dof_damping, float))
    for j, dof in zip(range(plant.spec.n_joints), plant.layout.motor_dofs()):
        C[dof, dof] += float(np.asarray(sp.kd)[j])
    x_dofs = [plant.layout.dof_index(n) for n, j in enumerate(plant.layout.joints) if j.axis == "x"]
    for i, f in enumerate(freqs):
        v = shapes[:, i]
        if f > 0.05 and np.sum(v[x_dofs] ** 2) / np.sum(v**2) > 0.5:
            omega = 2 * np.pi * float(f)
            zeta = float(v @ C @ v / (2 * omega * (v @ M @ v)))
            return omega, min(zeta, 0.3)
    raise ValueError("mjx_design_mode: no pitch-plane mode found")


class _MotorChannels(ObservationWrapper):
    """The MJX arm with the channels its servo and strain feedback read added to ``observe``:
    ``qd_motor`` [nj] encoder rates (rad/s) and ``strain_moment`` [nl] the pitch-plane root
    moment eps·Z·E (N m; ``ze`` [nl] = Z·E, N m per unit strain)."""

    def __init__(self, plant, ze):
        super().__init__(plant)
        self.ze = ze

    def extra(self, y, state):
        y["qd_motor"] = state.data.qvel[jnp.array(self.plant.layout.motor_dofs())]
        y["strain_moment"] = y["strain"][:, 0] * self.ze  # root moment [N m]
        return y


def run_mjx(quick: bool):
    from flexjax.plants.mjx_arm import ArmPlant

    segments = 1 if quick else 3
    spec, prm0 = P.sasaki_two_link(segments=segments, calibrated=True, spring_layout=LAYOUT)
    plant = ArmPlant(spec, prm0, action_mode="torque")
    dt = plant.control_dt
    w_d, z_d = mjx_design_mode(plant, prm0)
    t_d, t_move, t_res, horizon, T, t = _timing(w_d, z_d, dt, 0.6 if quick else 1.5)
    refs, plan = commands(MJX_GOAL, dt, T, w_d, z_d, t_move)
    tau_ff = jnp.asarray(ff.arm_feedforward(plant, prm0, plan, T))
    sp = _mjx_servo(prm0)
    servo = pid_servo(ServoConfig(dt=dt, n_joints=3, antiwindup="backcalc", q_key="q_motor", qd_key="qd_motor"))
    strain_fb = dsfb(DSFBConfig(dt=dt, law="fixed", strain_index=(-1, 0, 1), strain_sign=(0.0, 1.0, 1.0),
                                strain_key="strain_moment"))
    base = compose(servo, strain_fb)

    def one(prm, k, ref, u_ff):
        ze = prm.youngs_modulus * section_moduli(spec, prm)[:, 0]  # [2] N m per unit strain
        ctrl = ff.with_feedforward(base, u_ff)
        ys, us = closed_loop(_MotorChannels(plant, ze), prm, ctrl, (sp, _dsfb_p(k)), plant.init(prm), ref)
        return dict(q=ys["q"], strain=ys["strain"][:, :, 0], u=us)

    go = jax.jit(jax.vmap(one))
    cases = [(load, cmd, fb) for load in LOADS for cmd in COMMANDS for fb in ("PI", "PI+DSFB")]
    zeros = jnp.zeros_like(tau_ff)

    def prm_for(scale):
        return jax.tree_util.tree_map(_f, prm0.replace(tip_mass=np.asarray(float(prm0.tip_mass) * scale)))

    batch_prm = jax.tree_util.tree_map(lambda *x: jnp.stack(x), *[prm_for(LOADS[c[0]]) for c in cases])
    ks = jnp.asarray([MJX_DSFB_K if c[2] == "PI+DSFB" else 0.0 for c in cases])
    rs = jnp.stack([refs[c[1]] for c in cases])
    us = jnp.stack([tau_ff if c[1] == "feedforward" else zeros for c in cases])
    ts = time.perf_counter()
    ys = jax.tree_util.tree_map(np.asarray, go(batch_prm, ks, rs, us))
    wall = time.perf_counter() - ts
    if not np.all(np.isfinite(ys["q"])):
        raise FloatingPointError("MJX arm: simulation diverged")
    results, series = {}, {"mjx_t": t}
    goal = np.asarray(MJX_GOAL)
    u_lim = np.asarray(prm0.torque_limit)
    for b, (load, cmd, fb) in enumerate(cases):
        eps = ys["strain"][b]
        res = [float(residual_rms(eps[:, i], t, t_res)) * 1e6 for i in range(2)]
        # The servo holds the motor angles at the goal; gravity sags the links on the drive
        # springs, so the links come to rest off the goal (static_error). Move time: settling
        # about that resting angle (mean over the residual window), band 2 % of the move.
        rest = ys["q"][b][t >= t_res].mean(axis=0)
        move = max(settling_time(t, ys["q"][b][:, j], goal[j], T_START, center=rest[j], hold=t_d) for j in (1, 2))
        u = np.clip(ys["u"][b], -u_lim, u_lim)  # the torque the plant applies
        results[f"{cmd}/{fb}/{load}"] = dict(
            residual_strain_rms_ue=res, move_time_s=move, peak_torque_nm=np.max(np.abs(u), axis=0).tolist(),
            static_error_deg=np.rad2deg(rest - goal).tolist(),
        )
        if load == "nominal":
            series[f"mjx_{cmd}_{fb}_strain"] = eps
            series[f"mjx_{cmd}_{fb}_q"] = ys["q"][b]
    design = dict(omega_design_rad_s=w_d, f_design_hz=w_d / (2 * np.pi), zeta_design=z_d, t_move_s=t_move,
                  residual_window_from_s=t_res, horizon_s=horizon, segments=segments, substeps=plant.substeps,
                  dsfb_gain_nm_per_nm=MJX_DSFB_K, batch_wall_s_with_compile=wall)
    return dict(design=design, cases=results), series


# --- driver --------------------------------------------------------------------------------------------


def _rows(res, scalarize):
    rows = []
    for key, m in res["cases"].items():
        cmd, fb, load = key.split("/")
        rows.append([cmd, fb, load, scalarize(m["residual_strain_rms_ue"]), m["move_time_s"],
                     scalarize(m["peak_torque_nm"])])
        if "static_error_deg" in m:
            rows[-1].append(float(np.max(np.abs(m["static_error_deg"]))))
    return rows


def run(out_dir, quick: bool = False, include_mjx: bool = True) -> dict:
    """Run the comparison (see the module docstring); returns the metrics dict.

    ``include_mjx=False`` runs the modal-arm part only (cheap; for tests).
    """
    t0 = time.perf_counter()
    out = pathlib.Path(out_dir)
    metrics = dict(experiment="shaping_feedforward", quick=bool(quick))
    modal_res, series = run_modal(quick)
    metrics["modal"] = modal_res
    headers = ["command", "feedback", "load", "residual ε RMS [µε]", "move time [s]", "peak |u| [N m]"]
    d = modal_res["design"]
    print(f"modal arm: design mode {d['f_design_hz']:.3f} Hz, zeta {d['zeta_design']:.3f} "
          f"(free-hub modal_analysis: {d['f_free_hub_modal_analysis_hz']:.3f} Hz), move {d['t_move_s']:.2f} s")
    print(format_table(headers, _rows(modal_res, float)))
    if include_mjx:
        mjx_res, mjx_series = run_mjx(quick)
        metrics["mjx"] = mjx_res
        series.update(mjx_series)
        d = mjx_res["design"]
        print(f"\nMJX arm (calibrated drives, {d['segments']} segment(s)/link): design mode {d['f_design_hz']:.3f} Hz, "
              f"zeta {d['zeta_design']:.3f}, move {d['t_move_s']:.2f} s; residual = max over links, "
              f"peak and static error = max over joints")
        print(format_table(headers + ["static error [°]"], _rows(mjx_res, lambda v: float(np.max(v)))))
    _plots(out, series, metrics)
    io.write_npz(out / "timeseries.npz", **series)
    metrics["wall_s"] = time.perf_counter() - t0
    io.write_json(out / "metrics.json", metrics)
    print(f"wrote {out}/: modal_strain.png, robustness.png{', mjx_strain.png' if include_mjx else ''}, "
          f"timeseries.npz, metrics.json")
    return metrics


def _plots(out, series, metrics):
    t = series["t"]
    plots.lines(out / "modal_strain.png", t, {c: series[f"modal_{c}_PI_strain"] * 1e6 for c in COMMANDS},
                "time [s]", "root strain [µε]", "modal arm, PI, nominal tip mass")
    if "mjx" in metrics:
        plots.lines(out / "mjx_strain.png", series["mjx_t"],
                    {c: series[f"mjx_{c}_PI_strain"][:, 0] * 1e6 for c in COMMANDS},
                    "time [s]", "link 1 root strain [µε]", "MJX arm, PI, nominal tip mass")
    ratios = np.linspace(0.5, 1.5, 101)
    d = metrics["modal"]["design"]
    w, z = d["omega_design_rad_s"], d["zeta_design"]
    curves = {name: (ratios, np.asarray(shaping.robustness_curve(fn(w, z), w, z, ratios)))
              for name, fn in (("ZV", shaping.zv), ("ZVD", shaping.zvd))}
    shaping.plot_robustness(curves, str(out / "robustness.png"), title="shaper robustness (modal arm design mode)")
