"""``flexjax experiment``: run a controller experiment from ``flexjax.experiments``.

Examples::

    flexjax experiment --list
    flexjax experiment modal_lqr --out out/modal_lqr --quick
    flexjax experiment dsfb_two_link            # full version, a few minutes on a CPU
    flexjax experiment rl_rewards --set budget_s=600 --set parallel=7   # GPU: 7 training jobs side by side

Each experiment writes PNG plots, ``metrics.json`` and ``timeseries.npz`` into
``--out`` (default ``out/experiments/NAME``) and prints its metrics table.
"""

from __future__ import annotations

import json
import pathlib


def add_parser(p):
    p.add_argument("name", nargs="?", default=None, help="experiment name (see --list)")
    p.add_argument("--list", action="store_true", help="list the experiments and exit")
    p.add_argument("--out", default=None, help="output folder (default out/experiments/NAME)")
    p.add_argument("--quick", action="store_true", help="reduced CI version (shorter horizon, fewer segments)")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="an experiment option (repeatable; VALUE as JSON, else a string), e.g. budget_s=600")


def parse_options(items: list[str]) -> dict:
    """``['a=1', 'b=x']`` -> ``{'a': 1, 'b': 'x'}`` (values read as JSON where they parse)."""
    options = {}
    for item in items:
        key, sep, value = item.partition("=")
        if not sep or not key.strip():
            raise ValueError(f"--set: expected KEY=VALUE, got {item!r}")
        try:
            options[key.strip()] = json.loads(value)
        except json.JSONDecodeError:
            options[key.strip()] = value
    return options


def run(args) -> int:
    from flexjax.cli import experiments_registry as registry

    if args.list:
        for name, text in registry.EXPERIMENTS.items():
            print(f"{name:20s} {text}")
        return 0
    if args.name is None:
        raise ValueError(f"name: give an experiment name, one of {', '.join(registry.names())} (or --list)")
    registry.load(args.name)  # unknown name -> ValueError before JAX work starts
    options = parse_options(args.set)
    out = pathlib.Path(args.out) if args.out else pathlib.Path("out") / "experiments" / args.name
    from flexjax._util import io

    io.check_writable_dir(out)  # before any compile
    registry.run(args.name, out, quick=args.quick, **options)
    return 0
