"""``flexjax bench``: physics, C MuJoCo, gradient, RL and modal-accuracy benchmarks.

Examples:
  CPU smoke (a minute or two):
    flexjax bench --sections physics,modal --segments 1 --batch-sizes 1,8 --steps 20 --out out/bench.json
  GPU (see BENCHMARKS.md):
    flexjax bench --sections modal,mujoco,mjwarp,physics,grad,trpo,ppo --batch-sizes 1,64,1024,4096,16384,65536 \
        --steps 100 --segments 5 --joint-type hinge2 --out bench.json
"""

from __future__ import annotations

from flexjax.bench.config import GRAD_MODES, GRAD_WRT, SECTIONS
from flexjax.cli.config_args import add_config_flags, apply_overrides, config_from_args
from flexjax.plants.arm_config import ArmConfig


def _ints(text: str) -> tuple[int, ...]:
    try:
        return tuple(int(x) for x in text.split(",") if x.strip())
    except ValueError:
        raise ValueError(f"expected comma-separated integers, got {text!r}") from None


def _floats(name: str, text: str) -> tuple[float, ...]:
    try:
        return tuple(float(x) for x in text.split(",") if x.strip())
    except ValueError:
        raise ValueError(f"{name}: expected comma-separated numbers, got {text!r}") from None


def _strs(text: str) -> tuple[str, ...]:
    return tuple(x.strip() for x in text.split(",") if x.strip())


def add_parser(p):
    d = dict(
        sections="modal,mujoco,mjwarp,physics,grad,trpo,ppo", batch_sizes="1,64,1024,4096,16384,65536",
        grad_batch_sizes="1,64,1024", modal_segments="2,3,5,8,11",
    )
    p.add_argument("--sections", default=d["sections"],
                   help=f"comma-separated: {','.join(SECTIONS)} (default {d['sections']})")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                   help="override one BenchConfig setting by its dotted name, e.g. --set arm.chain_sums=unrolled "
                        "(repeatable)")
    add_config_flags(p, ArmConfig)  # the arm: --segments, --joint-type, --spring-layout, --dynamics, ...
    p.add_argument("--step-margins", default="0.5,0.7,0.85",
                   help="steps section: margins whose closed-loop error vs a fine step is measured in C MuJoCo")
    p.add_argument("--batch-sizes", default=d["batch_sizes"], help="MJX physics sweep; stops at the first OOM")
    p.add_argument("--steps", type=int, default=100, help="control steps (2 ms) per timed rollout (default 100)")
    p.add_argument("--repeats", type=int, default=3, help="timed runs after a warm-up; median reported")
    p.add_argument("--per-env-params", action="store_true", help="vmap params in the physics sweep (default shared)")
    p.add_argument("--compare-batch", type=int, default=4096,
                   help="batch of the per-env-params and with-observations comparison runs (0: none)")
    p.add_argument("--mujoco-batch-sizes", default=None, help="C MuJoCo sweep (default: --batch-sizes)")
    p.add_argument("--mujoco-threads", type=int, default=None, help="C MuJoCo threads (default: all cores)")
    p.add_argument("--mujoco-max-seconds", type=float, default=5.0,
                   help="skip C MuJoCo batches predicted to take longer than this per run")
    p.add_argument("--mujoco-control", default="torque", choices=["torque", "pd"],
                   help="C MuJoCo controls: open-loop torques, or MuJoCo position servos with the plant's kp/kd")
    p.add_argument("--grad-batch-sizes", default=d["grad_batch_sizes"])
    p.add_argument("--grad-steps", type=int, default=1000, help="control steps of the differentiated rollout (2 s)")
    p.add_argument("--grad-wrt", default="servo_gains", choices=GRAD_WRT)
    p.add_argument("--grad-mode", default="reverse", choices=GRAD_MODES,
                   help="reverse: jax.value_and_grad with jax.checkpoint per control step; forward: one tangent per "
                        "parameter through the plain rollout (nothing stored; few parameters)")
    p.add_argument("--rl-num-envs", type=int, default=4096)
    p.add_argument("--rl-iterations", type=int, default=3, help="timed training iterations after the compiling one")
    p.add_argument("--rl-unroll-length", type=int, default=20)
    p.add_argument("--rl-segments", type=int, default=None, help="segments of the RL env (default --segments)")
    p.add_argument("--trpo-value-batch", type=int, default=4096)
    p.add_argument("--modal-segments", default=d["modal_segments"])
    p.add_argument("--modal-joint-types", default=None, help="comma-separated (default: --joint-type)")
    p.add_argument("--modal-reference-segments", type=int, default=24)
    p.add_argument("--compile-segments", type=int, default=None, help="segments of the compile-cache probe")
    p.add_argument("--float64", action="store_true")
    p.add_argument("--time-budget", type=float, default=None,
                   help="seconds; sections / batch sizes not started by then are skipped (JSON is kept per section)")
    p.add_argument("--out", default="out/bench.json", help="JSON output path")
    p.add_argument("--quiet", action="store_true", help="no progress bar")


def run(args) -> int:
    from flexjax import bench

    cfg = bench.BenchConfig(
        sections=_strs(args.sections), arm=config_from_args(ArmConfig, args), step_margins=_floats("step_margins", args.step_margins),
        batch_sizes=_ints(args.batch_sizes), steps=args.steps, repeats=args.repeats,
        per_env_params=args.per_env_params, compare_batch=args.compare_batch,
        mujoco_batch_sizes=_ints(args.mujoco_batch_sizes) if args.mujoco_batch_sizes else None,
        mujoco_threads=args.mujoco_threads, mujoco_max_seconds=args.mujoco_max_seconds,
        mujoco_control=args.mujoco_control, grad_batch_sizes=_ints(args.grad_batch_sizes),
        grad_steps=args.grad_steps, grad_wrt=args.grad_wrt, grad_mode=args.grad_mode, rl_num_envs=args.rl_num_envs,
        rl_iterations=args.rl_iterations, rl_unroll_length=args.rl_unroll_length, rl_segments=args.rl_segments,
        trpo_value_batch=args.trpo_value_batch, modal_segments=_ints(args.modal_segments),
        modal_joint_types=_strs(args.modal_joint_types) if args.modal_joint_types else None,
        modal_reference_segments=args.modal_reference_segments, compile_segments=args.compile_segments,
        float64=args.float64, time_budget_s=args.time_budget,
    )
    cfg = apply_overrides(cfg, args.overrides)
    result = bench.run_bench(cfg, out=args.out, quiet=args.quiet)
    print()
    print(bench.format_table(result))
    print(f"\nwrote {args.out}")
    return 1 if result["errors"] else 0
