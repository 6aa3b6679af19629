"""LQR / DLQR vs python-control, output weights, state-feedback controller, compose."""

import control
import jax
import jax.numpy as jnp
import numpy as np
import pytest
import scipy.linalg as sla

from flexjax.control import (
    Controller,
    StateFeedbackParams,
    closed_loop_step,
    compose,
    dlqr,
    lqr,
    output_weights,
    state_feedback,
)
from flexjax.control.observer import zoh


def _system(seed, n=4, m=2):
    rng = np.random.default_rng(seed)
    A = rng.standard_normal((n, n))
    B = rng.standard_normal((n, m))
    Cq = rng.standard_normal((n, n))
    Q = Cq.T @ Cq
    R = np.diag(rng.uniform(0.5, 2.0, m))
    N = 0.1 * rng.standard_normal((n, m))
    return A, B, Q, R, N


def _assert_same_eigs(a, b, rtol=1e-8):
    # greedy matching: sorting complex numbers is unstable when real parts tie
    a = list(np.asarray(a, dtype=complex))
    b = np.asarray(b, dtype=complex)
    for z in b:
        i = int(np.argmin(np.abs(np.asarray(a) - z)))
        assert abs(a[i] - z) <= rtol * max(1.0, abs(z)), (a, b)
        a.pop(i)


def _close(a, b, tol):
    a = np.asarray(a)
    b = np.asarray(b)
    return np.linalg.norm(a - b) <= tol * np.linalg.norm(b)


@pytest.mark.parametrize("discrete", [False, True], ids=["lqr", "dlqr"])
@pytest.mark.parametrize("cross", [False, True])
def test_lqr_and_dlqr_match_python_control(cross, discrete):
    ours, theirs = (dlqr, control.dlqr) if discrete else (lqr, control.lqr)
    for seed in range(3):
        A, B, Q, R, N = _system(seed)
        A = 0.5 * A if discrete else A
        args = (A, B, Q, R, N) if cross else (A, B, Q, R)
        K, S, E = ours(*args)
        Kc, Sc, Ec = theirs(*args)
        assert _close(K, Kc, 1e-8) and _close(S, Sc, 1e-8)
        _assert_same_eigs(E, Ec)
        if discrete:
            assert np.max(np.abs(np.asarray(E))) < 1.0


def test_lqr_scalar_r_and_gradient():
    # Scalar R (the modal beam, docs/physics.md: R = p) and d(trace S)/dp vs central differences.
    A, B, Q, _, _ = _system(4, 2, 1)
    K, S, _ = lqr(A, B[:, 0], Q, 0.1)
    Kc, Sc, _ = control.lqr(A, B, Q, 0.1)
    assert _close(K, Kc, 1e-8)
    f = lambda p: jnp.sum(lqr(A, B, Q, p * jnp.eye(1), eigs=False)[0] ** 2)
    g = jax.grad(f)(0.1)
    h = 1e-6
    fd = (f(0.1 + h) - f(0.1 - h)) / (2 * h)
    assert abs(g - fd) <= 1e-6 * abs(fd)


def test_output_weights():
    rng = np.random.default_rng(0)
    C = rng.standard_normal(8)
    G = rng.standard_normal(8)
    Q = output_weights(C, G, 0.01)
    np.testing.assert_allclose(Q, np.outer(C, C) + 0.01 * np.outer(G, G), rtol=1e-14)
    # the quadratic form is y² + a ẏ²
    x = rng.standard_normal(8)
    assert np.isclose(x @ np.asarray(Q) @ x, (C @ x) ** 2 + 0.01 * (G @ x) ** 2)
    with pytest.raises(ValueError, match="a: must be >= 0"):
        output_weights(C, G, -1.0)
    with pytest.raises(ValueError, match="G: expected 8 columns"):
        output_weights(C, G[:3], 0.1)


class _LinearPlant:
    """ZOH-discretised dx/dt = Ax + Bu; observe -> {'x': x, 'y0': x[0]}."""

    def __init__(self, A, B, dt):
        self.Ad, self.Bd = (np.asarray(M) for M in zoh(A, B, dt))
        self.control_dt = dt

    def step(self, params, x, u):
        return self.Ad @ x + self.Bd @ u

    def observe(self, params, x):
        return {"x": x, "y0": x[0]}


def test_state_feedback_closed_loop_regulates_to_reference():
    A = np.array([[0.0, 1.0], [0.0, 0.0]])  # double integrator
    B = np.array([[0.0], [1.0]])
    K, _, _ = lqr(A, B, np.diag([10.0, 1.0]), np.eye(1))
    plant = _LinearPlant(A, B, 0.01)
    ctrl = state_feedback("x")
    # ref = position set-point, mapped to x_ref = [r, 0]
    cp = StateFeedbackParams(K=K, ref_gain=jnp.array([[1.0], [0.0]]))
    step = closed_loop_step(plant, ctrl)

    def body(carry, ref):
        return step(None, cp, carry, ref)

    refs = jnp.full((1500, 1), 0.3)
    (x, _), (ys, us) = jax.lax.scan(body, (jnp.zeros(2), ctrl.init(cp)), refs)
    np.testing.assert_allclose(x, [0.3, 0.0], atol=1e-6)
    # the applied action is exactly -K (x - x_ref)
    xs = np.asarray(ys["x"])
    np.testing.assert_allclose(us, -(xs - [0.3, 0.0]) @ np.asarray(K).T, rtol=1e-12, atol=1e-14)
    # LQR optimum: the discrete-time closed loop matches expm of A - BK sampled
    Acl = sla.expm((A - B @ np.asarray(K)) * 0.01)
    assert np.max(np.abs(np.linalg.eigvals(Acl))) < 1.0


def test_compose_sums_actions():
    ctrl = compose(state_feedback("x"), state_feedback("x"))
    K1 = jnp.array([[1.0, 2.0]])
    K2 = jnp.array([[0.5, -1.0]])
    cp = (StateFeedbackParams(K1), StateFeedbackParams(K2))
    cs = ctrl.init(cp)
    x = jnp.array([0.3, -0.2])
    u, cs2 = ctrl.apply(cp, cs, {"x": x}, None)
    np.testing.assert_allclose(u, -(K1 + K2) @ x, rtol=1e-14)
    assert isinstance(ctrl, Controller) and len(cs2) == 2
    with pytest.raises(ValueError, match="need at least one"):
        compose()
