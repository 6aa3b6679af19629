"""The float32 lane: what a GPU runs. Each plant's rollout and a parameter gradient through it, traced
in float32 (``jax.enable_x64(False)``), against the same computation in float64.

Tolerances are relative to each output's peak over the rollout, about 5x the error measured (each
case's comment); the gradients are held to 10x their value's tolerance.
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from flexjax.model.params import sasaki_two_link
from flexjax.plants.flexjoint import FlexJointPlant
from flexjax.plants.mjx_arm import ArmPlant
from flexjax.plants.modal import ModalBeamPlant
from flexjax.plants.rayleigh import RayleighChordPlant
from flexjax.plants.rollout import rollout


def _cases():
    # measured float32 error / peak on a 2-core CPU: modal 7e-7, flexible joint 1e-5 (gradient 3e-5),
    # Rayleigh 5e-7; the modal gradient (through the eigenproblem) compiles for minutes and is left out
    yield "modal", ModalBeamPlant(), "tip", None, 200, 5e-6
    yield "flexjoint", FlexJointPlant(), None, "kc", 200, 5e-5
    yield "rayleigh", RayleighChordPlant(n_links=1), None, None, 100, 5e-6


def _run(plant, params, key, wrt, T, dtype):
    cast = lambda tree: jax.tree_util.tree_map(lambda x: jnp.asarray(x, dtype), tree)  # noqa: E731
    params = cast(params)
    actions = jnp.asarray(0.2 * np.sin(np.linspace(0, 6, T))[:, None] * np.ones(plant.action_size), dtype)

    def outputs(p):
        state = plant.init(p, jax.random.PRNGKey(0))
        _, ys = rollout(plant, p, state, actions)
        return ys[key] if key else ys[sorted(k for k in ys if k not in ("t", "time"))[0]]

    def loss(value):
        p = params.replace(**{wrt: value}) if wrt else params
        return jnp.sum(outputs(p) ** 2)

    out = np.asarray(jax.jit(outputs)(params), np.float64)
    grad = None
    if wrt is not None:
        grad = float(jax.jit(jax.grad(loss))(getattr(params, wrt)))
    return out, grad


@pytest.mark.parametrize("case", list(_cases()), ids=lambda c: c[0])
def test_analytic_plants_float32_against_float64(case):
    name, plant, key, wrt, T, tol = case
    params = plant.default_params()
    ref, g_ref = _run(plant, params, key, wrt, T, jnp.float64)
    with jax.enable_x64(False):
        got, g = _run(plant, params, key, wrt, T, jnp.float32)
    assert got.dtype == np.float64 and np.all(np.isfinite(got))
    scale = np.abs(ref).max()
    assert scale > 0
    np.testing.assert_allclose(got, ref, rtol=0, atol=tol * scale, err_msg=name)
    if wrt is not None:
        assert g == pytest.approx(g_ref, rel=10 * tol + 1e-6), name


def test_arm_chain_step_float32_against_float64():
    """Two 1-segment links on the chain step, a servo move: joint angles, root strain and the derivative
    of the strain energy w.r.t. the tip mass (forward mode, as on a GPU), float32 vs float64."""
    spec, prm = sasaki_two_link(segments=1)
    plant = ArmPlant(spec, prm, action_mode="target", dynamics="chain")
    T = 60
    targets = np.tile(np.deg2rad([5.0, 10.0, -8.0]), (T, 1))

    def run(dtype):
        p = jax.tree_util.tree_map(lambda x: jnp.asarray(x, dtype), prm)

        def outputs(p):
            _, ys = rollout(plant, p, plant.init(p), jnp.asarray(targets, dtype))
            return ys["q"], ys["strain"]

        def energy(tip_mass):
            return jnp.sum(outputs(p.replace(tip_mass=tip_mass))[1] ** 2) * 1e10

        q, strain = jax.jit(outputs)(p)
        g = jax.jit(lambda m: jax.jvp(energy, (m,), (jnp.ones_like(m),))[1])(p.tip_mass)
        return np.asarray(q, np.float64), np.asarray(strain, np.float64), float(g)

    q64, s64, g64 = run(jnp.float64)
    with jax.enable_x64(False):
        q32, s32, g32 = run(jnp.float32)
    np.testing.assert_allclose(q32, q64, rtol=0, atol=1e-4 * np.abs(q64).max())
    np.testing.assert_allclose(s32, s64, rtol=0, atol=1e-3 * np.abs(s64).max())
    assert g32 == pytest.approx(g64, rel=1e-2)
