"""``flexjax bench``: physics, C MuJoCo, gradient, RL and modal-accuracy benchmarks.

Examples:
  CPU smoke (a minute or two):
    flexjax bench --sections physics,modal --segments 1 --batch-sizes 1,8 --steps 20 --out out/bench.json
  GPU (see BENCHMARKS.md):
    flexjax bench --sections modal,mujoco,mjwarp,physics,grad,trpo,ppo --batch-sizes 1,64,1024,4096,16384,65536 \
        --steps 100 --segments 5 --joint-type hinge2 --out bench.json
"""

from __future__ import annotations

from flexjax.bench.config import BenchConfig
from flexjax.cli.config_args import add_config_flags, add_override_flags, resolve_config


def add_parser(p):
    add_config_flags(p, BenchConfig)  # every setting's flag, the arm's too: --segments, --joint-type, --dynamics, ...
    add_override_flags(p, example="arm.chain_sums=unrolled")
    p.add_argument("--out", default="out/bench.json", help="JSON output path")
    p.add_argument("--quiet", action="store_true", help="no progress bar")


def run(args) -> int:
    from flexjax import bench

    cfg = resolve_config(BenchConfig, args)
    result = bench.run_bench(cfg, out=args.out, quiet=args.quiet)
    print()
    print(bench.format_table(result))
    print(f"\nwrote {args.out}")
    return 1 if result["errors"] else 0
