"""Quick device probe: MJX arm throughput, shared vs per-env params (prints a table)."""
import json, os, time
import jax, jax.numpy as jnp, numpy as np
from flexjax.model import params as P
from flexjax.plants.mjx_arm import ArmPlant
from flexjax.plants.rollout import rollout

out = {}
print("devices", jax.devices(), jax.__version__, flush=True)
seg = int(os.environ.get("SEG", "5"))
spec, prm = P.sasaki_two_link(segments=seg)
plant = ArmPlant(spec, prm, action_mode="target")
print("substeps", plant.substeps, "nv", plant.mj_model.nv, flush=True)
steps = 50
for B in [int(b) for b in os.environ.get("BATCHES", "1024,4096,16384").split(",")]:
    for per_env in (False, True):
        pb = jax.tree_util.tree_map(lambda x: jnp.broadcast_to(jnp.asarray(x, jnp.float32), (B,) + np.shape(x)), prm) if per_env else prm
        def run(p, a):
            s0 = jax.vmap(lambda _: plant.init(prm))(jnp.arange(B))
            f = lambda pp, s, aa: rollout(plant, pp, s, aa, observe=False)[0].data.qpos
            return jax.vmap(f, in_axes=(0 if per_env else None, 0, 0))(p, s0, a)
        acts = jnp.zeros((B, steps, 3), jnp.float32) + 0.1
        t = time.time(); c = jax.jit(run).lower(pb, acts).compile(); tc = time.time() - t
        r = c(pb, acts); r.block_until_ready()
        t = time.time(); r = c(pb, acts); r.block_until_ready(); tr = time.time() - t
        sps = B * steps / tr
        print(f"B={B:6d} per_env={per_env!s:5} compile {tc:6.1f}s run {tr:7.3f}s  control steps/s {sps:12.0f} finite {bool(jnp.all(jnp.isfinite(r)))}", flush=True)
        out[f"{B}_{per_env}"] = dict(compile=tc, run=tr, sps=sps)
# C MuJoCo on all cores
import mujoco
from mujoco import rollout as mjr
m = plant.mj_model; nthread = os.cpu_count()
B = 256; nstep = steps * plant.substeps
d = [mujoco.MjData(m) for _ in range(nthread)]
state0 = np.zeros((B, mujoco.mj_stateSize(m, mujoco.mjtState.mjSTATE_FULLPHYSICS)))
ctrl = np.zeros((B, nstep, m.nu)) + 1.0
try:
    with mjr.Rollout(nthread=nthread) as r:
        r.rollout([m] * B, d, state0, ctrl)
        t = time.time(); r.rollout([m] * B, d, state0, ctrl); tr = time.time() - t
    print(f"C MuJoCo {nthread} threads B={B}: control steps/s {B*steps/tr:.0f}", flush=True)
    out["c"] = B * steps / tr
except Exception as e:
    print("C rollout failed", repr(e))
json.dump(out, open(os.path.join(os.environ.get("OUT", "/tmp"), "probe.json"), "w"))
