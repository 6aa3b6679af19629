"""Where does the GPU compile of the MJX arm's rollout go? XLA flag variants, each in a fresh process.

    python3 scripts/gpu_compile_probe.py --segments 4 --spring-layout fitted --batch 4096 --steps 20 \
        --out compile_probe.json

For each variant of ``XLA_FLAGS`` (default; autotuning off; Triton GEMMs off; both), a fresh
process with no persistent compilation cache times ``jit(vmap(rollout)).lower()`` and
``.compile()`` of ``--steps`` control steps at ``--batch`` envs, then the compiled program's run
time (median of 3) and whether every state stayed finite. A flag that cuts the compile but slows
the run shows here as both numbers. Prints a table, writes JSON.
"""
import argparse
import json
import os
import statistics
import subprocess
import sys
import time

VARIANTS = {
    "default": "",
    "autotune0": "--xla_gpu_autotune_level=0",
    "no_triton_gemm": "--xla_gpu_enable_triton_gemm=false",
    "autotune0_no_triton_gemm": "--xla_gpu_autotune_level=0 --xla_gpu_enable_triton_gemm=false",
}


def probe(segments: int, spring_layout: str, batch: int, steps: int) -> dict:
    """One measurement, in this process (XLA_FLAGS already set by the parent)."""
    import jax
    import jax.numpy as jnp
    import numpy as np

    from flexjax.bench.bench import servo_step_inputs
    from flexjax.model.params import sasaki_two_link
    from flexjax.plants.mjx_arm import ArmPlant
    from flexjax.plants.rollout import rollout

    spec, prm = sasaki_two_link(segments=segments, spring_layout=spring_layout)
    plant = ArmPlant(spec, prm, action_mode="target")
    p = jax.tree_util.tree_map(lambda x: jnp.asarray(x, jnp.float32), prm)
    states, actions = servo_step_inputs(plant.init(p), batch, steps, plant.action_size, jax.random.PRNGKey(0),
                                        jnp.float32)
    fn = jax.jit(jax.vmap(lambda s, a: rollout(plant, p, s, a)))
    t0 = time.perf_counter()
    lowered = fn.lower(states, actions)
    t1 = time.perf_counter()
    compiled = lowered.compile()
    t2 = time.perf_counter()
    runs = []
    for _ in range(4):
        t = time.perf_counter()
        _, ys = compiled(states, actions)
        jax.block_until_ready(ys)
        runs.append(time.perf_counter() - t)
    run_s = statistics.median(runs[1:])
    return {
        "device": jax.devices()[0].device_kind, "jax": jax.__version__, "substeps": plant.substeps,
        "trace_lower_s": t1 - t0, "compile_s": t2 - t1, "run_s": run_s,
        "control_steps_per_s": batch * steps / run_s,
        "finite": bool(np.isfinite(np.asarray(ys["strain"])).all()),
    }


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--segments", type=int, default=4)
    ap.add_argument("--spring-layout", default="fitted")
    ap.add_argument("--batch", type=int, default=4096)
    ap.add_argument("--steps", type=int, default=20)
    ap.add_argument("--variants", default=",".join(VARIANTS), help=f"comma-separated, of {list(VARIANTS)}")
    ap.add_argument("--out", default="out/compile_probe.json")
    ap.add_argument("--child", action="store_true", help=argparse.SUPPRESS)
    a = ap.parse_args()
    if a.child:
        print(json.dumps(probe(a.segments, a.spring_layout, a.batch, a.steps)))
        return
    names = a.variants.split(",")
    for n in names:
        if n not in VARIANTS:
            raise SystemExit(f"--variants: unknown variant {n!r}; allowed: {list(VARIANTS)}")
    rows = []
    print(f"{a.segments} segments ({a.spring_layout}), batch {a.batch}, {a.steps} control steps; no persistent cache")
    print(f"{'variant':>26} {'trace+lower s':>14} {'compile s':>10} {'run s':>8} {'ctrl steps/s':>13} finite")
    for n in names:
        env = {k: v for k, v in os.environ.items() if k != "JAX_COMPILATION_CACHE_DIR"}
        env["XLA_FLAGS"] = (env.get("XLA_FLAGS", "") + " " + VARIANTS[n]).strip()
        cmd = [sys.executable, __file__, "--child", "--segments", str(a.segments), "--spring-layout",
               a.spring_layout, "--batch", str(a.batch), "--steps", str(a.steps)]
        t0 = time.perf_counter()
        proc = subprocess.run(cmd, env=env, capture_output=True, text=True, check=False)
        row = {"variant": n, "xla_flags": VARIANTS[n], "process_wall_s": time.perf_counter() - t0}
        if proc.returncode != 0:
            row["error"] = proc.stderr[-2000:]
            print(f"{n:>26} failed (rc {proc.returncode}): {proc.stderr.strip().splitlines()[-1:]}")
        else:
            row.update(json.loads(proc.stdout.strip().splitlines()[-1]))
            print(f"{n:>26} {row['trace_lower_s']:>14.1f} {row['compile_s']:>10.1f} {row['run_s']:>8.3f} "
                  f"{row['control_steps_per_s']:>13.3g} {row['finite']}")
        rows.append(row)
    from flexjax._util import io

    io.write_json(a.out, {"segments": a.segments, "spring_layout": a.spring_layout, "batch": a.batch,
                          "steps": a.steps, "rows": rows})
    print(f"wrote {a.out}")


if __name__ == "__main__":
    main()
