"""One-link modal beam (docs/physics.md) — LQR, finite-horizon LQ tracking, observer-based LQR.

Plant: :class:`flexjax.plants.modal.ModalBeamPlant` (rigid mode + 3 flexible
modes of the pinned beam with tip mass, 8 states, modal damping 0.05), stepped
exactly (zero-order hold) every 2 ms. Controllers are designed in continuous
time, as in the source, and applied sampled at 2 ms; the sampled closed loop is
checked for stability and its eigenvalues reported next to the design ones.

Parts:
  1. regulation from q1(0) = 0.15 (first mode excited; q1 in m·sqrt(kg), unit
     generalised mass): uncontrolled vs LQR with Q = C'C + a G'G, R = p for
     (a, p) = (0.01, 0.1) and (0.01, 0.001);
  2. LQ tracking of the tip path r1(t) with R = p = 0.01, output weight 1,
     x(0) = 0, horizon tf (Riccati DE and s(t) integrated backwards);
  3. LQR (a = 0.01, p = 0.1) fed by a reduced-order Luenberger observer that
     measures tip position, hub rate and the strain near the root (at the
     gauge 0.02 m from the pin, where the pinned modes have curvature; observer
     poles 5x the fastest plant mode; initial estimate 0, i.e. the observer
     does not know the initial modal excitation) vs the same LQR with the full
     state.

Writes ``regulation.png``, ``tracking.png``, ``observer.png``,
``timeseries.npz`` and ``metrics.json`` into the output folder.
"""

from __future__ import annotations

import functools
import pathlib
import time

import jax
import jax.numpy as jnp
import numpy as np

from flexjax._util import io
from flexjax.viz import plots
from flexjax.control.closed_loop import closed_loop
from flexjax.control.lqr import StateFeedbackParams, lqr, output_weights, state_feedback
from flexjax.control.observer import design_reduced_order, observer_based, reduced_order_observer, zoh
from flexjax.control.tracking import lq_tracking, reference_r1, tracking_controller
from flexjax.cli.experiments_registry import format_table
from flexjax.plants import modal
from flexjax._util.xla_flags import compiler_options

A_WEIGHT = 0.01  # a: weight on tip velocity squared [s^2]
P_CASES = (0.1, 0.001)  # p: weight on torque squared [m^2/(N m)^2]
Q1_0 = 0.15  # initial first-mode coordinate [m sqrt(kg)]
P_TRACK = 0.01
OBSERVER_FACTOR = 5.0
OBS_KEYS = ("tip", "hub_rate", "strain")


class _ZeroController:
    """u = 0 (open loop) with the Controller interface."""

    @staticmethod
    def init(cparams):
        return ()

    @staticmethod
    def apply(cparams, cstate, y, ref):
        return jnp.zeros((1,)), cstate


def simulate(plant, prm, controller, cparams, x0, T):
    """Closed loop for T control steps; returns (ys dict [T, ...], u [T, 1]) as numpy."""
    @functools.partial(jax.jit, compiler_options=compiler_options(plant))
    def go(cparams, x0):
        return closed_loop(plant, prm, controller, cparams, plant.init(prm, None, x0), None, T=T)

    ys, us = go(cparams, x0)
    return jax.tree_util.tree_map(np.asarray, ys), np.asarray(us)


def _energy(t, x):
    """∫ x² dt by the trapezoidal rule."""
    return float(np.trapezoid(np.asarray(x) ** 2, t))


def _settle(t, x, frac=0.02):
    """Time after which |x| stays below frac * max|x| (x settles to 0)."""
    x = np.abs(np.asarray(x))
    above = np.nonzero(x > frac * x.max())[0]
    if len(above) == 0:
        return 0.0
    return float(t[above[-1] + 1]) if above[-1] + 1 < len(t) else float("inf")


def _cplx(e):
    return [[float(np.real(v)), float(np.imag(v))] for v in np.sort_complex(np.asarray(e))]


