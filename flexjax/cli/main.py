"""The ``flexjax`` command.

Each subcommand lives in its own module under :mod:`flexjax.cli.commands` with
``add_parser(subparsers)`` and ``run(args) -> int``; modules are imported only
when their subcommand runs, so ``flexjax --help`` stays fast (no JAX import).
"""

from __future__ import annotations

import argparse
import importlib
import importlib.util
import sys

# name -> (module, one-line help)
COMMANDS = {
    "simulate": ("flexjax.cli.commands.simulate", "step experiment on an arm preset: time series, plots, spectrum"),
    "modes": ("flexjax.cli.commands.modes", "modal frequencies of a preset and segment-convergence table"),
    "experiment": ("flexjax.cli.commands.experiment", "run a controller / feed-forward / RL experiment (flexjax.experiments)"),
    "train": ("flexjax.cli.commands.train", "train a reach-and-settle policy (PPO or TRPO)"),
    "eval": ("flexjax.cli.commands.evaluate", "evaluate a trained policy on nominal and held-out arms"),
    "export": ("flexjax.cli.commands.export", "export a policy checkpoint to a numpy .npz"),
    "tune": ("flexjax.cli.commands.tune", "tune controller parameters by gradient descent"),
    "identify": ("flexjax.cli.commands.identify", "identify model parameters from data or targets"),
    "bench": ("flexjax.cli.commands.bench", "benchmark physics, gradient and training throughput"),
    "render": ("flexjax.cli.commands.render", "render a rollout to MP4/GIF"),
}


def _available():
    out = {}
    for name, (module, help_text) in COMMANDS.items():
        if importlib.util.find_spec(module) is not None:
            out[name] = (module, help_text)
    return out


def build_parser(load: str | None = None) -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="flexjax", description="Flexible-link robot arms in MuJoCo MJX.")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name, (module, help_text) in _available().items():
        if name == load:
            importlib.import_module(module).add_parser(sub.add_parser(name, help=help_text, description=help_text))
        else:
            sub.add_parser(name, help=help_text, add_help=False)
    return parser


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    name = next((a for a in argv if not a.startswith("-")), None)
    commands = _available()
    parser = build_parser(load=name if name in commands else None)
    args = parser.parse_args(argv)
    if args.command is None:
        parser.print_help()
        return 0
    from flexjax._util import xla_flags

    xla_flags.apply()  # before any command starts JAX's CPU backend (flexjax/_util/xla_flags.py)
    try:
        return int(importlib.import_module(commands[args.command][0]).run(args) or 0)
    except ValueError as exc:  # bad input: a clear message, no traceback
        print(f"flexjax {args.command}: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
