"""DSFB on the MJX arm: PI(D) joint servo plus direct strain feedback (DSFB).

Plant: :class:`flexjax.plants.mjx_arm.ArmPlant` of the ``sasaki_two_link``
preset in ``action_mode="torque"`` (quick: 1 segment per link; full: 3).
Controller: ``compose(pid_servo, dsfb)`` at the 2 ms control period:

* servo (``control.servo.pid_servo``) on the *motor* (encoder) angles and rates
  — collocated with the torque, so the sampled loop stays stable behind the
  compliant harmonic drives; gains from a 40 rad/s design on each joint's
  reflected motor inertia (kp = J w², kd = 1.4 J w, ki = kp w / 10);
* DSFB (``control.dsfb.dsfb``, leaky law) on joints 2 and 3 from the pitch-plane
  root strain of link 1 and link 2, u_j = -k_j ε_j.

Preset: ``sasaki_two_link(calibrated=True)`` (drive springs identified to the
3/10/20 Hz modes and a 10 s decay).

Units (documented choice): the DSFB reads each link's strain as the root
bending moment it implies, ε·Z·E [N m] (Z E = 18.9e3 N m for link 1,
3.65e3 N m for link 2), so k is **dimensionless** (N m of motor torque per N m
of measured root moment) and the paper's 0.45 means "feed back 45 % of the
root moment" on both joints. (In the previous 1/10 µε unit, 0.45 was a moment
gain of 2.4 on joint 2 and 12 on joint 3: joint 3 went unstable.)

Sign (``STRAIN_SIGN = (+1, +1)``). Physics: with the encoder servo stiff, the
3 Hz mode is the link swinging on the drive spring; the root moment M = Z E ε
is the torque the drive transmits. u = -k M makes the motor yield to the
transmitted torque (J_m θ̈_m = u_servo - (1 + k) M: the motor looks lighter to
the spring), so it moves with the link and the servo's rate feedback kd
dissipates the mode energy; the opposite sign stiffens the motor against the
link and pumps energy in. Empirical check (quick model, 1°/3° step so nothing
saturates, one joint at a time, k = 0.1 and 0.45): +1 lowers the strain RMS
after the move and -1 raises it, on both joints (e.g. joint 2 k=0.45: 32.5 vs
38.4 µε, none 34.7). The run repeats this as ``fixed_wrong_sign``.

Static strain: fed back raw (the published law -k ε). The servo's integral acts on
the motor angle, so the constant torque -k ε_static is integrated out and does
not bias the joints (final errors < 1.1°); the gravity strain adds only
α ε_static²/β ≈ 0.03 to k. ``HIGHPASS_HZ`` (``DSFBConfig.highpass_hz``) can
feed back the high-passed strain instead; tried at 0.5 Hz it did *worse*
(phase lead at the low mode: fixed +100 g 513 vs 440 µε without feedback).

Cases (one compiled rollout; α = β = 0 holds k at k0, β = 0 is the integral law):

* ``none``: k = 0 (plain servo);
* ``fixed``: k = 0.45;
* ``adaptive``: leaky law dk/dt = α ε² - β k, k0 = 0.45, α = ALPHA per joint
  [1/((N m)² s)], β = BETA [1/s] (hand-tuned on the quick model);
* ``fixed_wrong_sign``: k = 0.45 with the sign flipped (nominal load);

each with the nominal 0.1 kg tip load and with +100 g. Motion: joint 2 (link 1)
to 10°, joint 3 (link 2) to 30° by a step at 0.1 s, hold, back to vertical.
Honest caveat: at +100 g the fixed 0.45 does about nothing (the heavier, slower
mode needs more gain); the adaptive law raises k to ~1.9 and wins.

Drift demo: a constant strain-sensor offset (OFFSET_UE µε) added to the measured
strain; the pure integral law (β = 0) keeps integrating α·offset² and k grows
without bound, the leaky law settles at k ≈ α ε̄²/β.

Metrics: strain RMS after the move (from 0.5 s after each step to the next,
about the mean of that window), settling time of the strain to 5% of its peak
deviation, peak |strain| [µε], joint tracking RMS error [deg] during the hold
(from 0.5 s after the step; dominated by the residual vibration), mean joint
error over the last 0.5 s of the hold [deg], final gain. Writes ``angles.png``, ``strains.png``, ``gain.png``, ``drift.png``,
``metrics.json`` and ``timeseries.npz``.
"""