def run(out_dir, quick: bool = False) -> dict:
    """Run the experiment; see the module docstring. Returns the metrics dict."""
    t_start = time.perf_counter()
    out = pathlib.Path(out_dir)
    plant = modal.ModalBeamPlant(n_modes=3, control_dt=0.002)
    prm = plant.default_params()
    dt = plant.control_dt
    A, B, C, G, Cs = (np.asarray(m) for m in modal.linear_system(prm, plant.n_modes))
    H, Hd = (np.asarray(m) for m in modal.hub_rows(prm, plant.n_modes))
    modes = modal.modal_analysis(prm, plant.n_modes)
    n = A.shape[0]
    horizon = 2.0 if quick else 5.0
    T = int(round(horizon / dt))
    t = np.arange(T) * dt
    x0 = np.zeros(n)
    x0[2] = Q1_0
    print(f"modal beam: flexible modes {', '.join(f'{w / 2 / np.pi:.2f}' for w in np.asarray(modes.omega))} Hz; "
          f"q1(0) = {Q1_0} -> tip deflection {float((C @ x0)[0]):.3f} m; horizon {horizon} s", flush=True)

    # --- 1. regulation ----------------------------------------------------------
    Ad, Bd = (np.asarray(m) for m in zoh(A, B, dt))
    Q = np.asarray(output_weights(C, G, A_WEIGHT))
    cases = {"uncontrolled": None}
    designs = {}
    for p in P_CASES:
        K, S, E = (np.asarray(v) for v in lqr(A, B, Q, p))
        name = f"lqr_p{p:g}"
        designs[name] = dict(p=p, K=K, S=S, E=E)
        cases[name] = K
    sims = {}
    for name, K in cases.items():
        if K is None:
            ys, us = simulate(plant, prm, _ZeroController, (), x0, T)
        else:
            ys, us = simulate(plant, prm, state_feedback("x"), StateFeedbackParams(K=K), x0, T)
        sims[name] = (ys, us)

    reg_rows, reg_metrics = [], {}
    for name, (ys, us) in sims.items():
        tip, tipv, u = ys["tip"], ys["tip_vel"], us[:, 0]
        p = designs[name]["p"] if name in designs else None
        m = dict(
            tip_energy=_energy(t, tip),  # ∫ y_t² dt [m² s]
            tip_vel_energy=_energy(t, tipv),
            tip_rms=float(np.sqrt(np.mean(tip**2))),
            tip_settling_2pct_s=_settle(t, tip),
            peak_torque=float(np.max(np.abs(u))),
            final_abs_tip=float(np.max(np.abs(tip[-int(0.1 * T):]))),
        )
        if p is not None:
            d = designs[name]
            # Simulated cost vs the continuous optimum x0' S x0 (sampling adds a little).
            m["cost_sim"] = _energy(t, tip) + A_WEIGHT * _energy(t, tipv) + p * _energy(t, u)
            m["cost_x0Sx0"] = float(x0 @ d["S"] @ x0)
            m["a"], m["p"] = A_WEIGHT, p
            m["K"] = d["K"][0].tolist()
            m["closed_loop_eigs"] = _cplx(d["E"])
            zcl = np.linalg.eigvals(Ad - Bd @ d["K"])
            m["sampled_spectral_radius"] = float(np.max(np.abs(zcl)))
            m["sampled_closed_loop_eigs"] = _cplx(np.log(zcl.astype(complex)) / dt)
        reg_metrics[name] = m
        reg_rows.append([name, m["tip_energy"], m["tip_vel_energy"], m["tip_settling_2pct_s"], m["peak_torque"],
                         m.get("cost_sim", float("nan")), m.get("cost_x0Sx0", float("nan"))])

    fig_series = {name: ys["tip"] for name, (ys, _) in sims.items()}
    _regulation_plot(out / "regulation.png", t, sims)

    # --- 2. LQ tracking of r1(t) --------------------------------------------------
    tf = 2.0 if quick else 3.0
    ts = np.arange(int(round(tf / dt)) + 1) * dt
    sol = lq_tracking(A, B, C, P_TRACK, 1.0, ts, lambda s: reference_r1(s), substeps=2)
    Tt = len(ts) - 1
    ys_tr, us_tr = simulate(plant, prm, tracking_controller("x"), sol, np.zeros(n), Tt)
    r = np.asarray(reference_r1(ts[:-1]))
    err = ys_tr["tip"] - r
    track = dict(
        p=P_TRACK, q=1.0, tf=tf,
        max_abs_error=float(np.max(np.abs(err))),
        rms_error=float(np.sqrt(np.mean(err**2))),
        final_error=float(err[-1]),
        peak_torque=float(np.max(np.abs(us_tr))),
        K0_gain=np.asarray(sol.gain[0, 0]).tolist(),
    )
    _tracking_plot(out / "tracking.png", ts[:-1], ys_tr["tip"], r, us_tr[:, 0])

    # --- 3. observer-based LQR vs full state ------------------------------------------
    Cm = np.vstack([C, Hd, Cs])
    op = design_reduced_order(A, B, Cm, dt, factor=OBSERVER_FACTOR)
    K_obs = designs[f"lqr_p{P_CASES[0]:g}"]["K"]
    ctrl = observer_based(state_feedback("x"), reduced_order_observer(OBS_KEYS), x_key="x")
    ys_ob, us_ob = simulate(plant, prm, ctrl, (StateFeedbackParams(K=K_obs), op), x0, T)
    ys_fs, us_fs = sims[f"lqr_p{P_CASES[0]:g}"]
    # Estimation error, recomputed outside the controller: same observer, same data.
    xhat = _replay_estimates(op, ys_ob, us_ob)
    est_err = np.linalg.norm(xhat - ys_ob["x"], axis=1)
    z_obs = np.linalg.eigvals(np.asarray(op.F))
    s_obs = np.log(z_obs.astype(complex)) / dt
    d_tip = ys_ob["tip"] - ys_fs["tip"]
    p0 = P_CASES[0]
    obs = dict(
        measured=list(OBS_KEYS),
        observer_poles=_cplx(s_obs),
        min_observer_pole_abs=float(np.min(np.abs(s_obs))),
        fastest_mode_rad_s=float(np.max(np.abs(np.linalg.eigvals(A)))),
        max_abs_tip_difference=float(np.max(np.abs(d_tip))),
        rms_tip_difference=float(np.sqrt(np.mean(d_tip**2))),
        max_abs_torque_difference=float(np.max(np.abs(us_ob - us_fs))),
        estimation_error_1pct_s=_settle(t, est_err, 0.01),
        cost_observer=_energy(t, ys_ob["tip"]) + A_WEIGHT * _energy(t, ys_ob["tip_vel"]) + p0 * _energy(t, us_ob[:, 0]),
        cost_full_state=reg_metrics[f"lqr_p{p0:g}"]["cost_sim"],
    )
    _observer_plot(out / "observer.png", t, ys_fs, us_fs, ys_ob, us_ob, est_err)

    io.write_npz(out / "timeseries.npz", t=t, **{f"{k}_tip": v for k, v in fig_series.items()},
                 **{f"{k}_tip_vel": ys["tip_vel"] for k, (ys, _) in sims.items()},
                 **{f"{k}_torque": us[:, 0] for k, (_, us) in sims.items()},
                 track_t=ts[:-1], track_tip=ys_tr["tip"], track_ref=r, track_torque=us_tr[:, 0],
                 observer_tip=ys_ob["tip"], observer_torque=us_ob[:, 0], estimation_error=est_err)
    metrics = dict(
        experiment="modal_lqr", quick=quick, horizon_s=horizon, control_dt=dt, x0=x0.tolist(),
        modal_frequencies_hz=(np.asarray(modes.omega) / 2 / np.pi).tolist(),
        regulation=reg_metrics, tracking=track, observer=obs, wall_s=time.perf_counter() - t_start,
    )
    io.write_json(out / "metrics.json", metrics)

    print("\nregulation from q1(0) = 0.15 (a = 0.01):")
    print(format_table(["case", "∫tip² [m²s]", "∫tipv² [m²/s]", "settle 2% [s]", "peak |u| [Nm]",
                        "J sim", "x0'Sx0"], reg_rows))
    print("\nLQR gains K (u = -K x, x = [θ, θ̇, q1, q̇1, q2, q̇2, q3, q̇3]) and closed-loop eigenvalues [1/s]:")
    for name, d in designs.items():
        print(f"  {name}: K = [{', '.join(f'{k:.4g}' for k in d['K'][0])}]")
        print(f"  {' ' * len(name)}  eig = {', '.join(f'{v.real:.3f}{v.imag:+.3f}j' for v in np.sort_complex(d['E']))}")
        print(f"  {' ' * len(name)}  sampled (2 ms) spectral radius {reg_metrics[name]['sampled_spectral_radius']:.5f}")
    print(f"\nLQ tracking of r1 (p = {P_TRACK}, tf = {tf} s): max |e| = {track['max_abs_error']:.4g} m, "
          f"RMS e = {track['rms_error']:.4g} m, peak |u| = {track['peak_torque']:.3g} N m")
    print(f"observer-based LQR (p = {p0}) vs full state: max |Δtip| = {obs['max_abs_tip_difference']:.4g} m, "
          f"RMS Δtip = {obs['rms_tip_difference']:.4g} m, estimate within 1% after "
          f"{obs['estimation_error_1pct_s']:.3f} s; slowest observer pole |s| = {obs['min_observer_pole_abs']:.0f} "
          f"rad/s vs fastest mode {obs['fastest_mode_rad_s']:.0f} rad/s")
    print(f"wrote {out}/: regulation.png, tracking.png, observer.png, timeseries.npz, metrics.json")
    return metrics


