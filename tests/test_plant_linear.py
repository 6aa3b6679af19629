"""plants/linear.py: constant params folded as one compiled program, traced params staged."""

import jax
import jax.numpy as jnp
import numpy as np

from flexjax.plants import modal
from flexjax.plants.linear import fold_if_concrete, run_compiled


def test_concrete_params_fold_to_constants_inside_a_jit():
    p = modal.ModalBeamParams()
    want = modal._step_matrices(p, 3, 0.002)
    # called while tracing an outer jit: the matrices arrive as constants ...
    outer = jax.jit(lambda x: x * fold_if_concrete(modal._step_matrices, p, 3, 0.002)[0])
    hlo = outer.lower(1.0).as_text()
    assert "while" not in hlo  # ... with no bisection loop (nor matrix exponential) in the outer program
    np.testing.assert_allclose(np.asarray(outer(1.0)), np.asarray(want[0]), rtol=1e-12)
    # run_compiled's result equals the jitted function's
    for a, b in zip(run_compiled(modal._step_matrices, p, 3, 0.002), want):
        np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=1e-12)


def test_traced_params_are_staged_and_differentiable():
    # every omega_i is proportional to sqrt(E) (beta_i L does not depend on E): d omega / dE = omega / (2 E)
    p = modal.ModalBeamParams()
    omega = lambda E: modal.modal_analysis(p.replace(youngs_modulus=E), 3).omega  # noqa: E731
    E0 = jnp.asarray(6.4e9)
    jac = jax.jit(jax.jacfwd(omega))(E0)
    np.testing.assert_allclose(np.asarray(jac), np.asarray(omega(E0)) / (2 * 6.4e9), rtol=1e-9)
    # a mass ratio does move the roots: the gradient w.r.t. the tip mass is not that of a constant
    g = jax.grad(lambda m: modal.modal_analysis(p.replace(tip_mass=m), 3).omega[0])(jnp.asarray(2.453e-2))
    assert float(g) < 0  # a heavier tip lowers the first frequency
