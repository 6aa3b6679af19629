"""Tune the published adaptive DSFB by gradient descent on the MJX arm; judge it on held-out tip masses.

The plant, servo, strain units, sign and move are those of :mod:`flexjax.experiments.dsfb_two_link`
(``sasaki_two_link(calibrated=True)``, torque mode, joints 2/3 to 10°/30° at 0.1 s).

Tuning. ``flexjax.fit.optimize.tune`` (Adam in log space, so every gain stays > 0) over
``alpha`` [2] (joints 2, 3), ``beta`` and ``k0`` of the leaky law, from the hand
published choice (alpha = (0.03, 0.05), beta = 0.5, k0 = 0.45). The gradient flows
through the jit-compiled closed-loop MJX rollout (``jax.value_and_grad``), batched
over the training tip masses by ``vmap``. Cost per scenario (mean over scenarios):

    J = sum_links mean_{t >= T_MOVE + 0.2 s} (eps - mean eps)^2 / (100 µε)^2
        + W_TRACK * mean_{t >= T_MOVE + 0.5 s} |q - q_target|^2 / (1 deg)^2

i.e. the residual vibration after the first move (the §2 metric), with a small
tracking term so the tuner cannot buy quiet strain with a lazy joint.

Held-out evaluation. Training tip masses ``TRAIN_TIP`` never include the ones scored:
``HELD_OUT_TIP`` holds the nominal 0.1 kg and +100 g (0.2 kg) of the published experiment and two
masses in between. Each held-out mass runs the whole §2 sequence (move, hold, back)
with no feedback, the fixed 0.45, the untuned adaptive law and the tuned one, scored
by :func:`flexjax.experiments.dsfb_two_link._metrics` (strain RMS after each move, settling,
joint errors). Quick: tune and score on 1 segment per link; full: tune on 1 segment,
score on 3 (so the tuned gains are also checked on a finer model than they were tuned on).

Writes ``tune.json`` + ``tune_cost.png`` (history), ``strains.png`` (+100 g, untuned vs
tuned), ``metrics.json``; prints the held-out table.
"""

from __future__ import annotations

import pathlib
import time

import jax
import jax.numpy as jnp
import numpy as np
import optax

from flexjax.experiments import dsfb_two_link as base
from flexjax._util import io
from flexjax.model import params as P
from flexjax.viz import plots
from flexjax.fit import optimize as T
from flexjax.cli.experiments_registry import format_table
from flexjax.plants.mjx_arm import ArmPlant

# the spring layout these results were measured with (the presets default to 4 fitted segments)
LAYOUT = "uniform"

TRAIN_TIP = (0.05, 0.15, 0.25)  # kg
HELD_OUT_TIP = (0.1, 0.2, 0.075, 0.175)  # kg: nominal, +100 g, two more; none in TRAIN_TIP
TUNE_HOLD_S = 2.0  # tuning horizon after the first move
W_TRACK = 1.0
STRAIN_SCALE = 100e-6
SETTLE_S = 0.2


def _untuned() -> dict:
    return dict(alpha=jnp.asarray(base.ALPHA, float), beta=jnp.asarray(base.BETA, float), k0=jnp.asarray(base.K0, float))


def make_loss(plant, prm, tip_masses):
    """loss(gains) -> mean scenario cost over ``tip_masses`` (one vmapped closed-loop rollout)."""
    go = base.make_rollout(plant)
    dt = plant.control_dt
    t, targets = base.move_targets(int(round((base.T_MOVE + TUNE_HOLD_S) / dt)), dt, None)
    after = jnp.asarray(t >= base.T_MOVE + SETTLE_S)
    hold = jnp.asarray(t >= base.T_MOVE + 0.5)
    if not bool(hold.any()):
        raise ValueError(f"TUNE_HOLD_S: must exceed 0.5 s (the tracking window starts then), got {TUNE_HOLD_S}")
    tj, sign = jnp.asarray(targets), jnp.asarray(base.STRAIN_SIGN)
    masses = jnp.asarray(tip_masses, float)

    def one(gains, m):
        ys = go(prm.replace(tip_mass=m), base._dp(gains["k0"], gains["alpha"], gains["beta"]), 0.0, sign, tj)
        eps = ys["strain"]  # [T, 2]
        w = after[:, None]
        mean = jnp.sum(eps * w, 0) / jnp.sum(w)
        vib = jnp.sum(jnp.sum(((eps - mean) * w) ** 2, 0) / jnp.sum(w)) / STRAIN_SCALE**2
        err = jnp.rad2deg(ys["q"][:, 1:] - tj[:, 1:])
        track = jnp.sum(jnp.mean(err[hold] ** 2, 0))
        return vib + W_TRACK * track

    def loss(gains):
        return jnp.mean(jax.vmap(lambda m: one(gains, m))(masses))

    return loss


