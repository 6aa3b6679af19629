"""The ``flexjax`` command.

Each subcommand lives in its own module under :mod:`flexjax.cli.commands` with
``add_parser(subparsers)`` and ``run(args) -> int``; modules are imported only
when their subcommand runs, so ``flexjax --help`` stays fast (no JAX import).

Errors: every anticipated failure (bad input, a missing or damaged file, an
unwritable output, a non-finite result) ends as one line
``flexjax CMD: error: ...`` on stderr and a non-zero exit code, without a
traceback: 2 for bad input (``ValueError``, and a damaged checkpoint or JSON
file), 1 for file-system errors (``OSError``) and failed jobs, 3 for non-finite
results (``FloatingPointError``, :class:`flexjax._util.errors.NonFiniteError`).
``--debug`` (anywhere on the command line) or ``FLEXJAX_DEBUG=1`` shows the
traceback instead.
"""

from __future__ import annotations

import argparse
import importlib
import importlib.util
import json
import os
import sys
import zipfile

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
    parser = argparse.ArgumentParser(prog="flexjax", description="Flexible-link robot arms in MuJoCo MJX.",
                                     epilog="errors: one line 'flexjax CMD: error: ...' and exit code 2 (bad input), "
                                            "1 (files, failed jobs) or 3 (non-finite results); --debug or "
                                            "FLEXJAX_DEBUG=1 shows the traceback")
    parser.add_argument("--debug", action="store_true", help="show the traceback of an error (also FLEXJAX_DEBUG=1)")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name, (module, help_text) in _available().items():
        if name == load:
            cmd = sub.add_parser(name, help=help_text, description=help_text)
            importlib.import_module(module).add_parser(cmd)
            cmd.add_argument("--debug", action="store_true", help="show the traceback of an error (also FLEXJAX_DEBUG=1)")
        else:
            sub.add_parser(name, help=help_text, add_help=False)
    return parser


def _debug_env() -> bool:
    return os.environ.get("FLEXJAX_DEBUG", "").strip().lower() not in ("", "0", "false", "no")


def error_message(exc: BaseException) -> tuple[str, int]:
    """The one-line message and exit code of an anticipated failure (see the module docstring)."""
    from flexjax._util.errors import FlexjaxError, JobsFailed

    if isinstance(exc, json.JSONDecodeError):
        return f"invalid JSON: {exc}", 2
    if isinstance(exc, zipfile.BadZipFile):
        return f"damaged or not a .npz/.zip file: {exc}", 2
    if isinstance(exc, FloatingPointError):  # NonFiniteError included
        return str(exc), 3
    if isinstance(exc, ValueError):
        return str(exc), 2
    if isinstance(exc, OSError):
        text = exc.strerror or str(exc)
        name = " -> ".join(str(f) for f in (exc.filename, exc.filename2) if f is not None)
        return (f"{name}: {text}" if name else str(exc)), 1
    if isinstance(exc, (JobsFailed, FlexjaxError)):
        return str(exc), 1
    raise exc


def _format_warnings(command: str) -> None:
    """flexjax's own warnings (a skipped damaged checkpoint, held-out arms beyond the physics step)
    as one line ``flexjax CMD: warning: ...``; others as Python prints them."""
    import warnings

    original = warnings.formatwarning

    def fmt(message, category, filename, lineno, line=None):
        if category.__module__.startswith("flexjax") or str(message).startswith(("skipping damaged checkpoint",)):
            return f"flexjax {command}: warning: {message}\n"
        return original(message, category, filename, lineno, line)

    warnings.formatwarning = fmt


ANTICIPATED = (ValueError, OSError, zipfile.BadZipFile, json.JSONDecodeError, FloatingPointError)


def main(argv: list[str] | None = None) -> int:
    from flexjax._util.errors import FlexjaxError

    argv = list(sys.argv[1:] if argv is None else argv)
    debug = "--debug" in argv or _debug_env()
    argv = [a for a in argv if a != "--debug"]
    name = next((a for a in argv if not a.startswith("-")), None)
    commands = _available()
    parser = build_parser(load=name if name in commands else None)
    args = parser.parse_args(argv)
    if args.command is None:
        parser.print_help()
        return 0
    from flexjax._util import xla_flags

    xla_flags.apply()  # before any command starts JAX's CPU backend (flexjax/_util/xla_flags.py)
    _format_warnings(args.command)
    try:
        return int(importlib.import_module(commands[args.command][0]).run(args) or 0)
    except (*ANTICIPATED, FlexjaxError) as exc:  # a clear message, no traceback
        if debug:
            raise
        message, code = error_message(exc)
        print(f"flexjax {args.command}: error: {message}", file=sys.stderr)
        return code


if __name__ == "__main__":
    sys.exit(main())
