"""The compile-cache probe: build one preset plant and compile its step in this process.

``bench_compile`` runs it in a fresh interpreter (the persistent cache helps only a new process)::

    python -m flexjax.bench.probe --compile-probe '{"segments": 4, "joint_type": "hinge2"}'

prints one JSON line of timings.
"""

from __future__ import annotations

import json
import sys
import time

from flexjax.bench.common import sasaki_arm

__all__ = ["compile_probe", "main"]


def compile_probe(segments: int, joint_type: str, dynamics: str = "auto", spring_layout: str = "fitted") -> dict:
    """In this process: time to build the plant and compile one ``jit(plant.step)``."""
    t_import = time.perf_counter()
    import jax
    import jax.numpy as jnp

    from flexjax.plants.mjx_arm import ArmPlant
    from flexjax._util.xla_flags import compiler_options

    t0 = time.perf_counter()
    spec, prm = sasaki_arm(segments, joint_type, spring_layout)
    plant = ArmPlant(spec, prm, action_mode="target", dynamics=dynamics)
    params = jax.tree_util.tree_map(lambda x: jnp.asarray(x, jnp.result_type(float)), prm)
    state = plant.init(params)
    t1 = time.perf_counter()
    step = jax.jit(plant.step, compiler_options=compiler_options(plant))
    lowered = step.lower(params, state, jnp.zeros(plant.action_size))
    t2 = time.perf_counter()
    compiled = lowered.compile()
    t3 = time.perf_counter()
    out = compiled(params, state, jnp.zeros(plant.action_size))
    jax.block_until_ready(out)
    t4 = time.perf_counter()
    return {"import_s": t0 - t_import, "build_plant_s": t1 - t0, "trace_lower_s": t2 - t1, "compile_s": t3 - t2,
            "first_call_s": t4 - t3, "step_total_s": t4 - t1, "substeps": plant.substeps, "dynamics": plant.dynamics,
            "device_kind": jax.devices()[0].device_kind}


def main(argv: list[str]) -> int:
    """``--compile-probe JSON``: print :func:`compile_probe`'s timings as one JSON line."""
    if len(argv) == 2 and argv[0] == "--compile-probe":
        print(json.dumps(compile_probe(**json.loads(argv[1]))))
        return 0
    print("usage: python -m flexjax.bench.probe --compile-probe JSON (use `flexjax bench` instead)", file=sys.stderr)
    return 2


if __name__ == "__main__":  # the compile probe runs in a fresh interpreter
    sys.exit(main(sys.argv[1:]))
