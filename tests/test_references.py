"""Reference generators: values against independent numpy formulas, shapes,
boundary conditions, continuity and gradients against central differences."""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from flexjax.control import references as R


def _fd(f, x, h):
    return (f(x + h) - f(x - h)) / (2.0 * h)


# ----------------------------------------------------------------------------- step


def test_step_values_and_broadcast_shape():
    t = np.linspace(-1.0, 2.0, 31)
    amp = np.array([0.3, -0.5])
    t0 = np.array([0.0, 1.05])
    out = R.step(t, amp, t0)
    assert out.shape == (31, 2)
    expect = np.where(t[:, None] >= t0[None, :], amp[None, :], 0.0)
    np.testing.assert_array_equal(np.asarray(out), expect)
    assert R.step(0.5, 2.0).shape == ()
    assert float(R.step(0.0, 2.0)) == 2.0  # on at t == t0


# ------------------------------------------------------------------------- trapezoid


def _trap_np(t, a, rise, width, fall, period=math.inf, offset=0.0, delay=0.0):
    """Independent reference: np.interp through the pulse's corner points."""
    tau = np.asarray(t, float) - delay
    if math.isfinite(period):
        tau = np.where(tau >= 0, np.mod(tau, period), tau)
    xs = [0.0, rise, rise + width, rise + width + fall]
    return offset + a * np.interp(tau, xs, [0.0, 1.0, 1.0, 0.0], left=0.0, right=0.0)


@pytest.mark.parametrize(
    "kw",
    [
        dict(a=1.5, rise=0.2, width=0.5, fall=0.3),
        dict(a=-0.7, rise=0.1, width=0.0, fall=0.4, offset=0.2, delay=0.35),
        dict(a=2.0, rise=0.15, width=0.25, fall=0.1, period=0.8, delay=0.1),
    ],
)
def test_trapezoid_matches_piecewise_linear_reference(kw):
    t = np.linspace(-0.5, 3.0, 2001)
    a = kw.pop("a")
    got = np.asarray(R.trapezoid(t, a, **kw))
    np.testing.assert_allclose(got, _trap_np(t, a, **kw), atol=1e-12)


def test_trapezoid_periodic_and_vector_params():
    t = np.linspace(0.0, 5.0, 501)
    amp = np.array([1.0, 2.0, -1.0])
    rise = np.array([0.1, 0.2, 0.3])
    out = R.trapezoid(t, amp, rise, 0.3, 0.2, period=1.25, delay=0.05)
    assert out.shape == (501, 3)
    shifted = R.trapezoid(t + 1.25, amp, rise, 0.3, 0.2, period=1.25, delay=0.05)
    np.testing.assert_allclose(np.asarray(shifted), np.asarray(out), atol=1e-12)
    for j in range(3):
        ref = _trap_np(t, amp[j], rise[j], 0.3, 0.2, period=1.25, delay=0.05)
        np.testing.assert_allclose(np.asarray(out[:, j]), ref, atol=1e-12)


def test_trapezoid_gradients_match_finite_differences():
    # Sample times chosen away from every corner, so the value is smooth in
    # each timing parameter within the difference step.
    t = jnp.array([0.07, 0.33, 0.81, 1.12, 1.9, 2.3, 3.3])
    base = dict(amplitude=1.3, rise=0.4, width=0.5, fall=0.35, period=2.1, offset=0.1, delay=0.05)

    @jax.jit
    def total(p):
        return jnp.sum(jnp.sin(3.0 * jnp.arange(1, 8)) * R.trapezoid(t, **p))

    grads = jax.grad(total)({k: jnp.asarray(v) for k, v in base.items()})
    h = 1e-6
    for name in base:
        def f(x, name=name):
            p = dict(base)
            p[name] = x
            return float(total(p))

        fd = _fd(f, base[name], h)
        assert abs(float(grads[name]) - fd) <= 1e-6 * max(1.0, abs(fd)), (name, grads[name], fd)
    # The timing gradients are not trivially zero.
    assert all(abs(float(grads[k])) > 1e-3 for k in ("rise", "width", "fall", "delay", "period"))


