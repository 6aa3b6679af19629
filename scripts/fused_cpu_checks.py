"""CPU-side checks of the fused kernel, no GPU needed (benchmarks/results/h100-2026-12-22/fused/README.md).

    JAX_PLATFORMS=cpu python scripts/fused_cpu_checks.py [--segments 4] [--programs unrolled looped]

Prints the straight-line program's operation counts per substep (the FLOP count the arithmetic
limit is computed from: every add, sub, mul, div, neg, min/max/compare counted as one, sin and cos
apart) and lowers the kernel and its tangent kernel of each program shape for CUDA (Pallas' Triton
lowering, which runs without a GPU: a lowering error shows here before any device time is spent),
with the lowering time and the size of the Triton module handed to Triton's compiler (its
operations, all nested regions counted, and its bytes of MLIR bytecode). ``--json``: one JSON line
per lowered kernel as well.
"""

import argparse
import collections
import io
import json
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


class TritonModules:
    """Records the Triton modules Pallas' lowering builds (their op counts and bytecode sizes)."""

    def __init__(self):
        from jax._src.pallas.triton import lowering, pallas_call_registration

        self._mods = (lowering, pallas_call_registration.lowering)
        self._orig = lowering.lower_jaxpr_to_triton_module
        self.records = []

        def hook(*args, **kwargs):
            result = self._orig(*args, **kwargs)
            op = result.module.operation
            n, kinds = 0, collections.Counter()

            def walk(o):
                nonlocal n
                for region in o.regions:
                    for block in region.blocks:
                        for inner in block.operations:
                            n += 1
                            kinds[inner.operation.name] += 1
                            walk(inner.operation)

            walk(op)
            buf = io.BytesIO()
            op.write_bytecode(buf)
            self.records.append(dict(triton_ops=n, scf_for=kinds["scf.for"], loads=kinds["tt.load"],
                                     stores=kinds["tt.store"], bytecode_bytes=len(buf.getvalue())))
            return result

        self._hook = hook

    def __enter__(self):
        for m in self._mods:
            m.lower_jaxpr_to_triton_module = self._hook
        return self

    def __exit__(self, *exc):
        for m in self._mods:
            m.lower_jaxpr_to_triton_module = self._orig


def lower_for_cuda(fs, batch=4096):
    """Lower the kernel and its tangent kernel of ``fs`` for CUDA; one record each."""
    p = jnp.zeros(fs.n_params, jnp.float32)
    s, u = jnp.zeros((batch, fs.n_state), jnp.float32), jnp.zeros((batch, fs.nu), jnp.float32)
    f = jax.jit(jax.vmap(lambda s, u: F.control_step(fs, p, s, u, backend="pallas")))
    g = jax.jit(jax.vmap(lambda s, u: jax.jvp(lambda p, s: F.control_step(fs, p, s, u, backend="pallas"), (p, s),
                                              (jnp.ones_like(p), jnp.ones_like(s)))))
    out = []
    for name, fn in (("kernel", f), ("tangent kernel", g)):
        with TritonModules() as rec:
            t0 = time.perf_counter()
            text = fn.trace(s, u).lower(lowering_platforms=("cuda",)).as_text()
            dt = time.perf_counter() - t0
        out.append(dict(kernel=name, program=fs.program, lower_s=round(dt, 2), stablehlo_chars=len(text),
                        triton_calls=text.count("__gpu$xla.gpu.triton"), **rec.records[-1]))
    return out


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--segments", type=int, default=4)
    ap.add_argument("--programs", nargs="+", default=list(F.PROGRAMS), choices=F.PROGRAMS)
    ap.add_argument("--json", action="store_true")
    a = ap.parse_args()
    spec, prm = P.sasaki_two_link(segments=a.segments, spring_layout="fitted" if a.segments > 1 else "uniform")
    fs = ArmPlant(spec, prm, dynamics="fused")._fused
    c = op_counts(fs)
    arith = sum(c[k] for k in ("add", "sub", "mul", "div", "neg", "max", "min", "abs", "gt", "select_n"))
    print(f"nv {fs.nv}, bodies {fs.chain.nbody - 1}, params {fs.n_params}, state {fs.n_state}, substeps {fs.substeps}")
    print("straight-line program per substep:", dict(sorted(c.items())))
    print(f"arithmetic ops per substep {arith} (+ {c['sin'] + c['cos']} sin/cos); per control step "
          f"{arith * fs.substeps}")
    for program in a.programs:
        import dataclasses

        for r in lower_for_cuda(dataclasses.replace(fs, program=program)):
            print(f"{r['program']} {r['kernel']}: lowered for CUDA in {r['lower_s']:.1f} s; Triton module "
                  f"{r['triton_ops']} ops ({r['scf_for']} scf.for, {r['loads']} loads, {r['stores']} stores), "
                  f"{r['bytecode_bytes']} bytes of bytecode; {r['triton_calls']} Triton call(s)", flush=True)
            if a.json:
                print(json.dumps(dict(segments=a.segments, nv=fs.nv, **r)), flush=True)


if __name__ == "__main__":
    main()
