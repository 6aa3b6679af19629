"""rollout_in_chunks against one unchunked rollout (a cheap linear plant)."""

import jax.numpy as jnp
import numpy as np
import pytest

from flexjax.rollout import rollout, rollout_in_chunks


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
