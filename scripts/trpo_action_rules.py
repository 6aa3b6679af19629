"""A TRPO policy's final tip error under three action rules, on the nominal eval arm.

    python scripts/trpo_action_rules.py POLICY [SEED [EPISODES]]

POLICY: a training folder, checkpoint or policy.npz of `flexjax train --algo trpo` on the reach
env. Rules: ``clip_mean`` (the deterministic action `flexjax eval` uses), ``sampled`` (the
training-time action, clip(mean + std * noise)) and ``expected_clip`` (E[clip(mean + std * noise)],
what the servo sees on average when it low-passes a sampled position target). EPISODES (default 32) episodes,
one set of targets for all three. Why: on 2026-12-21 an H100-trained TRPO R14 policy ended 0.46 m
from its targets deterministically but 0.27-0.31 m sampled in training (docs/train.md).
"""
import json
import sys

import jax
import jax.numpy as jnp
import numpy as np

from flexjax.rl import evaluate as ev
from flexjax.rl.agents import networks as nets


def final_tip_errors(env, snap, rule: str, keys) -> dict:
    """Mean / median final tip error, return and action statistics of one rule over the episodes."""
    def episode(key):
        k0, k1 = jax.random.split(key)
        start = env.reset(k0)

        def body(s, k):
            if rule == "clip_mean":
                a = nets.deterministic_action(snap, s.obs)
            elif rule == "expected_clip":
                a = nets.deterministic_action(nets.with_action_rule(snap, "expected"), s.obs)
            else:  # the training-time rule (flexjax.rl.agents.trpo's rollout)
                a = nets.sampled_action(snap, s.obs, k)
            s = env.step(s, a)
            y = env.plant.observe(s.info["params"], s.pipeline_state.arm)
            return s, (y["tip"], s.reward, a)

        _, (tip, r, a) = jax.lax.scan(body, start, jax.random.split(k1, int(env.config.episode_length)))
        return jnp.linalg.norm(tip[-1] - start.pipeline_state.target), r.sum(), jnp.abs(a).mean(), \
            jnp.mean(jnp.abs(a) >= 0.999)

    err, ret, mean_abs, sat = jax.jit(jax.vmap(episode))(keys)
    return dict(final_tip=float(err.mean()), median=float(jnp.median(err)), ret=float(ret.mean()),
                mean_abs_action=float(mean_abs.mean()), saturated=float(sat.mean()))


def main():
    snap, meta = ev.load_policy(sys.argv[1])
    env = ev.make_eval_env(meta)
    keys = jax.random.split(jax.random.PRNGKey(int(sys.argv[2]) if len(sys.argv) > 2 else 0),
                            int(sys.argv[3]) if len(sys.argv) > 3 else 32)
    out = {"std": np.exp(np.asarray(snap.params["log_std"])).tolist()}
    out.update({rule: final_tip_errors(env, snap, rule, keys) for rule in ("clip_mean", "sampled", "expected_clip")})
    print(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()