def _replay_estimates(op, ys, us):
    """Observer estimates x̂_k from recorded measurements and inputs (numpy)."""
    F, Gy, Gu, L, T_, Tinv, x0 = (np.asarray(v) for v in (op.F, op.Gy, op.Gu, op.L, op.T, op.Tinv, op.x0))
    ym = np.stack([np.ravel(ys[k]) for k in OBS_KEYS], axis=1)
    p = ym.shape[1]
    xi = (T_ @ x0)[p:] - L @ ym[0]
    out = []
    for k in range(len(ym)):
        out.append(Tinv @ np.concatenate([ym[k], xi + L @ ym[k]]))
        xi = F @ xi + Gy @ ym[k] + Gu @ us[k]
    return np.asarray(out)


def _regulation_plot(path, t, sims):
    fig, axes = plots.figure(3, 1, size=(8, 8))
    for name, (ys, us) in sims.items():
        axes[0, 0].plot(t, ys["tip"], label=name)
        axes[1, 0].plot(t, ys["tip_vel"], label=name)
        axes[2, 0].plot(t, us[:, 0], label=name)
    for ax, lab in zip(axes[:, 0], ("tip position [m]", "tip velocity [m/s]", "hub torque [N m]")):
        ax.set_ylabel(lab)
        ax.grid(alpha=0.3)
    axes[0, 0].legend(fontsize=8)
    axes[0, 0].set_title("modal beam from q1(0) = 0.15: uncontrolled vs LQR (a = 0.01)")
    axes[2, 0].set_xlabel("time [s]")
    io.save_figure(fig, path)


