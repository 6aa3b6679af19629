"""Shaping / feed-forward experiment: differentiable residual vibration, and the modal-arm run."""

import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from flexjax.control import shaping
from flexjax.control.references import step, trapezoid

from flexjax.experiments import shaping_feedforward as E

DT = 0.002
T = 1500
T_RES = 2.0  # residual window start [s]
GOAL = E.MODAL_GOAL


@pytest.fixture(scope="module")
def setup():
    return E.modal_setup()


def _cost_fn(setup):
    plant, prm = setup["plant"], setup["params"]
    t = np.arange(T) * DT
    zeros = jnp.zeros(T)

    def cost(ref):
        ys = E.modal_rollout(plant, prm, setup["servo"], 0.0, ref, zeros)
        return E.residual_rms(ys["strain"], t, T_RES) * 1e6  # µε

    return cost, jnp.asarray(t)


def _central_fd(f, x, h):
    x = np.asarray(x, float)
    g = np.zeros_like(x)
    for i in range(x.size):
        e = np.zeros_like(x)
        e.flat[i] = h
        g.flat[i] = (float(f(jnp.asarray(x + e))) - float(f(jnp.asarray(x - e)))) / (2 * h)
    return g


def _assert_grad_matches_fd(j, x):
    g = np.asarray(jax.jit(jax.grad(j))(x))
    g_fd = _central_fd(jax.jit(j), x, 1e-7)
    assert np.all(np.abs(g) > 1e-3)
    np.testing.assert_allclose(g, g_fd, rtol=1e-4)


@pytest.mark.xdist_group("shaping_setup")  # one worker builds the module fixture once
def test_residual_vibration_gradient_wrt_trapezoid_timing(setup):
    cost, t = _cost_fn(setup)

    def j(theta):  # (rise, delay) of the ramp, s; off the sample grid so no corner crosses a sample
        return cost(trapezoid(t, jnp.array([GOAL]), theta[0], 1e6, 1.0, delay=theta[1]))

    _assert_grad_matches_fd(j, jnp.array([0.7311, 0.1007]))  # ramp end 0.8318 s: between samples


@pytest.mark.xdist_group("shaping_setup")
def test_residual_vibration_gradient_wrt_shaper_params(setup):
    cost, t = _cost_fn(setup)
    step_r = step(t, jnp.array([GOAL]), 0.1)

    def j(theta):  # ZV design frequency [rad/s] and damping ratio of a shaped step
        return cost(shaping.shape_sampled(shaping.zv(theta[0], theta[1]), step_r, DT))

    _assert_grad_matches_fd(j, jnp.array([0.93 * setup["omega_design"], 0.03]))


@pytest.mark.xdist_group("shaping_setup")
def test_design_mode_is_the_ringing_mode(setup):
    """The servo-loaded design mode is what a plain step leaves ringing (FFT peak)."""
    cost, t = _cost_fn(setup)
    plant, prm = setup["plant"], setup["params"]
    ys = E.modal_rollout(plant, prm, setup["servo"], 0.0, step(t, jnp.array([GOAL]), 0.1), jnp.zeros(T))
    x = np.asarray(ys["strain"])[t >= 0.5]
    n = 1 << 16
    f = np.fft.rfftfreq(n, DT)
    peak = f[np.argmax(np.abs(np.fft.rfft((x - x.mean()) * np.hanning(len(x)), n)))]
    assert abs(peak - setup["omega_design"] / (2 * np.pi)) < 0.03, (peak, setup["omega_design"] / (2 * np.pi))


def test_modal_part_runs_and_shaping_beats_plain_step(tmp_path):
    m = E.run(tmp_path, quick=True, include_mjx=False)
    cases = m["modal"]["cases"]
    for load in E.LOADS:
        plain = cases[f"step/PI/{load}"]["residual_strain_rms_ue"]
        for cmd in ("zv", "zvd"):
            assert cases[f"{cmd}/PI/{load}"]["residual_strain_rms_ue"] < 0.4 * plain, (cmd, load)
    nominal = cases["step/PI/nominal"]["residual_strain_rms_ue"]
    assert cases["zv/PI/nominal"]["residual_strain_rms_ue"] < 0.02 * nominal
    # ZVD is the robust one: off-nominal tip mass hurts it less than ZV
    for load in ("tip x0.5", "tip x1.5"):
        assert cases[f"zvd/PI/{load}"]["residual_strain_rms_ue"] < cases[f"zv/PI/{load}"]["residual_strain_rms_ue"]
    on_disk = json.loads((tmp_path / "metrics.json").read_text())
    assert on_disk["modal"]["cases"].keys() == cases.keys()
    for name in ("modal_strain.png", "robustness.png", "timeseries.npz"):
        assert (tmp_path / name).stat().st_size > 0


@pytest.mark.slow  # ~2 min cold on 2 cores; the modal-arm run and the gradients above stay in the fast suite
def test_full_quick_experiment_with_mjx(tmp_path):
    # the whole experiment, reduced (quick), the MJX arm included
    m = E.run(tmp_path, quick=True)
    cases = m["mjx"]["cases"]
    plain = max(cases["step/PI/nominal"]["residual_strain_rms_ue"])
    assert max(cases["zvd/PI/nominal"]["residual_strain_rms_ue"]) < plain
    for key, c in cases.items():  # every loop, DSFB included, brings the links to the goal (less gravity sag)
        assert max(np.abs(c["static_error_deg"])) < 5.0, key
    assert (tmp_path / "mjx_strain.png").stat().st_size > 0