from __future__ import annotations

import pathlib
import time

import jax
import jax.numpy as jnp
import numpy as np

from flexjax.model import analysis, params as P
from flexjax.viz import plots
from flexjax._util import io
from flexjax.control.base import compose
from flexjax.control.closed_loop import closed_loop
from flexjax.control.dsfb import DSFBConfig, DSFBParams, dsfb
from flexjax.control.servo import ServoConfig, pid_servo, servo_params
from flexjax.cli.experiments_registry import format_table
from flexjax.model.params import section_moduli
from flexjax.plants.base import ObservationWrapper
from flexjax.plants.mjx_arm import ArmPlant

# the spring layout these results were measured with (the presets default to 4 fitted segments)
LAYOUT = "uniform"

MOVES = (0.0, float(np.deg2rad(10.0)), float(np.deg2rad(30.0)))
T_MOVE = 0.1
K_FIXED = 0.45  # N m of torque per N m of measured root moment (dimensionless)
K0 = 0.45  # k(0) of the adaptive law, same units
ALPHA = (0.03, 0.05)  # joints 2, 3 [1/((N m)² s)]
BETA = 0.5  # 1/s
STRAIN_SIGN = (1.0, 1.0)  # sign applied to (link 1, link 2) pitch strain: +1 damps (small-gain test)
HIGHPASS_HZ = None  # raw strain (published law); e.g. 0.5 feeds back the high-passed (dynamic) strain [Hz]
OFFSET_UE = 50.0  # strain-sensor offset for the drift demo [µε]
SERVO_W = 40.0  # servo design bandwidth [rad/s]
EXTRA_TIP = 0.1  # kg
HOLD_BACK_S = {True: (3.0, 2.0), False: (4.0, 4.0)}  # quick / full: hold the move, then back to vertical [s]


class _Sensors(ObservationWrapper):
    """The MJX arm with the channels its servo and strain feedback read added to ``observe``: encoder
    rates ``qd_motor`` and the strain fed back, ``strain_fb`` [2] = sign * pitch-plane root strain
    of links 1 and 2 as root moment ε·Z·E [N m], with a sensor offset in µε (``offset``, traced)
    and the feedback sign ``sign`` [2] (traced, so the sign test shares the compile); ``prm``
    gives Z·E."""

    def __init__(self, plant, prm, offset, sign):
        super().__init__(plant)
        self.offset, self.sign = offset, sign
        self.ze = prm.youngs_modulus * section_moduli(plant.spec, prm)[:, 0]  # [2] N m per unit strain

    def extra(self, y, state):
        y["qd_motor"] = state.data.qvel[jnp.array(self.plant.layout.motor_dofs())]
        y["strain_fb"] = self.sign * (y["strain"][:, 0] + self.offset * 1e-6) * self.ze
        return y


def _servo_params(plant, prm):
    J = np.asarray(prm.armature)
    w = SERVO_W
    kp = J * w**2
    return servo_params(kp, kp * w / 10.0, 1.4 * J * w, u_max=np.asarray(prm.torque_limit))


def _closed_loop(plant, highpass_hz):
    """The pure closed loop (prm, dsfb_params, offset [µε], sign [2], targets [T, 3]) -> time series."""
    servo = pid_servo(ServoConfig(dt=plant.control_dt, n_joints=3, antiwindup="backcalc",
                                  q_key="q_motor", qd_key="qd_motor"))
    strain_fb = dsfb(DSFBConfig(dt=plant.control_dt, law="leaky", strain_index=(-1, 0, 1),
                                strain_sign=(0.0, 1.0, 1.0), strain_key="strain_fb", highpass_hz=highpass_hz))
    ctrl = compose(servo, strain_fb)

    def go(prm, dp, offset, sign, targets):
        cp = (_servo_params(plant, plant.params), dp)
        ys, us, cs = closed_loop(_Sensors(plant, prm, offset, sign), prm, ctrl, cp, plant.init(prm), targets,
                                 controller_states=True)
        k = cs[1].k if highpass_hz is not None else cs[1]
        return dict(q=ys["q"], strain=ys["strain"][:, :, 0], k=k[:, 1:], u=us, time=ys["time"])

    return go


