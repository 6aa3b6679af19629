"""GPU probe and benchmark of dynamics="fused" beside the chain step (benchmarks/results/h100-2026-12-22/fused/README.md).

    python scripts/fused_gpu_bench.py probe --segments 1 --out DIR
    python scripts/fused_gpu_bench.py bench --batches 4096 65536 262144 --out DIR

``probe``: lower / compile time of the fused kernel (primal and its forward-mode tangent) on the
sasaki two-link arm, a control step's agreement with the chain step, and its speed at one batch
for a few kernel block sizes. ``bench``: control steps/s of ``jit(vmap(rollout))`` (target mode,
the benchmarks' servo step workload of flexjax.bench) with the chain step, the fused kernel and
the fused scalar program under XLA, shared-arm and per-env params; the final states of each
variant are compared with the chain step's. One JSON line per case on stdout and in ``--out``.
"""

from __future__ import annotations

import argparse
import gc
import json
import re
import statistics
import sys
import time

import jax
import jax.numpy as jnp
import numpy as np

import os

_KERNEL = os.environ.get("FUSED_KERNEL_BACKEND", "pallas")  # "interpret": a CPU smoke run


def _emit(out, rec):
    line = json.dumps(rec, default=float)
    print(line, flush=True)
    if out:
        with open(f"{out}/results.jsonl", "a") as f:
            f.write(line + "\n")


def _arm(segments, spring_layout):
    from flexjax.model.params import sasaki_two_link

    return sasaki_two_link(segments=segments, spring_layout=spring_layout)


def _plant(spec, prm, dynamics, **kw):
    from flexjax.plants.mjx_arm import ArmPlant

    return ArmPlant(spec, prm, action_mode="target", dynamics=dynamics, **kw)


def hlo_kernel_counts(text: str) -> dict:
    """A rough count of the kernels of a compiled module: per ENTRY / while-body computation, its
    fusions, custom calls (a Pallas kernel is one) and whiles (a body runs once per iteration)."""
    counts, name = {}, None
    for line in text.splitlines():
        m = re.match(r"^(ENTRY\s+)?%?([\w.\-]+)\s*(\(.*\))?.*\{\s*$", line)
        if m and not line.startswith(" "):
            name = ("ENTRY " if m.group(1) else "") + m.group(2)
            continue
        if name is None or "=" not in line or re.match(r"(fused|wrapped|horizontal|.*_computation)", name):
            continue
        c = counts.setdefault(name, {"fusion": 0, "custom-call": 0, "while": 0})
        rhs = line.split("=", 1)[1]
        for kind in ("fusion", "custom-call", "while"):
            if re.search(rf"\s{kind}\(", rhs):
                c[kind] += 1
    counts["triton_calls_in_text"] = text.count("__gpu$xla.gpu.triton")
    return counts



def _timed_compile_and_calls(fn, rec: dict, batch: int, *args):
    """Lower, compile, call once and five more times; the times and control steps/s into ``rec``.
    Returns the compiled function and its last output."""
    t0 = time.perf_counter()
    lo = fn.lower(*args)
    t1 = time.perf_counter()
    c = lo.compile()
    t2 = time.perf_counter()
    out = jax.block_until_ready(c(*args))
    t3 = time.perf_counter()
    for _ in range(5):
        out = c(*args)
    jax.block_until_ready(out)
    t4 = time.perf_counter()
    rec.update(lower_s=t1 - t0, compile_s=t2 - t1, first_call_s=t3 - t2, call_s=(t4 - t3) / 5,
               control_steps_per_s=batch / ((t4 - t3) / 5))
    return c, out

def case(plant, prm, batch, steps, repeats, per_env, seed=0, hlo=False):
    from flexjax.bench.sections.physics import physics_inputs
    from flexjax.plants.rollout import rollout
    from flexjax._util.xla_flags import compiler_options

    dtype = jnp.result_type(float)
    params_j = jax.tree_util.tree_map(lambda x: jnp.asarray(x, dtype), prm)
    s0 = plant.init(params_j)
    make_inputs = physics_inputs(params_j, batch, steps, plant.action_size, per_env, dtype)

    fn = jax.jit(jax.vmap(lambda p, s, a: rollout(plant, p, s, a, observe=False)[0],
                          in_axes=(0 if per_env else None, 0, 0)), donate_argnums=(1,),
                 compiler_options=compiler_options(plant))
    p, states, actions = make_inputs(jax.random.PRNGKey(seed), s0)
    jax.block_until_ready(states)
    t0 = time.perf_counter()
    lowered = fn.lower(p, states, actions)
    t1 = time.perf_counter()
    compiled = lowered.compile()
    t2 = time.perf_counter()
    extra = {}
    if hlo:
        extra["hlo_kernels"] = hlo_kernel_counts(compiled.as_text())
    box = {"s": states}

    def run():
        box["s"] = compiled(p, box["s"], actions)
        jax.block_until_ready(box["s"])

    t3 = time.perf_counter()
    run()
    warm = time.perf_counter() - t3
    times = []
    for _ in range(repeats):
        t3 = time.perf_counter()
        run()
        times.append(time.perf_counter() - t3)
    t = statistics.median(times)
    qpos = np.asarray(box["s"].data.qpos)
    qvel = np.asarray(box["s"].data.qvel)
    del compiled, lowered, box, p, states, actions
    gc.collect()
    rec = dict(batch=batch, steps=steps, per_env_params=per_env, trace_lower_s=t1 - t0, compile_s=t2 - t1,
               warmup_s=warm, median_s=t, times_s=times, control_steps_per_s=batch * steps / t,
               physics_steps_per_s=batch * steps * plant.substeps / t, finite=bool(np.isfinite(qpos).all()), **extra)
    return rec, qpos, qvel


