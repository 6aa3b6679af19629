"""CPU-side checks of the fused kernel, no GPU needed (benchmarks/results/h100-2026-12-22/fused/README.md).

    JAX_PLATFORMS=cpu python scripts/fused_cpu_checks.py [--segments 4]

Prints the scalar program's operation counts per substep (the FLOP count the arithmetic limit
is computed from: every add, sub, mul, div, neg, min/max/compare counted as one, sin and cos
apart) and lowers the kernel and its tangent kernel for CUDA (Pallas' Triton lowering, which
runs without a GPU: a lowering error shows here before any device time is spent).
"""

import argparse
import collections
import os
import time

os.environ.setdefault("JAX_PLATFORMS", "cpu")

import flexjax  # noqa: E402

flexjax.set_cpu_xla_flags()
import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402

from flexjax.model import params as P  # noqa: E402
from flexjax.plants import fused_dynamics as F  # noqa: E402
from flexjax.plants.mjx_arm import ArmPlant  # noqa: E402


def op_counts(fs):
    def body(p, s, a):
        return F.control_step_rows(fs, [p[i] for i in range(fs.n_params)], [s[i] for i in range(fs.n_state)],
                                   [a[i] for i in range(fs.nu)])

    z = lambda n: jnp.zeros(n, jnp.float32)  # noqa: E731
    jx = jax.make_jaxpr(body)(z(fs.n_params), z(fs.n_state), z(fs.nu))
    loop = next(e for e in jx.jaxpr.eqns if e.primitive.name in ("while", "scan"))
    counts = collections.Counter()

    def walk(jaxpr):
        for e in jaxpr.eqns:
            inner = [v for v in e.params.values() if hasattr(v, "jaxpr") or hasattr(v, "eqns")]
            for v in inner:
                walk(v if hasattr(v, "eqns") else v.jaxpr)
            if not inner:
                counts[e.primitive.name] += 1

    body_jaxpr = loop.params.get("body_jaxpr") or loop.params["jaxpr"]
    walk(body_jaxpr.jaxpr)
    return counts


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--segments", type=int, default=4)
    a = ap.parse_args()
    spec, prm = P.sasaki_two_link(segments=a.segments, spring_layout="fitted" if a.segments > 1 else "uniform")
    fs = ArmPlant(spec, prm, dynamics="fused")._fused
    c = op_counts(fs)
    arith = sum(c[k] for k in ("add", "sub", "mul", "div", "neg", "max", "min", "abs", "gt", "select_n"))
    print(f"nv {fs.nv}, bodies {fs.chain.nbody - 1}, params {fs.n_params}, state {fs.n_state}, substeps {fs.substeps}")
    print("per substep:", dict(sorted(c.items())))
    print(f"arithmetic ops per substep {arith} (+ {c['sin'] + c['cos']} sin/cos); per control step "
          f"{arith * fs.substeps}")
    p = jnp.zeros(fs.n_params, jnp.float32)
    s, u = jnp.zeros((4096, fs.n_state), jnp.float32), jnp.zeros((4096, fs.nu), jnp.float32)
    f = jax.jit(jax.vmap(lambda s, u: F.control_step(fs, p, s, u, backend="pallas")))
    g = jax.jit(jax.vmap(lambda s, u: jax.jvp(lambda p, s: F.control_step(fs, p, s, u, backend="pallas"), (p, s),
                                              (jnp.ones_like(p), jnp.ones_like(s)))))
    for name, fn in (("kernel", f), ("tangent kernel", g)):
        t0 = time.perf_counter()
        text = fn.trace(s, u).lower(lowering_platforms=("cuda",)).as_text()
        print(f"{name}: lowered for CUDA in {time.perf_counter() - t0:.1f} s, {len(text)} chars of StableHLO, "
              f"{text.count('__gpu$xla.gpu.triton')} Triton call(s)")


if __name__ == "__main__":
    main()
