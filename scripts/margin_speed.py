"""Physics and forward-mode gradient time at several physics-step margins, side by side in one
process (round-robin timed runs, so drifting host load hits every margin alike; docs/design.md, "the step margin").

    python scripts/margin_speed.py --margins 0.5,0.7,0.85 --batch 64 --steps 100 --grad-batch 8 --out speed.json
"""

from __future__ import annotations

import argparse
import time

import jax
import jax.numpy as jnp
import numpy as np

from flexjax.fit import autodiff
from flexjax._util import io
from flexjax.bench.bench import servo_step_inputs, strain_cost
from flexjax.model.params import sasaki_two_link
from flexjax.plants.mjx_arm import ArmPlant
from flexjax.plants.rollout import rollout
from flexjax._util.xla_flags import compiler_options


def programs(margin: float, batch: int, grad_batch: int, steps: int):
    """``(substeps, physics(), gradient())``, both compiled and blocking."""
    spec, prm = sasaki_two_link(segments=4, spring_layout="fitted")
    plant = ArmPlant(spec, prm, action_mode="target", dynamics="chain", margin=margin)
    p0 = jax.tree_util.tree_map(lambda x: jnp.asarray(x, jnp.result_type(float)), prm)
    key = jax.random.PRNGKey(1)
    s_phys, a_phys = servo_step_inputs(plant.init(p0), batch, steps, plant.action_size, key, jnp.result_type(float))
    s_grad, a_grad = servo_step_inputs(plant.init(p0), grad_batch, steps, plant.action_size, key,
                                       jnp.result_type(float))
    theta = {"servo_kp": p0.servo_kp, "servo_kd": p0.servo_kd}

    # the physics section's compiler options (CPU: fusion off for the chain step, docs/design.md, "CPU fusion off for MJX"); the
    # gradient as the grad section compiles it (XLA's defaults)
    physics = jax.jit(jax.vmap(lambda s, a: rollout(plant, p0, s, a)), compiler_options=compiler_options(plant))

    def cost(th):
        p = p0.replace(**th)
        ys = jax.vmap(lambda s, a: rollout(plant, p, s, a)[1])(s_grad, a_grad)
        return jnp.mean(jax.vmap(strain_cost, in_axes=(0, None))(ys["strain"], plant.control_dt))

    grad = jax.jit(autodiff.value_and_grad(cost, "forward"))
    jax.block_until_ready(physics(s_phys, a_phys))
    jax.block_until_ready(grad(theta))
    return (plant.substeps, lambda: jax.block_until_ready(physics(s_phys, a_phys)),
            lambda: jax.block_until_ready(grad(theta)))


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--margins", default="0.5,0.7,0.85")
    ap.add_argument("--batch", type=int, default=64)
    ap.add_argument("--grad-batch", type=int, default=8)
    ap.add_argument("--steps", type=int, default=100)
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--out", default=None)
    args = ap.parse_args()
    margins = [float(x) for x in args.margins.split(",")]
    progs = {}
    for m in margins:
        t0 = time.perf_counter()
        progs[m] = programs(m, args.batch, args.grad_batch, args.steps)
        print(f"margin {m}: {progs[m][0]} substeps, compiled + first runs in {time.perf_counter() - t0:.1f} s", flush=True)
    times = {m: {"physics": [], "grad": []} for m in margins}
    for _ in range(args.rounds):
        for m in margins:
            for name, fn in (("physics", progs[m][1]), ("grad", progs[m][2])):
                t0 = time.perf_counter()
                fn()
                times[m][name].append(time.perf_counter() - t0)
    base = margins[0]
    rows = []
    for m in margins:
        row = {"margin": m, "substeps": progs[m][0], **{f"{k}_times_s": v for k, v in times[m].items()},
               **{f"{k}_median_s": float(np.median(v)) for k, v in times[m].items()}}
        for k in ("physics", "grad"):
            row[f"{k}_speedup_vs_{base}"] = float(np.median(times[base][k]) / np.median(times[m][k]))
        rows.append(row)
        print(f"margin {m}: {row['substeps']:>2} substeps | physics {row['physics_median_s'] * 1e3:.1f} ms "
              f"(x{row[f'physics_speedup_vs_{base}']:.2f}) | gradient {row['grad_median_s']:.3f} s "
              f"(x{row[f'grad_speedup_vs_{base}']:.2f}) | substep ratio x{progs[base][0] / row['substeps']:.2f}")
    if args.out:
        io.write_json(args.out, {"device": jax.devices()[0].device_kind, "batch": args.batch,
                                 "grad_batch": args.grad_batch, "steps": args.steps, "rows": rows})


if __name__ == "__main__":
    main()
