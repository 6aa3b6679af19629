#!/usr/bin/env bash
# The GPU figures of BENCHMARKS.md, by name. Usage (flexjax installed, e.g. `pip install -e '.[cuda12]'`):
#
#   bash scripts/gpu_bench.sh OUT_DIR [SET ...]       # default: physics grad
#
# Sets (4 fitted segments per link, chain step, float32 at full precision):
#   physics  the arm against C MuJoCo on all host cores, batch 4096 / 65536 / 262144
#   grad     the 2 s x 1024 gradient: forward mode w.r.t. the six servo gains and the tip mass; reverse mode
#   margins  the forward-mode six-gain gradient at step margins 0.5 / 0.7 / 0.85
#   sums     physics and the forward-mode gradient with chain_sums reduce vs unrolled
#   graphs   the forward-mode gradient with XLA's default command buffers vs the loops captured too
#   rl       PPO and TRPO env steps/s on the reach env (flexjax bench --sections ppo,trpo)
#   train    PPO R12, PPO R14 and TRPO R14 training runs (BUDGET s each, one after another) and their evaluation
#   care     the differentiable CARE on the device, float64, against scipy
#   fused    dynamics="fused" (the Pallas control-step kernel) beside the chain step: scripts/fused_gpu_bench.py
#            probe and bench (benchmarks/results/fused/README.md)
#
# Every process writes OUT_DIR/NAME.json (or a folder) and OUT_DIR/NAME.log. The MJX-model processes of a
# set compile side by side and time one at a time (FLEXJAX_BENCH_LOCK). LIMIT: seconds per process (600).
set -u -o pipefail
OUT=${1:?usage: gpu_bench.sh OUT_DIR [SET ...]}
shift
mkdir -p "$OUT"
[ $# -gt 0 ] || set -- physics grad
export PYTHONUNBUFFERED=1 FLEXJAX_BENCH_LOCK=${FLEXJAX_BENCH_LOCK:-$OUT/.bench.lock} XLA_PYTHON_CLIENT_PREALLOCATE=false
PY=${PYTHON:-python3}
FJ="$PY -m flexjax"
LIMIT=${LIMIT:-600}
ARM="--segments 4 --spring-layout fitted --dynamics chain"
GRAD="--sections grad $ARM --grad-batch-sizes 1024 --grad-steps 1000 --repeats 2"
LOOPS="--xla_gpu_enable_command_buffer=FUSION,CUBLAS,CUBLASLT,CUSTOM_CALL,CUDNN,CONDITIONAL,WHILE"

run() {  # run NAME CMD...: a time limit, output to OUT/NAME.log
  local name=$1; shift
  echo "=== $name $(date -u +%T)"
  timeout "$LIMIT" "$@" > "$OUT/$name.log" 2>&1
  echo "=== $name rc=$? $(date -u +%T)"
}

nvidia-smi -L 2>/dev/null || true
for set in "$@"; do
  case $set in
  physics)
    run physics $FJ bench --sections mujoco,physics $ARM --batch-sizes 4096,65536,262144 \
      --mujoco-batch-sizes 4096 --steps 50 --repeats 2 --compare-batch 0 --out "$OUT/physics.json" ;;
  grad)
    run grad_forward_gains $FJ bench $GRAD --grad-mode forward --grad-wrt servo_gains --out "$OUT/grad_forward_gains.json" &
    run grad_forward_tipmass $FJ bench $GRAD --grad-mode forward --grad-wrt tip_mass --out "$OUT/grad_forward_tipmass.json" &
    run grad_reverse_gains $FJ bench $GRAD --grad-mode reverse --grad-wrt servo_gains --out "$OUT/grad_reverse_gains.json" &
    wait ;;
  margins)
    for m in 0.5 0.7 0.85; do
      run "grad_margin$m" $FJ bench $GRAD --grad-mode forward --grad-wrt servo_gains --margin "$m" \
        --out "$OUT/grad_margin$m.json" &
    done
    wait ;;
  sums)
    for s in reduce unrolled; do
      run "physics_$s" $FJ bench --sections physics $ARM --chain-sums $s --batch-sizes 4096,65536 --steps 50 \
        --repeats 2 --compare-batch 0 --out "$OUT/physics_$s.json" &
      run "grad_$s" $FJ bench $GRAD --grad-mode forward --chain-sums $s --out "$OUT/grad_$s.json" &
    done
    wait ;;
  graphs)
    run grad_default $FJ bench $GRAD --grad-mode forward --out "$OUT/grad_default.json" &
    XLA_FLAGS=$LOOPS run grad_loops $FJ bench $GRAD --grad-mode forward --out "$OUT/grad_loops.json" &
    wait ;;
  rl)
    run rl $FJ bench --sections ppo,trpo $ARM --rl-num-envs 4096 --rl-iterations 2 --out "$OUT/rl.json" ;;
  train)
    for job in "ppo r12 4096" "ppo r14 4096" "trpo r14 512"; do
      set -- $job
      run "train_$1_$2" $FJ train --algo "$1" --reward "$2" --num-envs "$3" --timesteps 1000000000 \
        --time-budget "${BUDGET:-300}" $ARM --action-mode target_position --out "$OUT/train_$1_$2"
      run "eval_$1_$2" $FJ eval --policy "$OUT/train_$1_$2" --episodes 64 --held-out 8 --out "$OUT/eval_$1_$2"
    done ;;
  care)
    run care $PY - "$OUT/care.json" <<'EOF'
import json, sys, time
import jax
jax.config.update("jax_enable_x64", True)
import jax.numpy as jnp, numpy as np, scipy.linalg
from flexjax.control.riccati import care

rng = np.random.default_rng(0)
As, Bs, Q, R = rng.normal(size=(256, 6, 6)), rng.normal(size=(256, 6, 2)), np.eye(6), np.eye(2)
f = jax.jit(jax.vmap(lambda a, b: care(a, b, jnp.asarray(Q), jnp.asarray(R))))
f(As, Bs)
t = time.perf_counter(); X = np.asarray(jax.block_until_ready(f(As, Bs))); dt = time.perf_counter() - t
err = max(np.linalg.norm(X[i] - scipy.linalg.solve_continuous_are(As[i], Bs[i], Q, R)) / np.linalg.norm(X[i])
          for i in range(len(As)))
g = jax.grad(lambda a: jnp.sum(care(a, jnp.asarray(Bs[0]), jnp.asarray(Q), jnp.asarray(R))))(jnp.asarray(As[0]))
res = dict(device=jax.devices()[0].device_kind, batch=256, n=6, max_rel_err=float(err), time_s=dt,
           grad_finite=bool(np.isfinite(np.asarray(g)).all()))
print(res)
json.dump(res, open(sys.argv[1], "w"))
EOF
    ;;
  fused)
    run fused_probe $PY scripts/fused_gpu_bench.py probe --segments 4 --out "$OUT/fused"
    run fused_bench $PY scripts/fused_gpu_bench.py bench --batches 4096 65536 262144 --out "$OUT/fused" ;;
  *) echo "unknown set $set (physics grad margins sums graphs rl train care fused)"; exit 2 ;;
  esac
done
