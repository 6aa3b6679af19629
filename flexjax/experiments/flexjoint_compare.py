"""Flexible-joint composite link (docs/physics.md) — PID vs pole placement vs LQR, kc = 0, 1, 5.

Plant: :class:`flexjax.plants.flexjoint.FlexJointPlant` (x = [θ, α, θ̇, α̇], input
motor voltage, exact 2 ms zero-order hold), default lab-rig parameters.
Task: a step of the hub angle reference from 0 to 30° at t = 0.

Fair comparison (documented choice). Without an actuator limit any design can
be made faster by raising its gains, so all three share the same *proportional
hub-angle gain* K_θ = 10 V / 30° = 19.1 V/rad: each starts the step with the
same 10 V (the usual ±10 V amplifier range), and they differ only in how they
use the other signals:

* **PID** on θ (``control.servo.pid_servo``, derivative on θ̇, back-calculation
  anti-windup unused since no limit): Kp = K_θ; Kd, Ki picked from a grid for
  the shortest 2% settling time of the link tip angle θ + α, per kc;
* **pole placement** (``control.place``, Ackermann): a dominant pair
  ω_n (-0.9 ± 0.436j) (damping 0.9) and the link pair kept at the open-loop
  link frequency |s_link| but with damping 0.9, with ω_n solved (bisection) so
  that the placed gain has K_θ as above; one design per kc, not tuned;
* **LQR** (``control.lqr``): Q = diag(K_θ², q_α, 0, q_α̇), R = 1 (which gives
  exactly K_θ on θ), (q_α, q_α̇) picked from a grid for the shortest tip
  settling, per kc.

State feedback acts on the error x - x_ref with x_ref = [r, 0, 0, 0] (θ is a pure
integrator of the plant, so this has no steady-state error).

Metrics per (controller, kc): hub overshoot [%], hub and tip (θ + α) 2% settling
times [s], maximum link deflection |α| [deg] (and the tip arc L|α| [m]), peak
voltage [V]. Writes ``step_kc{kc}.png``, ``metrics.json``, ``timeseries.npz``.
"""

from __future__ import annotations

import functools
import pathlib
import time

import jax
import jax.numpy as jnp
import numpy as np
import scipy.linalg

from flexjax._util import io
from flexjax.viz import plots
from flexjax.control.closed_loop import closed_loop
from flexjax.control.lqr import StateFeedbackParams, lqr, state_feedback
from flexjax.control.place import place
from flexjax.control.servo import ServoConfig, pid_servo, servo_params
from flexjax.cli.experiments_registry import format_table
from flexjax.plants import flexjoint as fj
from flexjax._util.xla_flags import compiler_options

STEP = float(np.deg2rad(30.0))  # hub reference step [rad]
V_STEP = 10.0  # voltage at the start of the step, shared by all designs [V]
K_THETA = V_STEP / STEP  # [V/rad]
KC_CASES = (0.0, 1.0, 5.0)
CONTROLLERS = ("PID", "pole placement", "LQR")
PID_KD = (0.0, 0.5, 1.0, 1.5, 2.0, 3.0, 4.0, 6.0)  # [V s/rad]
PID_KI = (0.0, 2.0, 5.0, 10.0)  # [V/(rad s)]
LQR_QALPHA = (0.0, 1e2, 1e3, 3e3, 1e4, 3e4, 1e5)  # [V²/rad²]
LQR_QALPHADOT = (0.0, 10.0, 100.0)  # [V² s²/rad²]
ZETA = 0.9  # damping of both placed pole pairs


def hub_overshoot(theta, r):
    """Overshoot of θ above the step r, in percent of r (>= 0)."""
    return float(max(0.0, (np.max(theta) - r) / r * 100.0))


def settling_time(t, x, r, frac=0.02):
    """First time after which |x - r| stays within frac * |r| (inf if never)."""
    out = np.nonzero(np.abs(np.asarray(x) - r) > frac * abs(r))[0]
    if len(out) == 0:
        return 0.0
    return float(t[out[-1] + 1]) if out[-1] + 1 < len(t) else float("inf")


