"""The benchmark gradient at larger physics-step margins against a fine step (docs/design.md, "the step margin").

The cost of ``flexjax bench --sections grad`` (servo steps to random held targets, mean over envs
of sum_t (1e6 strain)^2 dt, 4 fitted segments, chain step) and its forward-mode gradient w.r.t. the
six servo gains, in float64, at each margin and at a fine reference margin; prints the relative
errors and writes them as JSON. CPU: about 8 minutes for 4 envs x 1000 steps, the reference the most.

    python scripts/margin_gradient_accuracy.py --margins 0.5,0.7,0.85 --out margin_grad.json
"""

from __future__ import annotations

import argparse
import time

import jax
import jax.numpy as jnp
import numpy as np

jax.config.update("jax_enable_x64", True)

from flexjax.fit import autodiff  # noqa: E402
from flexjax._util import io
from flexjax.bench.bench import servo_step_inputs, strain_cost  # noqa: E402
from flexjax.model.params import sasaki_two_link  # noqa: E402
from flexjax.plants.mjx_arm import ArmPlant  # noqa: E402
from flexjax.plants.rollout import rollout  # noqa: E402


def run(margin: float, envs: int, steps: int) -> dict:
    spec, prm = sasaki_two_link(segments=4, spring_layout="fitted")
    plant = ArmPlant(spec, prm, action_mode="target", dynamics="chain", margin=margin)
    p0 = jax.tree_util.tree_map(lambda x: jnp.asarray(x, jnp.float64), prm)
    states, actions = servo_step_inputs(plant.init(p0), envs, steps, plant.action_size, jax.random.PRNGKey(1),
                                        jnp.float64)
    theta = {"servo_kp": p0.servo_kp, "servo_kd": p0.servo_kd}

    def trajectories(th):
        p = p0.replace(**th)
        return jax.vmap(lambda s, a: rollout(plant, p, s, a)[1])(states, actions)

    def cost(th):
        ys = trajectories(th)
        return jnp.mean(jax.vmap(strain_cost, in_axes=(0, None))(ys["strain"], plant.control_dt))

    t0 = time.perf_counter()
    value, grad = jax.jit(autodiff.value_and_grad(cost, "forward"))(theta)
    ys = jax.jit(trajectories)(theta)
    return {"margin": margin, "substeps": plant.substeps, "cost": float(value),
            "grad": {k: np.asarray(v) for k, v in grad.items()}, "strain": np.asarray(ys["strain"]),
            "tip": np.asarray(ys["tip"]), "wall_s": time.perf_counter() - t0}


def _rel_err_max(x: np.ndarray, ref: np.ndarray) -> float:
    """Largest per-entry |x / ref - 1|; an entry that is zero in both counts as exact."""
    diff = np.abs(x - ref)
    return float(np.max(np.divide(diff, np.abs(ref), out=np.where(diff == 0, 0.0, np.inf), where=ref != 0)))


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--margins", default="0.5,0.7,0.85")
    ap.add_argument("--reference-margin", type=float, default=0.125)
    ap.add_argument("--envs", type=int, default=4)
    ap.add_argument("--steps", type=int, default=1000, help="control steps (2 ms)")
    ap.add_argument("--out", default=None)
    args = ap.parse_args()
    ref = run(args.reference_margin, args.envs, args.steps)
    rows = []
    for m in (float(x) for x in args.margins.split(",")):
        r = run(m, args.envs, args.steps)
        rows.append({
            "margin": m, "substeps": r["substeps"], "cost_rel_err": (r["cost"] - ref["cost"]) / ref["cost"],
            "grad_rel_err_max": max(_rel_err_max(r["grad"][k], ref["grad"][k]) for k in r["grad"]),
            "strain_rms_dev_rel": float(np.sqrt(np.mean((r["strain"] - ref["strain"]) ** 2))
                                        / np.sqrt(np.mean(ref["strain"] ** 2))),
            "tip_max_dev_m": float(np.max(np.linalg.norm(r["tip"] - ref["tip"], axis=-1))),
        })
        print(f"margin {m}: {r['substeps']} substeps (reference {ref['substeps']}): cost {rows[-1]['cost_rel_err']:+.2e}, "
              f"gradient {100 * rows[-1]['grad_rel_err_max']:.2f} % max, strain {100 * rows[-1]['strain_rms_dev_rel']:.3f} % "
              f"RMS, tip {1e3 * rows[-1]['tip_max_dev_m']:.3f} mm max", flush=True)
    result = {"reference_margin": args.reference_margin, "reference_substeps": ref["substeps"],
              "reference_cost": ref["cost"], "reference_grad": {k: v.tolist() for k, v in ref["grad"].items()},
              "envs": args.envs, "steps": args.steps, "rows": rows}
    if args.out:
        io.write_json(args.out, result)


if __name__ == "__main__":
    main()