def evaluate(plant, prm, gains_by_case: dict, tip_masses, hold: float, back: float):
    """§2 metrics per (case, held-out tip mass) on ``plant``; also the strain series."""
    go = base.make_rollout(plant)
    dt = plant.control_dt
    t_back = base.T_MOVE + hold
    t, targets = base.move_targets(int(round((base.T_MOVE + hold + back) / dt)), dt, t_back)
    tj, sign = jnp.asarray(targets), jnp.asarray(base.STRAIN_SIGN)
    results, strain = {}, {}
    for case, (k0, alpha, beta) in gains_by_case.items():
        for m in tip_masses:
            ys = jax.tree_util.tree_map(np.asarray, go(prm.replace(tip_mass=jnp.asarray(m, float)),
                                                       base._dp(k0, alpha, beta), 0.0, sign, tj))
            if not np.all(np.isfinite(ys["q"])):
                raise FloatingPointError(f"{case}/tip {m} kg: simulation diverged")
            results[(case, m)] = base._metrics(t, ys, targets, t_back, plant.spec.segments)
            strain[(case, m)] = ys["strain"]
    return t, results, strain


def run(out_dir, quick: bool = False, steps: int | None = None) -> dict:
    """Tune on ``TRAIN_TIP``, score on ``HELD_OUT_TIP``; see the module docstring."""
    t0 = time.perf_counter()
    out = pathlib.Path(out_dir)
    steps = steps or (12 if quick else 25)
    spec, prm = P.sasaki_two_link(segments=1, calibrated=True, spring_layout=LAYOUT)
    tune_plant = ArmPlant(spec, prm, action_mode="torque")
    print(f"tuning on 1 segment/link ({tune_plant.substeps} substeps), tip masses {TRAIN_TIP} kg, "
          f"{TUNE_HOLD_S} s after the move, {steps} Adam steps; compiling ...", flush=True)
    loss = make_loss(tune_plant, prm, TRAIN_TIP)
    result = T.tune(loss, _untuned(), optax.adam(0.15), steps, True, lambda s: print("  " + s, flush=True))
    tuned = {k: np.asarray(v) for k, v in result.best_params.items()}
    T.save_result(result, out, "tune", extra=dict(train_tip_kg=list(TRAIN_TIP), untuned=T.to_plain(_untuned())))
    t_tune = time.perf_counter() - t0

    segments = 1 if quick else 3
    hold, back = base.HOLD_BACK_S[quick]
    spec_e, prm_e = P.sasaki_two_link(segments=segments, calibrated=True, spring_layout=LAYOUT)
    eval_plant = tune_plant if segments == 1 else ArmPlant(spec_e, prm_e, action_mode="torque")
    cases = {
        "none": base.CASES["none"],
        "fixed 0.45": base.CASES["fixed"],
        "adaptive (paper)": base.CASES["adaptive"],
        "adaptive (tuned)": (float(tuned["k0"]), tuned["alpha"], float(tuned["beta"])),
    }
    print(f"scoring on {segments} segment(s)/link, held-out tip masses {HELD_OUT_TIP} kg ...", flush=True)
    t, res, strain = evaluate(eval_plant, prm_e, cases, HELD_OUT_TIP, hold, back)
    rows, table = [], {}
    for (case, m), met in res.items():
        r1, r2 = met["link1"]["strain_rms_after_move_ue"], met["link2"]["strain_rms_after_move_ue"]
        rows.append([case, m, r1, r2, met["link1"]["strain_settling_5pct_s"], met["link2"]["strain_settling_5pct_s"],
                     max(met["joint_rms_error_deg"]), max(met["final_gain"])])
        table[f"{case}/{m}"] = met
    wins = {}
    for m in HELD_OUT_TIP:
        tuned_sum = sum(res[("adaptive (tuned)", m)][f"link{i}"]["strain_rms_after_move_ue"] for i in (1, 2))
        wins[str(m)] = {c: tuned_sum < sum(res[(c, m)][f"link{i}"]["strain_rms_after_move_ue"] for i in (1, 2))
                        for c in ("fixed 0.45", "adaptive (paper)")}
    plots.lines(out / "strains.png", t, {
        f"{c} link {li + 1}": strain[(c, 0.2)][:, li] * 1e6
        for c in ("fixed 0.45", "adaptive (paper)", "adaptive (tuned)") for li in (0, 1)
    }, "time [s]", "root strain [µε]", "held-out +100 g (0.2 kg): root strains")
    metrics = dict(
        experiment="dsfb_tune_two_link", quick=quick, tune_segments=1, eval_segments=segments,
        train_tip_kg=list(TRAIN_TIP), held_out_tip_kg=list(HELD_OUT_TIP), steps=steps,
        untuned=T.to_plain(_untuned()), tuned=T.to_plain(tuned), tune_cost_first=result.history[0]["cost"],
        tune_cost_best=result.best_cost, tuned_beats=wins, held_out=table,
        tune_wall_s=t_tune, wall_s=time.perf_counter() - t0,
    )
    io.write_json(out / "metrics.json", metrics)
    print()
    print(format_table(["case", "tip [kg]", "RMS ε1 [µε]", "RMS ε2 [µε]", "settle ε1 [s]", "settle ε2 [s]",
                        "joint RMS err [deg]", "final k"], rows))
    print(f"\ntuned: alpha {np.round(tuned['alpha'], 4)}, beta {float(tuned['beta']):.4g}, k0 {float(tuned['k0']):.4g} "
          f"(cost {result.history[0]['cost']:.4g} -> {result.best_cost:.4g}); "
          f"tuned beats (fixed, paper's adaptive) on held-out link-strain sum: {wins}")
    print(f"wrote {out}/: tune.json, tune_cost.png, strains.png, metrics.json  ({metrics['wall_s']:.0f} s)")
    return metrics
