"""rollout_in_chunks against one unchunked rollout; adjoint="remat" and its minimal state; the adjoints' gradients (cheap plants)."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from flexjax.plants.adjoint import checkpoint_body
from flexjax.plants.rollout import rollout, rollout_in_chunks


class _Oscillator:
    """x'' = -w^2 x - c x' + u, explicit Euler; state [x, v, t]."""

    action_size = 1

    def step(self, params, state, action):
        x, v, t = state
        a = -params["w2"] * x - params["c"] * v + action[0]
        return jnp.stack([x + 0.01 * v, v + 0.01 * a, t + 0.01])

    def observe(self, params, state):
        return {"x": state[0], "v": state[1], "time": state[2]}


def test_chunks_give_the_same_observations_as_one_rollout():
    plant, params = _Oscillator(), {"w2": jnp.asarray(40.0), "c": jnp.asarray(0.3)}
    state = jnp.array([0.2, 0.0, 0.0])
    actions = jnp.asarray(np.random.default_rng(0).normal(size=(31, 1)))
    _, want = rollout(plant, params, state, actions)
    calls = []
    got = rollout_in_chunks(plant, params, state, actions, chunk_steps=7, on_compiled=lambda: calls.append("compiled"),
                            on_chunk=lambda done, total: calls.append((done, total)))
    # 31 steps -> 5 chunks of 7 (the last padded by 4, its extra observations dropped)
    assert calls == ["compiled", (7, 31), (14, 31), (21, 31), (28, 31), (31, 31)]
    for k in want:
        assert got[k].shape == (31,)
        np.testing.assert_allclose(got[k], np.asarray(want[k]), rtol=1e-12, atol=1e-15)
    # max_chunks caps the number of pieces; one chunk is a plain rollout
    capped = []
    rollout_in_chunks(plant, params, state, actions, chunk_steps=2, max_chunks=3, on_chunk=lambda d, t: capped.append(d))
    assert capped == [11, 22, 31]
    np.testing.assert_allclose(rollout_in_chunks(plant, params, state, actions, chunk_steps=100)["x"], want["x"])
    with pytest.raises(ValueError, match="chunk_steps"):
        rollout_in_chunks(plant, params, state, actions, chunk_steps=0)


class _OscillatorWithCache(_Oscillator):
    """The oscillator with a derived field in its state (as mjx.Data has): state [x, v, t, x^2].

    ``minimal_state`` drops the derived field; ``restore_state`` puts back a
    stale placeholder, which step and observe never read.
    """

    def step(self, params, state, action):
        nxt = super().step(params, state[:3], action)
        return jnp.concatenate([nxt, nxt[:1] ** 2])

    def minimal_state(self, state):
        return state[:3]

    def restore_state(self, params, minimal):
        return jnp.concatenate([minimal, jnp.full(1, -1.0)])


def test_remat_step_saves_only_the_minimal_state_and_keeps_the_gradient(saved_bytes_per_step):
    plant, T = _OscillatorWithCache(), 40
    state = jnp.array([0.2, 0.0, 0.0, 0.04])
    actions = jnp.asarray(np.random.default_rng(1).normal(size=(T, 1)))

    def loss(w2, remat):
        params = {"w2": w2, "c": jnp.asarray(0.3)}
        final, ys = rollout(plant, params, state, actions, adjoint=remat)
        return jnp.sum(ys["x"]) + final[3]  # linear in ys: the loss itself saves nothing

    for remat in ("remat", "full"):
        assert np.isfinite(float(loss(jnp.asarray(40.0), remat)))
    g_none = jax.grad(loss)(jnp.asarray(40.0), "full")
    g_step = jax.grad(loss)(jnp.asarray(40.0), "remat")
    np.testing.assert_allclose(g_step, g_none, rtol=1e-12)
    np.testing.assert_allclose(loss(jnp.asarray(40.0), "remat"), loss(jnp.asarray(40.0), "full"), rtol=1e-14)
    # per step: the 3-number minimal state and the action (float64), not the 4-number state
    per_step = saved_bytes_per_step(lambda w: loss(w, "remat"), jnp.asarray(40.0), T)
    assert per_step == (3 + 1) * 8, per_step


def test_every_adjoint_gives_the_finite_difference_gradient_and_truncation_is_biased():
    """full, remat, forward and truncated with window = T agree with central differences; shorter
    windows give a different (biased) gradient, as documented."""
    from flexjax.fit.autodiff import value_and_grad
    from flexjax.plants.adjoint import ForwardAdjoint, TruncatedAdjoint, as_adjoint

    plant, T = _OscillatorWithCache(), 40
    state = jnp.array([0.2, 0.0, 0.0, 0.04])
    actions = jnp.asarray(np.random.default_rng(2).normal(size=(T, 1)))

    def loss_with(adjoint):
        def loss(w2):
            _, ys = rollout(plant, {"w2": w2, "c": jnp.asarray(0.3)}, state, actions, adjoint=adjoint)
            return jnp.sum(ys["x"] ** 2)
        return loss

    w, h = 40.0, 1e-5
    fd = (loss_with("full")(jnp.asarray(w + h)) - loss_with("full")(jnp.asarray(w - h))) / (2 * h)
    for adjoint in ("full", "remat", ForwardAdjoint(), TruncatedAdjoint(T)):
        value, grad = value_and_grad(loss_with(adjoint), as_adjoint(adjoint))(jnp.asarray(w))
        np.testing.assert_allclose(float(grad), float(fd), rtol=1e-6, err_msg=str(adjoint))
    _, biased = jax.value_and_grad(loss_with(TruncatedAdjoint(4)))(jnp.asarray(w))
    assert abs(float(biased) - float(fd)) > 1e-3 * abs(float(fd))
    with pytest.raises(ValueError, match="window"):
        rollout(plant, {"w2": jnp.asarray(w), "c": jnp.asarray(0.3)}, state, actions, adjoint=TruncatedAdjoint(7))
    with pytest.raises(ValueError, match="adjoint"):
        as_adjoint("step")


def test_checkpoint_body_reaches_the_plant_state_inside_a_tuple_carry():
    plant, params = _OscillatorWithCache(), {"w2": jnp.asarray(40.0), "c": jnp.asarray(0.3)}

    def body(carry, a):  # (plant state, a running sum) as a controller loop carries
        s, total = carry
        return (plant.step(params, s, a), total + s[0]), s[0]

    ck = checkpoint_body(plant, params, body, state_index=0)
    carry = (jnp.array([0.2, 0.1, 0.0, 0.04]), jnp.asarray(0.0))
    actions = jnp.ones((5, 1))
    want = jax.lax.scan(body, carry, actions)
    got = jax.lax.scan(ck, carry, actions)
    for w, g in zip(jax.tree_util.tree_leaves(want), jax.tree_util.tree_leaves(got)):
        np.testing.assert_array_equal(np.asarray(g), np.asarray(w))
