"""Forward-mode value_and_grad (flexjax.fit.autodiff) against reverse mode and central differences."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from flexjax.fit import autodiff
from flexjax import fit as tn
from flexjax.plants.adjoint import as_adjoint


def _f(x, a):
    return jnp.sum(jnp.sin(x["u"]) * a) + x["v"] ** 3 * jnp.cos(x["u"][0])


X = {"u": jnp.array([0.1, 0.2, 0.3]), "v": jnp.array(1.5)}
A = jnp.array([1.0, 2.0, 3.0])


def test_forward_equals_reverse_and_central_differences():
    value_f, grad_f = jax.jit(autodiff.value_and_grad(_f, "forward"))(X, A)
    value_r, grad_r = autodiff.value_and_grad(_f, "reverse")(X, A)
    assert float(value_f) == pytest.approx(float(_f(X, A)), rel=1e-15)
    assert float(value_f) == pytest.approx(float(value_r), rel=1e-15)
    h = 1e-6
    fd_v = (_f({**X, "v": X["v"] + h}, A) - _f({**X, "v": X["v"] - h}, A)) / (2 * h)
    fd_u = [(_f({**X, "u": X["u"].at[i].add(h)}, A) - _f({**X, "u": X["u"].at[i].add(-h)}, A)) / (2 * h) for i in range(3)]
    np.testing.assert_allclose(float(grad_f["v"]), float(fd_v), rtol=1e-8)
    np.testing.assert_allclose(np.asarray(grad_f["u"]), np.asarray(fd_u), rtol=1e-8)
    for k in X:
        np.testing.assert_allclose(np.asarray(grad_f[k]), np.asarray(grad_r[k]), rtol=1e-13)
        assert grad_f[k].shape == X[k].shape


@jax.custom_vjp
def _sin_vjp(x):
    return jnp.sin(x)


_sin_vjp.defvjp(lambda x: (jnp.sin(x), x), lambda x, ct: (jnp.cos(x) * ct,))


def _through_custom_vjp(x):
    return jnp.sum(_sin_vjp(x["u"]))


def test_bad_mode_is_named_and_custom_vjp_is_refused_at_trace_time():
    with pytest.raises(ValueError, match="mode"):
        autodiff.value_and_grad(_f, "sideways")
    with pytest.raises(TypeError, match="custom_vjp"):
        autodiff.value_and_grad(_through_custom_vjp, "forward")(X)


SMALL = tn.DSFBTuneConfig(tip_masses=(0.03, 0.08), moves=(0.3,), T=300)


def test_forward_mode_closed_loop_gradient_equals_reverse():
    """The DSFB closed loop (a 300-step scan over the modal beam, two scenarios): the gradient
    strategy ``"forward"`` equals backprop."""
    m, mv = SMALL.scenarios()
    loss_full, _ = tn.make_dsfb_problem(SMALL)
    forward = tn.DSFBTuneConfig(**{**SMALL.__dict__, "gradient": "forward"})
    assert as_adjoint(forward.gradient).ad_mode == "forward" and as_adjoint(SMALL.gradient).ad_mode == "reverse"
    loss_fwd, _ = tn.make_dsfb_problem(forward)
    p0 = dict(alpha=jnp.asarray(3e8), beta=jnp.asarray(1.0), k0=jnp.asarray(5.0))
    v_r, g_r = jax.jit(jax.value_and_grad(lambda p: loss_full(p, m, mv)))(p0)
    v_f, g_f = jax.jit(autodiff.value_and_grad(lambda p: loss_fwd(p, m, mv), "forward"))(p0)
    assert float(v_f) == pytest.approx(float(v_r), rel=1e-12)
    for k in p0:
        assert abs(float(g_r[k])) > 0
        np.testing.assert_allclose(float(g_f[k]), float(g_r[k]), rtol=1e-9)


def test_tune_takes_the_same_steps_in_either_mode():
    target = jnp.array([2.0, 0.5])
    loss = lambda p: jnp.sum((jnp.log(p["x"]) - jnp.log(target)) ** 2 * jnp.array([1.0, 3.0]))  # noqa: E731
    x0 = dict(x=jnp.array([1.0, 1.0]))
    for optimizer in ("adam", "lbfgs"):
        runs = {mode: tn.tune(loss, x0, optimizer, 15, True, None, ad_mode=mode) for mode in autodiff.AD_MODES}
        for key in ("cost", "grad_norm"):
            np.testing.assert_allclose([h[key] for h in runs["forward"].history],
                                       [h[key] for h in runs["reverse"].history], rtol=1e-9, atol=1e-14)
    np.testing.assert_allclose(np.asarray(runs["forward"].best_params["x"]), target, rtol=1e-6)
    with pytest.raises(ValueError, match="ad_mode"):
        tn.tune(loss, x0, "adam", 1, True, None, ad_mode="both")


def test_forward_mode_through_the_chain_arm_equals_reverse():
    """Forward mode through the articulated-body step (5 torque steps of the one-link arm):
    the physics the GPU gradient benchmark differentiates (flexjax bench --grad-mode forward)."""
    from flexjax.model import params as P
    from flexjax.plants.mjx_arm import ArmPlant

    spec, prm = P.abduljabbar_one_link(segments=2)
    plant = ArmPlant(spec, prm, action_mode="torque", dynamics="chain")
    actions = jnp.tile(jnp.array([0.02]), (5, 1))

    def loss(theta, actions):
        p = prm.replace(tip_mass=theta["tip_mass"], youngs_modulus=prm.youngs_modulus * theta["stiffness_scale"])
        s = jax.lax.scan(lambda s, a: (plant.step(p, s, a), None), plant.init(p), actions)[0]
        return jnp.sum(s.data.qvel ** 2) + 1e3 * jnp.sum(s.data.qpos ** 2)

    theta = dict(tip_mass=jnp.asarray(0.1), stiffness_scale=jnp.asarray(1.0))
    v_r, g_r = jax.jit(autodiff.value_and_grad(loss, "reverse"))(theta, actions)
    v_f, g_f = jax.jit(autodiff.value_and_grad(loss, "forward"))(theta, actions)
    assert float(v_f) == pytest.approx(float(v_r), rel=1e-13)
    for k in theta:
        assert abs(float(g_r[k])) > 1e-8
        np.testing.assert_allclose(float(g_f[k]), float(g_r[k]), rtol=1e-10)


def test_cli_choices_are_the_librarys():
    """The parsers offer exactly the library's choices."""
    from flexjax.bench import config as bench
    from flexjax.cli import main as cli

    def choices(command, option):
        parser = cli.build_parser(load=command)
        sub = next(a for a in parser._actions if a.dest == "command").choices[command]
        return tuple(next(a for a in sub._actions if option in a.option_strings).choices)

    assert choices("tune", "--gradient") == tn.GRADIENTS
    assert choices("bench", "--grad-mode") == bench.GRAD_MODES == autodiff.AD_MODES
    assert choices("identify", "--ad-mode") == autodiff.AD_CHOICES
    from flexjax.plants import chain_dynamics

    assert choices("bench", "--chain-sums") == bench.CHAIN_SUMS == chain_dynamics.SMALL_SUMS