def make_rollout(plant, highpass_hz=HIGHPASS_HZ):
    """jit-compiled closed loop: (prm, dsfb_params, offset [µε], sign [2], targets [T, 3]) -> time series.

    ``highpass_hz`` None feeds back the raw strain (the published law -k ε)."""
    return jax.jit(_closed_loop(plant, highpass_hz))


def make_batched_rollout(plant, highpass_hz=HIGHPASS_HZ):
    """:func:`make_rollout` vmapped over (prm, dsfb_params, offset, sign), one shared target series.

    On a CPU a batch of 7 rollouts costs far less than 7 single ones (docs/design.md, "Small
    batches on a CPU"), so the experiment's cases run as one batch."""
    return jax.jit(jax.vmap(_closed_loop(plant, highpass_hz), in_axes=(0, 0, 0, 0, None)))


def run_cases(go_batch, runs, targets):
    """Run ``runs`` [(prm, dsfb_params, offset, sign)] in one call of ``go_batch``; a list of numpy dicts."""
    stack = lambda *xs: jnp.stack([jnp.asarray(x) for x in xs])  # noqa: E731
    batched = jax.tree_util.tree_map(stack, *runs)
    ys = jax.tree_util.tree_map(np.asarray, go_batch(*batched, targets))
    return [jax.tree_util.tree_map(lambda a, i=i: a[i], ys) for i in range(len(runs))]


def move_targets(T: int, dt: float, t_back: float | None):
    """Time grid t [T] and joint targets [T, 3]: ``MOVES`` from ``T_MOVE`` until ``t_back`` (None: the end)."""
    t = np.arange(T) * dt
    on = (t >= T_MOVE) & ((t < t_back) if t_back is not None else True)
    return t, on[:, None] * np.asarray(MOVES)[None, :]


def _dp(k0, alpha, beta):
    # Built directly (not dsfb_params) so that k0 = 0 (no feedback) is allowed.
    f = lambda v: jnp.asarray(v, jnp.result_type(float))  # noqa: E731
    alpha = jnp.concatenate([jnp.zeros(1), jnp.broadcast_to(f(alpha), (2,))])
    return DSFBParams(k_fixed=f(0.0), alpha=alpha, beta=f(beta), k0=f(k0))


CASES = {"none": (0.0, 0.0, 0.0), "fixed": (K_FIXED, 0.0, 0.0), "adaptive": (K0, ALPHA, BETA)}


def _metrics(t, ys, targets, t_back, segments):
    eps = ys["strain"] * 1e6  # [T, 2] µε
    windows = [(T_MOVE, t_back), (t_back, t[-1] + 1e-9)]
    out = {}
    for li in range(2):
        rms, settle = [], []
        for a, b in windows:
            sel = (t >= a) & (t < b)
            after = (t >= a + 0.5) & (t < b)
            rms.append(analysis.rms(eps[after, li]))
            settle.append(analysis.settling_time(t[sel], eps[sel, li], a))
        out[f"link{li + 1}"] = dict(
            strain_rms_after_move_ue=float(np.mean(rms)),
            strain_settling_5pct_s=float(np.max(settle)),
            peak_strain_ue=float(np.max(np.abs(eps[:, li]))),
        )
    hold = (t >= T_MOVE + 0.5) & (t < t_back)
    err = np.rad2deg(ys["q"][hold][:, 1:] - targets[hold][:, 1:])
    out["joint_rms_error_deg"] = np.sqrt(np.mean(err**2, axis=0)).tolist()
    last = (t >= t_back - 0.5) & (t < t_back)
    out["joint_final_error_deg"] = np.rad2deg(np.mean(ys["q"][last][:, 1:] - targets[last][:, 1:], axis=0)).tolist()
    out["final_gain"] = np.asarray(ys["k"][-1]).tolist()
    out["max_torque"] = np.max(np.abs(ys["u"]), axis=0).tolist()
    return out