def _discrete_closed_loop(A, B, K_aug, dt, pid=None):
    """Sampled closed loop as one linear map on [x, z] (z: PID integral), for tuning.

    State feedback: u = -K (x - x_ref). PID (pid = (kp, ki, kd)): u = kp e + z -
    kd θ̇, z+ = z + dt ki e, e = r - θ, exactly as ``pid_servo`` updates.
    Returns (M [5, 5], N [5]) with [x, z]_{k+1} = M [x, z]_k + N r.
    """
    Ad, Bd = (np.asarray(v) for v in fj.zoh(jnp.asarray(A), jnp.asarray(B), dt))
    M = np.zeros((5, 5))
    N = np.zeros(5)
    if pid is None:
        K = K_aug
        M[:4, :4] = Ad - Bd @ K
        N[:4] = (Bd @ K @ np.array([1.0, 0, 0, 0]))
        M[4, 4] = 1.0
        return M, N
    kp, ki, kd = pid
    # u = -kp θ - kd θ̇ + z + kp r
    Ku = np.array([-kp, 0.0, -kd, 0.0])
    M[:4, :4] = Ad + Bd @ Ku[None]
    M[:4, 4] = Bd[:, 0]
    N[:4] = Bd[:, 0] * kp
    M[4, 0] = -dt * ki
    M[4, 4] = 1.0
    N[4] = dt * ki
    return M, N


def _responses(MN, T):
    """Step responses [G, T, 5] of G sampled closed loops (list of (M, N))."""
    M = np.stack([m for m, _ in MN])
    N = np.stack([n for _, n in MN]) * STEP
    s = np.zeros((len(MN), 5))
    xs = np.empty((len(MN), T, 5))
    for k in range(T):
        xs[:, k] = s
        s = np.einsum("gij,gj->gi", M, s) + N
    return xs


def _tip_settle(xs, t):
    return settling_time(t, xs[:, 0] + xs[:, 1], STEP)


def design(prm, dt, t_tune):
    """Designs for one kc. Returns dict name -> (kind, params, description)."""
    A, B = (np.asarray(v) for v in fj.linear_system(prm))
    T = len(t_tune)
    # PID grid: shortest tip settling (ties: smaller overshoot); all candidates
    # are propagated together (batched matmuls) to keep the search cheap.
    grid = [(kd, ki) for kd in PID_KD for ki in PID_KI]
    MN = [_discrete_closed_loop(A, B, None, dt, (K_THETA, ki, kd)) for kd, ki in grid]
    stable = [np.max(np.abs(np.linalg.eigvals(M))) <= 1.0 + 1e-9 for M, _ in MN]  # unstable: never the best
    grid = [g for g, ok in zip(grid, stable) if ok]
    xs_all = _responses([m for m, ok in zip(MN, stable) if ok], T)
    scores = [(_tip_settle(xs, t_tune), hub_overshoot(xs[:, 0], STEP)) for xs in xs_all]
    kd, ki = grid[min(range(len(grid)), key=lambda i: scores[i])]
    # Pole placement: K_θ grows monotonically with ω_n (∝ ω_n² here).
    ev = np.linalg.eigvals(A)
    w_link = float(np.abs(ev[np.abs(ev.imag) > 0][0]))
    pair = np.array([-ZETA + 1j * np.sqrt(1 - ZETA**2), -ZETA - 1j * np.sqrt(1 - ZETA**2)])

    def poles_of(wn):
        return np.concatenate([wn * pair, w_link * pair])

    lo, hi = 0.01, 1e3
    for _ in range(100):
        wn = np.sqrt(lo * hi)
        k_theta = float(np.asarray(place(A, B, poles_of(wn)))[0, 0])
        lo, hi = (wn, hi) if k_theta < K_THETA else (lo, wn)
    poles = poles_of(wn)
    K_pp = np.asarray(place(A, B, poles))
    # LQR grid over (q_α, q_α̇).
    grid = [(qa, qad) for qa in LQR_QALPHA for qad in LQR_QALPHADOT]
    Ks = [np.asarray(lqr(A, B, np.diag([K_THETA**2, qa, 0.0, qad]), 1.0)[0]) for qa, qad in grid]
    xs_all = _responses([_discrete_closed_loop(A, B, K, dt) for K in Ks], T)
    scores = [(_tip_settle(xs, t_tune), hub_overshoot(xs[:, 0], STEP)) for xs in xs_all]
    i_best = min(range(len(grid)), key=lambda i: scores[i])
    (qa, qad), K_lqr = grid[i_best], Ks[i_best]
    return {
        "PID": dict(kp=K_THETA, ki=ki, kd=kd),
        "pole placement": dict(K=K_pp[0].tolist(), wn=float(wn), w_link=w_link, zeta=ZETA, poles=[[p.real, p.imag] for p in poles]),
        "LQR": dict(K=K_lqr[0].tolist(), q_alpha=qa, q_alpha_dot=qad, q_theta=K_THETA**2, R=1.0,
                    poles=[[p.real, p.imag] for p in np.linalg.eigvals(A - B @ K_lqr)]),
    }