def _variants(names, spec, prm, block, warps):
    out = {}
    for n in names:
        if n == "chain":
            out[n] = _plant(spec, prm, "chain")
        elif n == "chain_unrolled":
            out[n] = _plant(spec, prm, "chain", chain_sums="unrolled")
        elif n == "fused":
            out[n] = _plant(spec, prm, "fused", fused_backend=_KERNEL)
        elif n in ("fused_looped", "fused_unrolled"):
            out[n] = _plant(spec, prm, "fused", fused_backend=_KERNEL, fused_program=n.split("_")[1])
        elif n == "fused_xla":
            out[n] = _plant(spec, prm, "fused", fused_backend="xla")
        else:
            raise ValueError(n)
    if block or warps:
        import functools

        from flexjax.plants import fused_dynamics as F

        orig = F.control_step
        F.control_step = functools.partial(orig, block=block or None, num_warps=warps or None)
    return out


def cmd_bench(a):
    spec, prm = _arm(a.segments, a.spring_layout)
    plants = _variants(a.variants, spec, prm, a.block, a.warps)
    cases = [tuple(int(x) for x in c.split(":")) for c in a.cases] if a.cases else \
        [(b, e) for e in a.per_env for b in a.batches]
    for n_case, (batch, per_env) in enumerate(cases):
        ref = None
        for name, plant in plants.items():
            try:
                rec, qpos, qvel = case(plant, prm, batch, a.steps, a.repeats, bool(per_env), hlo=a.hlo and n_case == 0)
            except Exception as e:  # noqa: BLE001
                _emit(a.out, dict(variant=name, batch=batch, per_env_params=bool(per_env),
                                  error=f"{type(e).__name__}: {str(e)[:3000]}"))
                continue
            rec = dict(variant=name, substeps=plant.substeps, **rec)
            if name == "chain":
                ref = (qpos, qvel)
            elif ref is not None:
                rec["max_abs_dqpos_vs_chain"] = float(np.max(np.abs(qpos - ref[0])))
                rec["max_rel_dqvel_vs_chain"] = float(np.max(np.abs(qvel - ref[1])) / np.max(np.abs(ref[1])))
                rec["max_abs_qpos"] = float(np.max(np.abs(ref[0])))
            _emit(a.out, rec)