def _tracking_plot(path, t, tip, r, u):
    fig, axes = plots.figure(3, 1, size=(8, 7))
    axes[0, 0].plot(t, r, "--", label="r1(t)")
    axes[0, 0].plot(t, tip, label="tip")
    axes[0, 0].legend(fontsize=8)
    axes[0, 0].set_ylabel("tip [m]")
    axes[0, 0].set_title("finite-horizon LQ tracking, R = p = 0.01")
    axes[1, 0].plot(t, tip - r)
    axes[1, 0].set_ylabel("error [m]")
    axes[2, 0].plot(t, u)
    axes[2, 0].set_ylabel("torque [N m]")
    axes[2, 0].set_xlabel("time [s]")
    for ax in axes[:, 0]:
        ax.grid(alpha=0.3)
    io.save_figure(fig, path)


def _observer_plot(path, t, ys_fs, us_fs, ys_ob, us_ob, est_err):
    fig, axes = plots.figure(3, 1, size=(8, 7))
    axes[0, 0].plot(t, ys_fs["tip"], label="full-state LQR")
    axes[0, 0].plot(t, ys_ob["tip"], "--", label="observer-based LQR")
    axes[0, 0].set_ylabel("tip [m]")
    axes[0, 0].legend(fontsize=8)
    axes[0, 0].set_title("reduced-order observer (tip, hub rate, strain at the gauge) vs full state")
    axes[1, 0].plot(t, us_fs[:, 0], label="full state")
    axes[1, 0].plot(t, us_ob[:, 0], "--", label="observer")
    axes[1, 0].set_ylabel("torque [N m]")
    axes[2, 0].semilogy(t, np.maximum(est_err, 1e-16))
    axes[2, 0].set_ylabel("|x̂ - x|")
    axes[2, 0].set_xlabel("time [s]")
    for ax in axes[:, 0]:
        ax.grid(alpha=0.3)
    io.save_figure(fig, path)