def simulate(plant, prm, name, d, T):
    """Run one design on the flexjax plant; returns (ys numpy dict, u [T])."""
    if name == "PID":
        ctrl = pid_servo(ServoConfig(dt=plant.control_dt, n_joints=1, antiwindup="none",
                                     q_key="theta", qd_key="theta_dot"))
        cp = servo_params(d["kp"], d["ki"], d["kd"])
        ref = jnp.full((1,), STEP)
    else:
        ctrl = state_feedback("x")
        cp = StateFeedbackParams(K=jnp.asarray([d["K"]]))
        ref = jnp.array([STEP, 0.0, 0.0, 0.0])
    @functools.partial(jax.jit, compiler_options=compiler_options(plant))
    def go(prm, cp):
        return closed_loop(plant, prm, ctrl, cp, plant.init(prm, None), jnp.broadcast_to(ref, (T,) + ref.shape))

    ys, us = go(prm, cp)
    return jax.tree_util.tree_map(np.asarray, ys), np.asarray(us)[:, 0]


def run(out_dir, quick: bool = False) -> dict:
    """Run the comparison; see the module docstring. Returns the metrics dict."""
    t0 = time.perf_counter()
    out = pathlib.Path(out_dir)
    plant = fj.FlexJointPlant(control_dt=0.002)
    dt = plant.control_dt
    horizon = 8.0 if quick else 12.0
    T = int(round(horizon / dt))
    t = np.arange(T) * dt
    print(f"flexible-joint link: {np.rad2deg(STEP):.0f}° hub step, K_θ = {K_THETA:.2f} V/rad "
          f"({V_STEP:.0f} V at the step) for every design; horizon {horizon} s", flush=True)
    rows, results, series = [], {}, {"t": t}
    for kc in KC_CASES:
        prm = plant.default_params().replace(kc=kc)
        f_cl, f_free = (float(f) for f in fj.link_frequencies(prm))
        designs = design(prm, dt, t)
        fig, axes = plots.figure(3, 1, size=(8, 8))
        res_kc = dict(link_hz_hub_fixed=f_cl, link_hz_hub_free=f_free, designs=designs, metrics={})
        for name in CONTROLLERS:
            ys, u = simulate(plant, prm, name, designs[name], T)
            th, al = ys["theta"], ys["alpha"]
            m = dict(
                overshoot_pct=hub_overshoot(th, STEP),
                hub_settling_s=settling_time(t, th, STEP),
                tip_settling_s=settling_time(t, th + al, STEP),
                max_deflection_deg=float(np.rad2deg(np.max(np.abs(al)))),
                max_tip_deflection_m=float(float(prm.length) * np.max(np.abs(al))),
                peak_voltage=float(np.max(np.abs(u))),
                final_hub_error_deg=float(np.rad2deg(th[-1] - STEP)),
            )
            res_kc["metrics"][name] = m
            rows.append([f"{kc:g}", name, m["overshoot_pct"], m["hub_settling_s"], m["tip_settling_s"],
                         m["max_deflection_deg"], m["peak_voltage"]])
            key = f"kc{kc:g}_{name.replace(' ', '_')}"
            series[f"{key}_theta"], series[f"{key}_alpha"], series[f"{key}_u"] = th, al, u
            axes[0, 0].plot(t, np.rad2deg(th), label=name)
            axes[1, 0].plot(t, np.rad2deg(al), label=name)
            axes[2, 0].plot(t, u, label=name)
        axes[0, 0].axhline(np.rad2deg(STEP), color="k", lw=0.6, ls="--")
        for ax, lab in zip(axes[:, 0], ("hub angle θ [deg]", "link deflection α [deg]", "voltage [V]")):
            ax.set_ylabel(lab)
            ax.grid(alpha=0.3)
        axes[0, 0].legend(fontsize=8)
        axes[0, 0].set_title(f"30° hub step, kc = {kc:g}")
        axes[2, 0].set_xlabel("time [s]")
        io.save_figure(fig, out / f"step_kc{kc:g}.png")
        results[f"kc{kc:g}"] = res_kc
        print(f"  kc = {kc:g}: PID kd = {designs['PID']['kd']}, ki = {designs['PID']['ki']}; "
              f"placement ω_n = {designs['pole placement']['wn']:.3f} rad/s; LQR q_α = {designs['LQR']['q_alpha']:g}, q_α̇ = {designs['LQR']['q_alpha_dot']:g}",
              flush=True)
    io.write_npz(out / "timeseries.npz", **series)
    metrics = dict(experiment="flexjoint_compare", quick=quick, horizon_s=horizon, step_deg=float(np.rad2deg(STEP)),
                   k_theta=K_THETA, control_dt=dt, cases=results, wall_s=time.perf_counter() - t0)
    io.write_json(out / "metrics.json", metrics)
    print()
    print(format_table(["kc", "controller", "overshoot %", "hub settle 2% [s]", "tip settle 2% [s]",
                        "max |α| [deg]", "peak |V|"], rows))
    print(f"wrote {out}/: step_kc*.png, timeseries.npz, metrics.json")
    return metrics