def cmd_probe(a):
    """Compile times of the fused kernel and its tangent, one step against the chain step."""
    from flexjax.plants import fused_dynamics as F

    spec, prm = _arm(a.segments, a.spring_layout)
    chain = _plant(spec, prm, "chain")
    fused = _plant(spec, prm, "fused", fused_backend=_KERNEL, fused_program=a.program)
    fs = fused._fused
    dtype = jnp.float32
    prm_j = jax.tree_util.tree_map(lambda x: jnp.asarray(x, dtype), prm)
    model = fused.model(prm_j)
    p = F.pack_params(fs, model, prm_j.servo_kp, prm_j.servo_ki, prm_j.servo_kd, prm_j.torque_limit)
    s0 = chain.init(prm_j)
    B = a.batches[0]
    key = jax.random.PRNGKey(0)
    qpos = 0.1 * jax.random.normal(key, (B, fs.nv), dtype)
    st = jax.vmap(lambda q: F.pack_state(q, s0.data.qvel, s0.data.ctrl, s0.servo_integral, s0.data.time))(qpos)
    act = jax.random.uniform(key, (B, fs.nu), dtype, -0.3, 0.3)
    _emit(a.out, dict(probe="structure", program=fs.program, segments=a.segments, nv=fs.nv, nu=fs.nu, n_params=fs.n_params,
                      n_state=fs.n_state, substeps=fs.substeps, jax=jax.__version__,
                      device=str(jax.devices()[0].device_kind)))
    def probe_jvp(block, warps):
        # forward mode: a tangent in every param and state component
        dp = jnp.ones_like(p) * 1e-3
        g = jax.jit(jax.vmap(lambda s, u: jax.jvp(lambda p, s: F.control_step(fs, p, s, u, backend=_KERNEL, block=block,
                                                                              num_warps=warps), (p, s),
                                                  (dp, jnp.ones_like(s)))))
        rec = dict(probe="jvp", block=block, num_warps=warps, batch=B)
        try:
            c, out = _timed_compile_and_calls(g, rec, B, st, act)
        except Exception as e:  # noqa: BLE001
            rec["error"] = f"{type(e).__name__}: {str(e)[:4000]}"
            _emit(a.out, rec)
            return
        _emit(a.out, rec)  # the tangent kernel's figures before the reference compiles (its own row)
        # reference: the same program's JVP under XLA, a straight-line program that compiles slowly
        ref = dict(probe="jvp_reference", backend="xla", batch=B)
        try:
            gx = jax.jit(jax.vmap(lambda s, u: jax.jvp(lambda p, s: F.control_step(fs, p, s, u, backend="xla"), (p, s),
                                                       (dp, jnp.ones_like(s)))))
            t0 = time.perf_counter()
            ox = jax.block_until_ready(gx(st, act))
            ref["compile_and_first_call_s"] = time.perf_counter() - t0
            ref["tangent_max_rel_err_vs_xla_jvp"] = float(np.max(np.abs(np.asarray(out[1]) - np.asarray(ox[1])))
                                                          / np.max(np.abs(np.asarray(ox[1]))))
        except Exception as e:  # noqa: BLE001
            ref["error"] = f"{type(e).__name__}: {str(e)[:4000]}"
        _emit(a.out, ref)

    for n, (block, warps) in enumerate(a.configs):
        f = jax.jit(jax.vmap(lambda s, u: F.control_step(fs, p, s, u, backend=_KERNEL, block=block,
                                                           num_warps=warps)))
        rec = dict(probe="primal", block=block, num_warps=warps, batch=B)
        try:
            c, out = _timed_compile_and_calls(f, rec, B, st, act)
            # the chain step on the same states
            ref = jax.jit(jax.vmap(lambda s, u: F.pack_state(*_chain_step(chain, prm_j, fs, s, u))))(st, act)
            scale = np.max(np.abs(np.asarray(ref) - np.asarray(st)), axis=0)
            rec["max_rel_change_err"] = float(np.max(np.abs(np.asarray(out) - np.asarray(ref)) / np.maximum(scale, 1e-30)))
            rec["max_abs_err"] = float(np.max(np.abs(np.asarray(out) - np.asarray(ref))))
            rec["hlo_kernels"] = hlo_kernel_counts(c.as_text())
        except Exception as e:  # noqa: BLE001
            rec["error"] = f"{type(e).__name__}: {str(e)[:4000]}"
        _emit(a.out, rec)
        if n == 0:
            probe_jvp(block, warps)


def _chain_step(plant, prm, fs, s, u):
    from flexjax.plants import fused_dynamics as F

    st = plant.init(prm)
    qpos, qvel, ctrl, integral, t = F.unpack_state(fs, s)
    st = st.replace(data=st.data.replace(qpos=qpos, qvel=qvel, ctrl=ctrl, time=t), servo_integral=integral)
    s1 = plant.step(prm, st, u)
    return s1.data.qpos, s1.data.qvel, s1.data.ctrl, s1.servo_integral, s1.data.time


def main(argv=None):
    ap = argparse.ArgumentParser()
    ap.add_argument("cmd", choices=("probe", "bench"))
    ap.add_argument("--segments", type=int, default=4)
    ap.add_argument("--spring-layout", default="fitted")
    ap.add_argument("--batches", type=int, nargs="+", default=[4096, 65536, 262144])
    ap.add_argument("--variants", nargs="+", default=["chain", "fused", "fused_xla"])
    ap.add_argument("--per-env", type=int, nargs="+", default=[0, 1])
    ap.add_argument("--cases", nargs="+", default=[], help="bench: batch:per_env pairs, in this order")
    ap.add_argument("--steps", type=int, default=50)
    ap.add_argument("--repeats", type=int, default=2)
    ap.add_argument("--configs", type=lambda s: tuple(int(x) for x in s.split(",")), nargs="+",
                    default=[(128, 4)], help="probe: block,num_warps pairs")
    ap.add_argument("--program", default="looped", help="probe: the fused kernel's program shape (unrolled, looped)")
    ap.add_argument("--block", type=int, default=0)
    ap.add_argument("--warps", type=int, default=0)
    ap.add_argument("--hlo", action="store_true")
    ap.add_argument("--out", default="")
    a = ap.parse_args(argv)
    (cmd_probe if a.cmd == "probe" else cmd_bench)(a)


if __name__ == "__main__":
    sys.exit(main())
