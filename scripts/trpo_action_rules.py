"""A TRPO policy's final tip error under three action rules, on the nominal eval arm.

    python scripts/trpo_action_rules.py POLICY [SEED]

POLICY: a training folder, checkpoint or policy.npz of `flexjax train --algo trpo` on the reach
env. Rules: ``clip_mean`` (the deterministic action `flexjax eval` uses), ``sampled`` (the
training-time action, clip(mean + std * noise)) and ``expected_clip`` (E[clip(mean + std * noise)],
what the servo sees on average when it low-passes a sampled position target). 32 episodes, one
set of targets for all three. Why: on 2026-12-21 an H100-trained TRPO R14 policy ended 0.46 m
from its targets deterministically but 0.27-0.31 m sampled in training (docs/train.md).
"""
import json
import sys

import jax, jax.numpy as jnp, numpy as np
from jax.scipy.stats import norm as N
from flexjax import evaluate as ev
from flexjax.agents import networks as nets

snap, meta = ev.load_policy(sys.argv[1])
env = ev.make_eval_env(meta)
keys = jax.random.split(jax.random.PRNGKey(int(sys.argv[2]) if len(sys.argv) > 2 else 0), 32)
log_std = snap.params["log_std"]
print("std", np.exp(np.asarray(log_std)))


def mean_of(obs):
    x = nets.normalise(snap.normaliser, obs, snap.obs_clip)
    return nets.mlp_apply(snap.params["layers"], x, snap.activation)[..., : snap.action_size]


def expected_clip(m, s):
    a, b = (-1 - m) / s, (1 - m) / s
    return m * (N.cdf(b) - N.cdf(a)) + s * (N.pdf(a) - N.pdf(b)) - N.cdf(a) + (1 - N.cdf(b))


def run(rule):
    def episode(key):
        k0, k1 = jax.random.split(key)
        st = env.reset(k0)

        def body(c, k):
            s = c
            m = mean_of(s.obs)
            sd = jnp.exp(log_std)
            if rule == "clip_mean":
                a = jnp.clip(m, -1, 1)
            elif rule == "sampled":
                a = jnp.clip(m + sd * jax.random.normal(k, m.shape), -1, 1)
            else:
                a = expected_clip(m, sd)
            s = env.step(s, a)
            y = env.plant.observe(s.info["params"], s.pipeline_state.arm)
            return s, (y["tip"], s.reward, a)

        _, (tip, r, a) = jax.lax.scan(body, st, jax.random.split(k1, int(env.config.episode_length)))
        err = jnp.linalg.norm(tip[-1] - st.pipeline_state.target)
        return err, r.sum(), jnp.abs(a).mean(), jnp.mean(jnp.abs(a) >= 0.999)

    e, r, am, sat = jax.jit(jax.vmap(episode))(keys)
    return dict(final_tip=float(e.mean()), median=float(jnp.median(e)), ret=float(r.mean()),
                mean_abs_action=float(am.mean()), saturated=float(sat.mean()))


out = {rule: run(rule) for rule in ("clip_mean", "sampled", "expected_clip")}
print(json.dumps(out, indent=1))
