"""How many GPU kernels one chain-dynamics control step launches, and what one substep costs.

    SEG=4 LAYOUT=fitted BATCH=4096 python3 scripts/gpu_kernel_count.py   # table + $OUT/kernels_chain.json
    CHAIN_SUMS=unrolled ... python3 scripts/gpu_kernel_count.py              # $OUT/kernels_chain_unrolled.json

Why: the chain step is straight-line elementwise code, yet a substep of the 4-fitted-segment
arm took ~0.3 ms at batch 4096 on an H200 (docs/design.md, "the chain step"), which is launch-bound
territory. The compiled program's fusions per substep tell whether fewer, larger kernels are
the next lever for the step and its gradient. Writes the optimised HLO next to the JSON.
"""
import json
import os
import re
import time

import jax
import jax.numpy as jnp

from flexjax.model import params as P
from flexjax.bench.bench import timed_runs
from flexjax.plants.mjx_arm import ArmPlant

seg = int(os.environ.get("SEG", "4"))
B = int(os.environ.get("BATCH", "4096"))
layout = os.environ.get("LAYOUT", "fitted")
out_dir = os.environ.get("OUT", "/tmp")
os.makedirs(out_dir, exist_ok=True)
spec, prm = P.sasaki_two_link(segments=seg, spring_layout=layout)
sums = os.environ.get("CHAIN_SUMS", "reduce")  # docs/design.md, "the chain step's small sums"
tag = "" if sums == "reduce" else f"_{sums}"
plant = ArmPlant(spec, prm, action_mode="target", dynamics="chain", chain_sums=sums)
params = jax.tree_util.tree_map(jnp.asarray, prm)
states = jax.vmap(lambda _: plant.init(params))(jnp.arange(B))
actions = jnp.full((B, plant.action_size), 0.1, states.data.qpos.dtype)

step = jax.jit(jax.vmap(lambda s, a: plant.step(params, s, a)))
observe = jax.jit(jax.vmap(lambda s: plant.observe(params, s)["strain"]))
report = {"device": jax.devices()[0].device_kind, "jax": jax.__version__, "segments": seg, "layout": layout,
          "batch": B, "substeps": plant.substeps, "chain_sums": sums}
for name, fn, args in (("step", step, (states, actions)), ("observe", observe, (states,))):
    t0 = time.perf_counter()
    compiled = fn.lower(*args).compile()
    compile_s = time.perf_counter() - t0
    text = compiled.as_text()
    with open(os.path.join(out_dir, f"kernels_chain{tag}_{name}.hlo.txt"), "w") as fh:
        fh.write(text)
    # kernels XLA:GPU launches: fusions and custom calls, counted per computation
    per_comp, current = {}, None
    for line in text.splitlines():
        m = re.match(r"^(ENTRY )?%?([\w.\-]+) .*\{$", line)
        if m:
            current = m.group(2)
            per_comp[current] = {"fusion": 0, "custom-call": 0, "other": 0}
        elif current and " = " in line:
            op = re.search(r"= \S+ ([\w\-]+)\(", line)
            if op:
                kind = op.group(1)
                per_comp[current][kind if kind in ("fusion", "custom-call") else "other"] += 1
    # warm-up + 20 timed calls, alone on the card under FLEXJAX_BENCH_LOCK (as flexjax bench times)
    per_call = timed_runs(lambda: jax.block_until_ready(compiled(*args)), 20)["median_s"]
    # computations that launch kernels: the entry and while bodies (fused computations are not launches)
    launching = {k: v for k, v in per_comp.items() if not k.startswith("fused_") and v["fusion"]}
    report[name] = {"compile_s": compile_s, "ms_per_call": per_call * 1e3, "hlo_lines": len(text.splitlines()),
                    "fusions_by_computation": launching}
    print(f"{name}: compile {compile_s:.1f} s, {per_call * 1e3:.3f} ms per call at batch {B}, "
          f"{len(text.splitlines())} optimised HLO lines")
    for k, v in sorted(launching.items(), key=lambda kv: -kv[1]["fusion"])[:6]:
        print(f"   {k:<40} fusions {v['fusion']:>5}  custom calls {v['custom-call']:>3}  other ops {v['other']:>5}")
path = os.path.join(out_dir, f"kernels_chain{tag}.json")
with open(path, "w") as fh:
    json.dump(report, fh, indent=1)
print("wrote", path)
