"""Where one MJX substep of the arm spends its time: cumulative pipeline prefixes, batched.

    SEG=5 BATCH=16384 [LAYOUT=fitted] python3 scripts/gpu_stage_profile.py   # table + $OUT/stages_seg5_uniform.json

Each row times ``REPS`` passes of a prefix of mjx.step's pipeline (kinematics, com_pos, crb,
factor_m, com_vel, passive, rne, actuation, acceleration/solve_m, euler) inside one scan, so a
row minus the row above is that stage's cost. Also: the full step with dense vs sparse mass
matrix, and a lone batched Cholesky of the mass matrix.
"""
import json
import os
import time

import jax
import jax.numpy as jnp
import mujoco
from mujoco import mjx
from mujoco.mjx._src import forward as F
from mujoco.mjx._src import passive as PS
from mujoco.mjx._src import smooth as S

from flexjax.model import params as P
from flexjax.plants.mjx_arm import ArmPlant

# the plant's products run at full float32 precision (flexjax/_util/precision.py); time the same here
jax.config.update("jax_default_matmul_precision", "highest")

seg = int(os.environ.get("SEG", "5"))
B = int(os.environ.get("BATCH", "16384"))
REPS = int(os.environ.get("REPS", "22"))
layout = os.environ.get("LAYOUT", "uniform")
spec, prm = P.sasaki_two_link(segments=seg, spring_layout=layout)
plant = ArmPlant(spec, prm, action_mode="torque")


# mjx.forward's pipeline for this model (no constraints, sensors off), in order
STAGES = (
    ("kinematics", S.kinematics), ("com_pos", S.com_pos), ("crb", S.crb), ("factor_m", S.factor_m),
    ("transmission", S.transmission), ("com_vel", S.com_vel), ("passive", PS.passive), ("rne", S.rne),
    ("actuation", F.fwd_actuation), ("acceleration", F.fwd_acceleration),
)


def prefix(n):
    """The first ``n + 1`` stages as one function."""
    def f(m, d):
        for _, stage in STAGES[: n + 1]:
            d = stage(m, d)
        return d
    return f


def timed(fn, m, d):
    def body(d, _):
        out = fn(m, d)
        # feed a little back so nothing is loop-invariant
        # (every stage's outputs reach the carry, so none is dead code)
        leaves = [x for x in jax.tree_util.tree_leaves(out) if jnp.issubdtype(x.dtype, jnp.floating)]
        total = sum(jnp.sum(x) for x in leaves)
        return d.replace(qpos=d.qpos + 1e-9 * jnp.tanh(total), qvel=out.qvel), None
    run = jax.jit(jax.vmap(lambda d: jax.lax.scan(body, d, None, length=REPS)[0]))
    t = time.perf_counter(); c = run.lower(d).compile(); tc = time.perf_counter() - t
    jax.block_until_ready(c(d))
    t = time.perf_counter(); jax.block_until_ready(c(d)); tr = time.perf_counter() - t
    return tc, tr / REPS


def main():
    print("device", jax.devices()[0].device_kind, "jax", jax.__version__, "seg", seg, "batch", B,
          "nv", plant.mj_model.nv, flush=True)
    m = plant.model(prm)
    d0 = plant.init(prm).data
    d = jax.tree_util.tree_map(lambda x: jnp.broadcast_to(x, (B,) + x.shape), d0)
    d = d.replace(qvel=d.qvel + 0.01, ctrl=d.ctrl + 0.1)
    rows = []
    wanted = os.environ.get("STAGES")
    for i, (name, _) in enumerate(STAGES):
        if wanted and name not in wanted.split(","):
            continue
        tc, per = timed(prefix(i), m, d)
        rows.append(dict(stage=name, compile_s=tc, cumulative_ms=per * 1e3))
        print(f"  {name:14s} cumulative {per*1e3:8.3f} ms/pass (compile {tc:.1f} s)", flush=True)
    for label, jac in (("step dense", mujoco.mjtJacobian.mjJAC_DENSE), ("step sparse", mujoco.mjtJacobian.mjJAC_SPARSE)):
        mj = plant.mj_model
        old = mj.opt.jacobian
        mj.opt.jacobian = jac
        try:
            mm = mjx.put_model(mj)
            mm = mm.replace(opt=mm.opt.replace(disableflags=mm.opt.disableflags | mujoco.mjtDisableBit.mjDSBL_SENSOR))
            dd = jax.tree_util.tree_map(lambda x: jnp.broadcast_to(x, (B,) + x.shape), mjx.make_data(mm))
            dd = dd.replace(qvel=dd.qvel + 0.01)
            tc, per = timed(mjx.step, mm, dd)
            rows.append(dict(stage=label, compile_s=tc, cumulative_ms=per * 1e3))
            print(f"  {label:14s} {per*1e3:8.3f} ms/pass (compile {tc:.1f} s)", flush=True)
        except Exception as e:  # noqa: BLE001 - report and go on
            print(f"  {label}: {type(e).__name__}: {str(e)[:300]}", flush=True)
        finally:
            mj.opt.jacobian = old
    nv = plant.mj_model.nv
    a = jax.random.normal(jax.random.PRNGKey(0), (B, nv, nv))
    spd = a @ jnp.swapaxes(a, -1, -2) + nv * jnp.eye(nv)
    chol = jax.jit(lambda x: jnp.linalg.cholesky(x))
    jax.block_until_ready(chol(spd)); t = time.perf_counter(); jax.block_until_ready(chol(spd))
    tchol = time.perf_counter() - t
    rows.append(dict(stage="lone cholesky", cumulative_ms=tchol * 1e3))
    print(f"  lone batched cholesky {nv}x{nv}: {tchol*1e3:.3f} ms", flush=True)
    out = dict(device=jax.devices()[0].device_kind, jax=jax.__version__, segments=seg, spring_layout=layout, batch=B,
               nv=nv, rows=rows)
    with open(os.path.join(os.environ.get("OUT", "/tmp"), f"stages_seg{seg}_{layout}.json"), "w") as f:
        json.dump(out, f, indent=1)


if __name__ == "__main__":
    main()
