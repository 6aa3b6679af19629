"""Reproducer of the XLA:CPU deadlock of docs/design.md, "the XLA:CPU scheduler off" (jax 0.10.2, 2-core CPU).

    XLA_FLAGS=--xla_cpu_enable_concurrency_optimized_scheduler=true python3 scripts/xla_cpu_hang_repro.py 64 0 4

Arguments: batch, donate (0/1), segments per link. With the scheduler flag set to true (flexjax
sets it to false on import) the first run hung after "compiled" in 6 of 6 tries at batch 64 with
4 fitted segments; with it false, 5 of 5 finished.
"""
import sys
import time
import jax, jax.numpy as jnp
from flexjax.model.params import sasaki_two_link
from flexjax.plants.mjx_arm import ArmPlant
from flexjax.plants.rollout import rollout
batch, donate, seg = int(sys.argv[1]), sys.argv[2] == "1", int(sys.argv[3])
spec, prm = sasaki_two_link(segments=seg, spring_layout="fitted" if seg in (4, 5) else "uniform")
plant = ArmPlant(spec, prm, action_mode="target")
p = jax.tree_util.tree_map(lambda x: jnp.asarray(x, jnp.float32), prm)
s0 = plant.init(p)
states = jax.tree_util.tree_map(lambda x: jnp.broadcast_to(x, (batch,) + x.shape).copy(), s0)
a = jnp.full((batch, 20, 3), 0.1, jnp.float32)
fn = jax.jit(jax.vmap(lambda s, a: rollout(plant, p, s, a, observe=False)), donate_argnums=(0,) if donate else ())
c = fn.lower(states, a).compile(); print("compiled", flush=True)
for i in range(3):
    t = time.time(); out = c(states, a); jax.block_until_ready(out); print(i, time.time() - t, flush=True)
    if donate: states = out[0]