def test_trapezoid_rejects_bad_timing():
    with pytest.raises(ValueError, match="rise"):
        R.trapezoid(0.0, 1.0, 0.0, 0.1, 0.1)
    with pytest.raises(ValueError, match="width"):
        R.trapezoid(0.0, 1.0, 0.1, -0.1, 0.1)
    with pytest.raises(ValueError, match="period"):
        R.trapezoid(0.0, 1.0, 0.1, 0.1, 0.1, period=0.25)


def test_trapezoid_jits_with_inf_period_and_grad_is_finite():
    t = jnp.linspace(0, 1, 11)
    f = jax.jit(lambda rise, period: jnp.sum(R.trapezoid(t, 1.0, rise, 0.2, 0.2, period=period)))
    g = jax.grad(f, argnums=(0, 1))(0.33, jnp.inf)
    assert np.isfinite(float(g[0])) and float(g[1]) == 0.0


# -------------------------------------------------------------------------- min jerk


def test_min_jerk_boundary_conditions_and_derivatives():
    start, goal, t0, dur = np.array([0.1, -0.2]), np.array([1.0, 0.4]), 0.3, 1.7
    ends = jnp.array([t0, t0 + dur])
    pos, vel, acc = R.min_jerk_derivs(ends, start, goal, t0, dur)
    np.testing.assert_allclose(np.asarray(pos), np.stack([start, goal]), atol=1e-14)
    np.testing.assert_allclose(np.asarray(vel), 0.0, atol=1e-14)
    np.testing.assert_allclose(np.asarray(acc), 0.0, atol=1e-14)
    # Outside the move: at rest.
    p, v, a = R.min_jerk_derivs(jnp.array([-1.0, 5.0]), start, goal, t0, dur)
    np.testing.assert_allclose(np.asarray(p), np.stack([start, goal]), atol=1e-14)
    assert np.all(np.asarray(v) == 0) and np.all(np.asarray(a) == 0)
    # Known quintic facts: mid-point half way, peak speed 15/8 * distance / duration.
    p, v, a = R.min_jerk_derivs(t0 + dur / 2, start, goal, t0, dur)
    np.testing.assert_allclose(np.asarray(p), (start + goal) / 2, atol=1e-14)
    np.testing.assert_allclose(np.asarray(v), 1.875 * (goal - start) / dur, rtol=1e-13)
    np.testing.assert_allclose(np.asarray(a), 0.0, atol=1e-13)
    # Analytic velocity/acceleration equal autodiff of the position in t.
    ts = jnp.linspace(t0 + 0.01, t0 + dur - 0.01, 7)
    pos_fn = lambda s: R.min_jerk(s, start, goal, t0, dur)  # noqa: E731
    dpos = jax.jit(jax.vmap(jax.jacfwd(pos_fn)))(ts)
    ddpos = jax.jit(jax.vmap(jax.jacfwd(jax.jacfwd(pos_fn))))(ts)
    _, v, a = R.min_jerk_derivs(ts, start, goal, t0, dur)
    np.testing.assert_allclose(np.asarray(v), np.asarray(dpos), rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(np.asarray(a), np.asarray(ddpos), rtol=1e-12, atol=1e-12)


def test_min_jerk_gradient_in_timing_matches_fd():
    t = jnp.linspace(0.0, 2.0, 9)

    @jax.jit
    def f(t0, dur):
        return jnp.sum(R.min_jerk(t, 0.0, 1.0, t0, dur) ** 2)

    g = jax.grad(f, argnums=(0, 1))(0.2, 1.3)
    np.testing.assert_allclose(float(g[0]), _fd(lambda x: float(f(x, 1.3)), 0.2, 1e-6), rtol=1e-7)
    np.testing.assert_allclose(float(g[1]), _fd(lambda x: float(f(0.2, x)), 1.3, 1e-6), rtol=1e-7)
    with pytest.raises(ValueError, match="duration"):
        R.min_jerk(0.0, 0.0, 1.0, 0.0, 0.0)


# -------------------------------------------------------------------------------- r1


def test_r1_matches_spec_formula():
    t = np.linspace(0.0, 1.5, 1501)
    expect = np.where(t < 0.5, 0.8 * t**2, np.where(t < 1.0, 0.4 - 0.8 * (1.0 - t) ** 2, 0.4))
    np.testing.assert_allclose(np.asarray(R.r1(t)), expect, atol=1e-15)
    assert float(R.r1(-0.3)) == 0.0


@pytest.mark.parametrize("tc", [0.0, 0.5, 1.0])
def test_r1_continuous_in_value_and_velocity(tc):
    eps = 1e-9
    p, v, _ = R.r1_derivs(jnp.array([tc - eps, tc + eps]))
    assert abs(float(p[1] - p[0])) < 1e-8
    assert abs(float(v[1] - v[0])) < 1e-8
    # The analytic velocity is the derivative of the position.
    if tc == 0.5:
        np.testing.assert_allclose(float(v[0]), 0.8, rtol=1e-7)  # 1.6 * 0.5
    if tc == 1.0:
        assert abs(float(v[0])) < 1e-7


def test_r1_velocity_acceleration_against_autodiff_and_fd():
    ts = jnp.array([0.1, 0.3, 0.6, 0.9, 1.2])
    p, v, a = R.r1_derivs(ts)
    dp = jax.jit(jax.vmap(jax.grad(R.r1)))(ts)
    np.testing.assert_allclose(np.asarray(v), np.asarray(dp), rtol=1e-12, atol=1e-14)
    np.testing.assert_allclose(np.asarray(a), [1.6, 1.6, -1.6, -1.6, 0.0], atol=1e-12)
    fd = np.array([_fd(lambda s: float(R.r1(s)), float(s), 1e-6) for s in ts])
    np.testing.assert_allclose(np.asarray(v), fd, rtol=1e-7, atol=1e-9)


# ---------------------------------------------------------------------------- sample


def test_sample_grid_and_errors():
    dt, T = 0.002, 600
    out = R.sample(lambda t: R.trapezoid(t, jnp.array([1.0, 2.0]), 0.2, 0.3, 0.2), dt, T)
    assert out.shape == (T, 2)
    ref = _trap_np(np.arange(T) * dt, 2.0, 0.2, 0.3, 0.2)
    np.testing.assert_allclose(np.asarray(out[:, 1]), ref, atol=1e-12)
    with pytest.raises(ValueError, match="dt"):
        R.sample(R.r1, 0.0, 10)
    with pytest.raises(ValueError, match="T"):
        R.sample(R.r1, 0.01, 0)


# ------------------------------------------------------------------------- Reference


def test_reference_pytree_jit_vmap_grad():
    ref = R.Reference.make("trapezoid", amplitude=1.0, rise=0.213, width=0.3, fall=0.25)
    t = jnp.linspace(0.0, 1.0, 101)
    np.testing.assert_allclose(np.asarray(ref(t)), _trap_np(np.asarray(t), 1.0, 0.213, 0.3, 0.25), atol=1e-12)

    # A Reference is an ordinary argument of jitted code.
    cost = jax.jit(lambda r: jnp.sum(r.sample(0.01, 101) ** 2))
    g = jax.grad(cost)(ref)
    fd = _fd(lambda x: float(cost(ref.replace(params={**ref.params, "rise": x}))), 0.213, 1e-6)
    np.testing.assert_allclose(float(g.params["rise"]), fd, rtol=1e-6)

    # A batch of references via vmap over params.
    batch = jax.tree_util.tree_map(lambda x: jnp.stack([x, 2 * x]), ref)
    out = jax.vmap(lambda r: r(t))(batch)
    expect = np.asarray(R.trapezoid(t, 2.0, 0.426, 0.6, 0.5))
    np.testing.assert_allclose(np.asarray(out[1]), expect, atol=1e-12)

    # An attached shaper superposes delayed copies.
    shaped = ref.with_shaper((jnp.array([0.5, 0.5]), jnp.array([0.0, 0.1])))
    tn = np.asarray(t)
    expect = 0.5 * (_trap_np(tn, 1.0, 0.213, 0.3, 0.25) + _trap_np(tn - 0.1, 1.0, 0.213, 0.3, 0.25))
    np.testing.assert_allclose(np.asarray(shaped(t)), expect, atol=1e-12)

    with pytest.raises(ValueError, match="kind"):
        R.Reference.make("sine", amplitude=1.0)
    with pytest.raises(ValueError, match="params"):
        R.Reference.make("min_jerk", start=0.0, goal=1.0)
    with pytest.raises(ValueError, match="fall"):
        R.Reference.make("trapezoid", amplitude=1.0, rise=0.2, width=0.3, fall=-1.0)