def run(out_dir, quick: bool = False) -> dict:
    """Run the DSFB comparison; see the module docstring. Returns the metrics dict."""
    t0 = time.perf_counter()
    out = pathlib.Path(out_dir)
    segments = 1 if quick else 3
    hold, back = HOLD_BACK_S[quick]
    spec, prm = P.sasaki_two_link(segments=segments, calibrated=True, spring_layout=LAYOUT)
    plant = ArmPlant(spec, prm, action_mode="torque")
    dt = plant.control_dt
    T = int(round((T_MOVE + hold + back) / dt))
    t_back = T_MOVE + hold
    t, targets = move_targets(T, dt, t_back)
    tj = jnp.asarray(targets)
    sign = jnp.asarray(STRAIN_SIGN)
    print(f"MJX arm (calibrated drives): {segments} segment(s)/link, {plant.substeps} physics substeps per 2 ms, "
          f"{T} control steps; compiling ...", flush=True)
    loads = {"nominal": prm, "+100g": prm.replace(tip_mass=np.asarray(float(prm.tip_mass) + EXTRA_TIP))}
    results, series, rows = {}, {"t": t, "target": targets}, []

    def record(name, load, ys):
        if not np.all(np.isfinite(ys["q"])):
            raise FloatingPointError(f"{name}/{load}: simulation diverged")
        m = _metrics(t, ys, targets, t_back, segments)
        results[f"{name}/{load}"] = m
        for key in ("q", "strain", "k", "u"):
            series[f"{name}_{load}_{key}"] = ys[key]
        rows.append([name, load, m["link1"]["strain_rms_after_move_ue"], m["link2"]["strain_rms_after_move_ue"],
                     m["link1"]["strain_settling_5pct_s"], m["link2"]["strain_settling_5pct_s"],
                     max(m["joint_rms_error_deg"]), max(np.abs(m["joint_final_error_deg"])), max(m["final_gain"])])

    # Every case as one batch per rollout kind: (name, load, prm, dsfb params, offset [µε], sign).
    cases = [(case, load, p_load, _dp(*CASES[case]), 0.0, sign) for load, p_load in loads.items() for case in CASES]
    # Sign check (small-gain test, nominal load): the wrong sign must do worse than none.
    cases.append(("fixed_wrong_sign", "nominal", prm, _dp(K_FIXED, 0.0, 0.0), 0.0, -sign))
    # The published law on the raw strain (no high-pass): fixed gain, and the drift demo under a sensor offset.
    raw = [("integral", "drift", prm, _dp(K0, ALPHA, 0.0), OFFSET_UE, sign),
           ("leaky", "drift", prm, _dp(K0, ALPHA, BETA), OFFSET_UE, sign)]
    if HIGHPASS_HZ is None:
        batches = [(make_batched_rollout(plant), cases + raw)]
    else:
        raw.insert(0, ("fixed_raw", "nominal", prm, _dp(K_FIXED, 0.0, 0.0), 0.0, sign))
        batches = [(make_batched_rollout(plant), cases), (make_batched_rollout(plant, highpass_hz=None), raw)]
    outputs, batch_wall = {}, []
    for go_batch, runs in batches:
        ts = time.perf_counter()
        ys_list = run_cases(go_batch, [r[2:] for r in runs], tj)
        batch_wall.append(time.perf_counter() - ts)
        print(f"  {len(runs)} rollouts in one batch (with compile): {batch_wall[-1]:.1f} s", flush=True)
        outputs.update({(r[0], r[1]): ys for r, ys in zip(runs, ys_list)})
    for (name, load), ys in outputs.items():
        if load != "drift":
            record(name, load, ys)
    drift = {}
    for name in ("integral", "leaky"):
        ys = outputs[(name, "drift")]
        drift[name] = dict(final_gain=ys["k"][-1].tolist(), k=ys["k"])
        series[f"drift_{name}_k"] = ys["k"]
    ze = np.asarray(prm.youngs_modulus) * np.asarray(section_moduli(spec, prm))[:, 0]
    off_moment = OFFSET_UE * 1e-6 * ze
    drift_metrics = dict(
        offset_ue=OFFSET_UE,
        integral_final_gain=drift["integral"]["final_gain"],
        leaky_final_gain=drift["leaky"]["final_gain"],
        integral_gain_growth_per_s_from_offset=(np.asarray(ALPHA) * off_moment**2).tolist(),
        leaky_bound_from_offset=(np.asarray(ALPHA) * off_moment**2 / BETA).tolist(),
    )
    _plots(out, t, targets, series, drift)
    io.write_npz(out / "timeseries.npz", **series)
    metrics = dict(
        experiment="dsfb_two_link", quick=quick, segments=segments, hold_s=hold, back_s=back, substeps=plant.substeps,
        gains=dict(k_fixed=K_FIXED, k0=K0, alpha=list(ALPHA), beta=BETA, highpass_hz=HIGHPASS_HZ,
                   units="strain fed back as root moment eps*Z*E [N m]; k: N m per N m (dimensionless), "
                         "alpha: 1/((N m)^2 s) per joint (2, 3), beta: 1/s",
                   strain_sign=STRAIN_SIGN, servo_bandwidth_rad_s=SERVO_W),
        cases=results, drift=drift_metrics, batch_wall_s=batch_wall, wall_s=time.perf_counter() - t0,
    )
    io.write_json(out / "metrics.json", metrics)
    print()
    print(format_table(["case", "load", "RMS ε1 [µε]", "RMS ε2 [µε]", "settle ε1 [s]", "settle ε2 [s]",
                        "joint RMS err [deg]", "|final err| [deg]", "final k"], rows))
    print(f"\nstrain offset {OFFSET_UE} µε (raw strain): final k integral law "
          f"{np.round(drift_metrics['integral_final_gain'], 3)}, leaky law "
          f"{np.round(drift_metrics['leaky_final_gain'], 3)}")
    print(f"wrote {out}/: angles.png, strains.png, gain.png, drift.png, timeseries.npz, metrics.json")
    return metrics


