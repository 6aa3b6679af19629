"""Multi-device code paths on a CPU with forced host devices (subprocesses)."""

import os
import pathlib
import subprocess
import sys
import textwrap

import pytest

ROOT = pathlib.Path(__file__).resolve().parent.parent


def _run(code: str, devices: int = 2, timeout: int = 600) -> str:
    # the compile cache: conftest's (JAX_COMPILATION_CACHE_DIR), else the project's
    env = dict(os.environ, XLA_FLAGS=f"--xla_force_host_platform_device_count={devices}", JAX_PLATFORMS="cpu")
    env.setdefault("JAX_COMPILATION_CACHE_DIR", str(ROOT / ".jax_cache"))
    out = subprocess.run([sys.executable, "-c", textwrap.dedent(code)], env=env, cwd=ROOT, capture_output=True,
                         text=True, timeout=timeout)
    assert out.returncode == 0, out.stderr[-3000:]
    return out.stdout


def test_sharded_mjx_batch_equals_c_mujoco():
    # The reference is C MuJoCo env by env rather than an unsharded run: one MJX compile instead of two.
    out = _run("""
        import jax, jax.numpy as jnp, mujoco, numpy as np
        jax.config.update("jax_enable_x64", True)
        from flexjax.model import params as P
        from flexjax.model.mjcf import build_model
        from flexjax._util.parallel import shard_batch
        from flexjax.plants.mjx_arm import ArmPlant
        from flexjax.plants.rollout import rollout_batch, stack_params
        assert jax.local_device_count() == 2
        spec, prm = P.abduljabbar_one_link(segments=1)
        plant = ArmPlant(spec, prm, action_mode="torque")
        plist = [prm.replace(tip_mass=np.asarray(m)) for m in (0.02, 0.05)]
        batch = stack_params(plist)
        states = jax.jit(jax.vmap(plant.init))(batch)  # one compile, not one per op (as in test_mjx_arm)
        acts = jnp.ones((2, 5, 1)) * 0.01
        run = jax.jit(lambda p, s, a: rollout_batch(plant, p, s, a)[0].data.qpos)
        sharded = run(*shard_batch((batch, states, acts)))
        assert len(sharded.sharding.device_set) == 2
        for b, p in enumerate(plist):
            m = build_model(spec, p, timestep=plant.physics_dt)
            d = mujoco.MjData(m)
            d.ctrl[:] = 0.01
            for _ in range(5 * plant.substeps):
                mujoco.mj_step(m, d)
            np.testing.assert_allclose(np.asarray(sharded[b]), d.qpos, rtol=1e-9, atol=1e-12)
        assert not np.allclose(sharded[0], sharded[1])
        print("ok", float(jnp.abs(sharded).max()))
    """)
    assert "ok" in out


def test_shard_batch_rejects_indivisible_batch():
    out = _run("""
        import jax.numpy as jnp
        from flexjax._util.parallel import shard_batch
        try:
            shard_batch(jnp.zeros((3, 2)))
        except ValueError as e:
            print("error:", e)
    """)
    assert "multiple of the 2 devices" in out


@pytest.mark.slow
def test_ppo_runs_data_parallel_on_two_devices():
    out = _run("""
        import jax
        from flexjax.rl.agents import ppo
        from flexjax.rl.envs.toy import PointMassReach
        assert jax.local_device_count() == 2
        cfg = ppo.preset("cpu_small")
        snap, metrics = ppo.train_ppo(PointMassReach(), cfg, num_timesteps=4000, seed=0)
        print("ok", metrics.get("eval/episode_reward"))
    """)
    assert "ok" in out
