"""Cost terms, the generic tuner, adaptive-DSFB and LQR-weight tuning."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from flexjax.fit import costs
from flexjax import fit as tn


def test_cost_terms_match_numpy():
    rng = np.random.default_rng(0)
    T, dt = 50, 0.01
    ys = dict(strain=rng.normal(size=(T, 2, 2)), tip=rng.normal(size=(T, 3)))
    u = rng.normal(size=(T, 2))
    ref = rng.normal(size=(T, 3))
    t = dt * np.arange(T)
    e = ys["strain"].reshape(T, -1)
    assert np.isclose(costs.strain_energy(ys, u, dt, scale=2.0), dt * np.sum((e / 2) ** 2))
    assert np.isclose(costs.strain_energy(ys, u, dt, index=(0,)), dt * np.sum(e[:, 0] ** 2))
    assert np.isclose(costs.settling(ys, u, dt), dt * np.sum(t[:, None] * e**2))
    assert np.isclose(costs.tip_error(ys, u, dt, ref=ref), dt * np.sum((ys["tip"] - ref) ** 2))
    assert np.isclose(costs.effort(ys, u, dt), dt * np.sum(u**2))
    peak = float(costs.peak_torque(ys, u, dt, temperature=1e-3))
    assert np.abs(u).max() <= peak <= np.abs(u).max() + 1e-3 * np.log(2 * u.size)
    c = costs.Cost((("effort", 2.0), ("strain_energy", 0.5, {"scale": 2.0})))
    assert np.isclose(c(ys, u, dt), 2 * dt * np.sum(u**2) + 0.5 * dt * np.sum((e / 2) ** 2))
    with pytest.raises(ValueError, match="terms"):
        costs.Cost((("nope", 1.0),))


def test_aggregate_lies_between_mean_and_max():
    v = jnp.array([1.0, 2.0, 5.0])
    assert float(costs.aggregate(v)) == pytest.approx(8 / 3)
    for tau in (0.01, 1.0, 100.0):
        w = float(costs.aggregate(v, "worst", tau))
        assert 8 / 3 - 1e-9 <= w <= 5.0 + 1e-9
    assert float(costs.aggregate(v, "worst", 1e-3)) == pytest.approx(5.0, abs=2e-3)
    assert float(costs.aggregate(v, "worst", 1e4)) == pytest.approx(8 / 3, abs=1e-3)


def test_tune_quadratic_converges_and_logs():
    lines = []
    res = tn.tune(lambda p: jnp.sum((jnp.log(p["x"]) - jnp.log(jnp.array([2.0, 0.5]))) ** 2),
                  dict(x=jnp.array([1.0, 1.0])), "adam", 300, True, lines.append)
    assert np.allclose(res.best_params["x"], [2.0, 0.5], rtol=1e-3)
    assert len(res.history) == 300 and len(lines) == 300 and "cost" in lines[0]
    with pytest.raises(ValueError, match="> 0"):
        tn.tune(lambda p: p, jnp.array(-1.0), steps=1)


SMALL = tn.DSFBTuneConfig(tip_masses=(0.03, 0.08), moves=(0.3,), T=300)


def _dsfb_gradient_and_fd(cfg, k0, alpha_beta, h):
    """The DSFB loss of ``cfg`` over z = log(alpha, beta) at fixed ``k0``: (loss, its gradient at
    ``alpha_beta``, central differences with step ``h`` in z)."""
    loss, _ = tn.make_dsfb_problem(cfg)
    m, mv = cfg.scenarios()
    f = jax.jit(lambda z: loss(dict(alpha=jnp.exp(z[0]), beta=jnp.exp(z[1]), k0=k0), m, mv))
    z0 = jnp.log(jnp.array(alpha_beta))
    g = np.asarray(jax.jit(jax.grad(f))(z0))
    fd = np.array([(f(z0.at[i].add(h)) - f(z0.at[i].add(-h))) / (2 * h) for i in range(2)])
    return f, g, fd


def test_modal_dsfb_gradient_matches_finite_differences_and_sign_damps():
    f, g, fd = _dsfb_gradient_and_fd(SMALL, 5.0, [3e8, 1.0], 1e-5)
    err = np.abs(g - fd) / np.abs(fd)
    print(f"modal DSFB grad {g}, FD {fd}, rel err {err}")
    assert np.all(np.abs(fd) > 1e-6) and np.all(err < 1e-4)
    # adaptation lowers the cost (strain feedback with strain_sign damps)
    assert float(f(jnp.log(jnp.array([3e8, 1.0])))) < float(f(jnp.log(jnp.array([1e3, 1.0]))))


@pytest.mark.slow
def test_gradient_strategies():
    m, mv = SMALL.scenarios()
    grads = {}
    for name, kw in dict(full={}, remat=dict(gradient="remat"), win_T=dict(gradient="truncated", window=300),
                         win_30=dict(gradient="truncated", window=30)).items():
        loss, _ = tn.make_dsfb_problem(tn.DSFBTuneConfig(**{**SMALL.__dict__, **kw}))
        grads[name] = np.asarray(jax.jit(jax.grad(lambda z: loss(dict(alpha=jnp.exp(z[0]), beta=jnp.exp(z[1]), k0=5.0), m, mv)))(
            jnp.log(jnp.array([3e8, 1.0]))))
    print(grads)
    assert np.allclose(grads["remat"], grads["full"], rtol=1e-10)
    assert np.allclose(grads["win_T"], grads["full"], rtol=1e-10)
    assert not np.allclose(grads["win_30"], grads["full"], rtol=1e-2)  # biased, as documented


@pytest.mark.slow
def test_tuned_dsfb_beats_fixed_gain_and_untuned_on_held_out_tip_masses():
    cfg = tn.DSFBTuneConfig(T=600)
    init = dict(alpha=1e6, beta=1.0, k0=5.0)
    res = tn.tune_dsfb(cfg, init, steps=25, learning_rate=0.3, progress=print)
    held = np.array([0.04, 0.09, 0.15])
    hm, hmv = np.meshgrid(held, np.asarray(cfg.moves), indexing="ij")
    loss, _ = tn.make_dsfb_problem(cfg)
    loss_fixed, _ = tn.make_dsfb_problem(cfg, law="fixed")
    tuned = float(loss(res.best_params, hm.ravel(), hmv.ravel()))
    untuned = float(loss({k: jnp.asarray(v) for k, v in init.items()}, hm.ravel(), hmv.ravel()))
    fixed = float(loss_fixed(dict(k_fixed=jnp.asarray(init["k0"])), hm.ravel(), hmv.ravel()))
    print(f"held-out cost: tuned {tuned:.4g}, untuned {untuned:.4g}, fixed gain {fixed:.4g}; params {res.best_params}")
    assert tuned < 0.8 * untuned and tuned < 0.8 * fixed


@pytest.mark.slow
def test_lqr_tuning_gradient_beats_reference_and_matches_nelder_mead_and_grid():
    cfg = tn.LQRTuneConfig()
    f = jax.jit(lambda z: tn.lqr_metric(dict(a=jnp.exp(z[0]), p=jnp.exp(z[1])), cfg))
    z0 = jnp.log(jnp.array([0.01, 0.1]))
    g = np.asarray(jax.jit(jax.grad(f))(z0))
    h = 1e-5
    fd = np.array([(f(z0.at[i].add(h)) - f(z0.at[i].add(-h))) / (2 * h) for i in range(2)])
    assert np.all(np.abs(g - fd) / np.abs(fd) < 1e-4), (g, fd)
    res = tn.tune_lqr(cfg, steps=40, progress=print)
    a, p = float(res.best_params["a"]), float(res.best_params["p"])
    nm = tn.nelder_mead_lqr(cfg)
    grid = tn.grid_lqr(cfg, n=21)
    ref = float(f(z0))
    print(f"tuned a={a:.5g} p={p:.5g} J={res.best_cost:.6g}; NM {nm}; grid a={grid['a']:.4g} p={grid['p']:.4g}; ref J={ref:.6g}")
    assert res.best_cost < ref
    assert abs(np.log(a / nm["a"])) < 1e-2 and abs(np.log(p / nm["p"])) < 1e-2
    assert abs(np.log(a / grid["a"])) <= grid["step"][0] and abs(np.log(p / grid["p"])) <= grid["step"][1]
    assert res.best_cost <= grid["cost"] + 1e-12


def test_mjx_dsfb_gradient_matches_finite_differences():
    # the DSFB gradient through the MuJoCo arm (the chain step) against finite differences; ~36 s on 2 CPU cores
    cfg = tn.DSFBTuneConfig(plant="mjx", tip_masses=(0.02453,), moves=(0.3,), T=5, segments=2)
    _, g, fd = _dsfb_gradient_and_fd(cfg, 50.0, [1e10, 20.0], 1e-4)
    err = np.abs(g - fd) / np.abs(fd)
    print(f"MJX DSFB grad {g}, FD {fd}, rel err {err}")
    assert np.all(np.abs(fd) > 0) and np.all(err < 1e-4)


def test_tune_cli_dsfb_writes_result_with_the_forward_gradient_by_default(tmp_path):
    import json

    from flexjax.cli import main as cli

    out = tmp_path / "tune"
    assert cli.main(["tune", "dsfb", "--steps", "2", "--horizon", "100", "--out", str(out)]) == 0
    res = json.loads((out / "dsfb.json").read_text())
    assert res["config"]["gradient"] == "forward" and len(res["history"]) == 2
    assert all(np.isfinite(h["cost"]) and h["grad_norm"] > 0 for h in res["history"])
    assert set(res["held_out_cost"]) == {"untuned", "tuned"} and (out / "dsfb_cost.png").stat().st_size > 0
    assert cli.main(["tune", "dsfb", "--steps", "0", "--out", str(out)]) == 2