def _plots(out, t, targets, series, drift):
    plots.lines(out / "angles.png", t, {
        **{f"{c} joint {j + 1}": np.rad2deg(series[f"{c}_+100g_q"][:, j]) for c in CASES for j in (1, 2)},
        "target 2": np.rad2deg(targets[:, 1]), "target 3": np.rad2deg(targets[:, 2]),
    }, "time [s]", "angle [deg]", "joint angles, +100 g tip load")
    fig, axes = plots.figure(2, 1, size=(8, 6))
    for c in CASES:
        for li in range(2):
            axes[li, 0].plot(t, series[f"{c}_+100g_strain"][:, li] * 1e6, label=c, lw=0.9)
    for li in range(2):
        axes[li, 0].set_ylabel(f"link {li + 1} root strain [µε]")
        axes[li, 0].grid(alpha=0.3)
        axes[li, 0].legend(fontsize=8)
    axes[0, 0].set_title("root strain, +100 g tip load")
    axes[1, 0].set_xlabel("time [s]")
    io.save_figure(fig, out / "strains.png")
    plots.lines(out / "gain.png", t, {f"{c} {load} k{j + 2}": series[f"{c}_{load}_k"][:, j]
                                       for c in ("fixed", "adaptive") for load in ("nominal", "+100g") for j in (0, 1)},
                "time [s]", "DSFB gain k [N m / N m]", "strain-feedback gain")
    plots.lines(out / "drift.png", t, {f"{n} k{j + 2}": drift[n]["k"][:, j] for n in drift for j in (0, 1)},
                "time [s]", "k [N m / N m]", f"gain under a {OFFSET_UE} µε strain-sensor offset")