def test_auto_mode_is_forward_on_an_accelerator_for_few_params_else_reverse(monkeypatch):
    assert autodiff.resolve_mode("auto", X) == "reverse"  # this CPU
    for mode in autodiff.AD_MODES:
        assert autodiff.resolve_mode(mode, X) == mode
    with pytest.raises(ValueError, match="mode"):
        autodiff.resolve_mode("both", X)
    monkeypatch.setattr(jax, "default_backend", lambda: "gpu")
    assert autodiff.resolve_mode("auto", X) == "forward"  # 4 scalars
    many = {"w": jnp.zeros(autodiff.FORWARD_MAX_PARAMS + 1)}
    assert autodiff.resolve_mode("auto", many) == "reverse"
    # "auto" takes the path it resolves to: forward here (a custom_vjp is refused), the same value and gradient
    with pytest.raises(TypeError, match="custom_vjp"):
        autodiff.value_and_grad(_through_custom_vjp, "auto")(X)
    value_a, grad_a = jax.jit(autodiff.value_and_grad(_f, "auto"))(X, A)
    value_r, grad_r = autodiff.value_and_grad(_f, "reverse")(X, A)
    assert float(value_a) == pytest.approx(float(value_r), rel=1e-15)
    for k in X:
        np.testing.assert_allclose(np.asarray(grad_a[k]), np.asarray(grad_r[k]), rtol=1e-13)


def test_tuners_through_a_custom_vjp_ask_for_reverse_mode(monkeypatch):
    """On a GPU ``tune``'s default "auto" would pick forward mode for the LQR tuner's two weights,
    which cannot go through the Riccati solver's custom_vjp: tune_lqr must say "reverse"."""
    from flexjax.fit import lqr

    seen = {}
    monkeypatch.setattr(lqr, "tune", lambda *a, **kw: seen.update(kw))
    tn.tune_lqr(tn.LQRTuneConfig(), steps=1, progress=None)
    assert seen["ad_mode"] == "reverse"
