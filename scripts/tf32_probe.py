"""Does the MJX arm survive a GPU's default (TF32) float32 matmuls? Checked on any backend.

    python3 scripts/tf32_probe.py --segments 4 --spring-layout fitted --batch 16 --steps 50 --out tf32.json

Four float32 runs of the same servo step to random targets (batch x steps control steps):
``exact`` (what flexjax does: products at "highest" precision), ``unguarded`` (the plant's
full-precision guard switched off: on a GPU, the hardware's default TF32 products; on a CPU the
same as exact), ``tf32`` (guard off, products rounded as TF32 by
:func:`flexjax._util.precision.emulated_tf32`: the GPU's behaviour reproduced on any backend) and
``tf32_guarded`` (the same rounding, guard on). Prints a table, writes JSON.
"""
import argparse
import time

import jax
import jax.numpy as jnp
import numpy as np

from flexjax._util import io, precision
from flexjax.bench.bench import servo_step_inputs
from flexjax.model.params import sasaki_two_link
from flexjax.plants.mjx_arm import ArmPlant
from flexjax.plants.rollout import rollout


def run(plant, params, batch, steps, mode):
    p = jax.tree_util.tree_map(lambda x: jnp.asarray(x, jnp.float32), params)
    states, actions = servo_step_inputs(plant.init(p), batch, steps, plant.action_size, jax.random.PRNGKey(0),
                                        jnp.float32)
    guard = precision.PHYSICS_MATMUL_PRECISION
    precision.PHYSICS_MATMUL_PRECISION = None if mode in ("tf32", "unguarded") else guard
    try:
        fn = jax.jit(jax.vmap(lambda s, a: rollout(plant, p, s, a)))  # a fresh jit: traced in this mode
        t0 = time.perf_counter()
        if mode in ("exact", "unguarded"):
            final, ys = fn(states, actions)
        else:
            with precision.emulated_tf32():
                final, ys = fn(states, actions)
        jax.block_until_ready(ys)
    finally:
        precision.PHYSICS_MATMUL_PRECISION = guard
    strain = np.asarray(ys["strain"]).reshape(batch, steps, -1)
    finite_env = np.isfinite(strain).all(axis=(1, 2))
    finite_step = np.isfinite(strain).all(axis=(0, 2))
    return {
        "mode": mode, "finite_envs": int(finite_env.sum()), "batch": batch,
        "first_nonfinite_step": None if finite_step.all() else int(np.argmin(finite_step)),
        "max_abs_strain": float(np.nanmax(np.abs(strain))), "strain": strain,
        "wall_s": time.perf_counter() - t0,
    }


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--segments", type=int, default=4)
    ap.add_argument("--spring-layout", default="fitted")
    ap.add_argument("--batch", type=int, default=16)
    ap.add_argument("--steps", type=int, default=50)
    ap.add_argument("--out", default="out/tf32_probe.json")
    a = ap.parse_args()
    spec, prm = sasaki_two_link(segments=a.segments, spring_layout=a.spring_layout)
    plant = ArmPlant(spec, prm, action_mode="target")
    rows = [run(plant, prm, a.batch, a.steps, m) for m in ("exact", "unguarded", "tf32", "tf32_guarded")]
    ref = rows[0]["strain"]
    print(f"{a.segments} segments ({a.spring_layout}), batch {a.batch}, {a.steps} control steps, "
          f"device {jax.devices()[0].device_kind}")
    print(f"{'mode':>13} {'finite envs':>12} {'first NaN step':>15} {'max|strain|':>12} {'max|diff| vs exact':>19}")
    for r in rows:
        with np.errstate(invalid="ignore"):
            r["max_abs_diff_vs_exact"] = float(np.nanmax(np.abs(r.pop("strain") - ref)))
        print(f"{r['mode']:>13} {r['finite_envs']:>5} / {r['batch']:<5} {str(r['first_nonfinite_step']):>15} "
              f"{r['max_abs_strain']:>12.3g} {r['max_abs_diff_vs_exact']:>19.3g}")
    io.write_json(a.out, {"segments": a.segments, "spring_layout": a.spring_layout, "steps": a.steps,
                                 "device": jax.devices()[0].device_kind, "jax": jax.__version__, "rows": rows})
    print(f"wrote {a.out}")


if __name__ == "__main__":
    main()
