"""Registry of the controller experiments in the ``flexjax.experiments`` package.

Each experiment is a module ``flexjax.experiments.<name>`` with a function
``run(out_dir, quick: bool) -> dict`` that writes PNG plots, a ``metrics.json``
and (where useful) a ``timeseries.npz`` into ``out_dir``, prints a table and
returns the metrics. ``quick=True`` is the reduced CI version. Modules are
imported only when an experiment runs, so listing them needs no JAX.
"""

from __future__ import annotations

import importlib
import pathlib
from typing import Callable

# name -> one-line description (module: flexjax.experiments.<name>)
EXPERIMENTS: dict[str, str] = {
    "modal_lqr": "Pinned modal beam with tip mass: uncontrolled vs LQR, LQ tracking of r1(t), observer-based LQR",
    "flexjoint_compare": "Flexible-joint link: PID vs pole placement vs LQR for kc = 0, 1, 5",
    "dsfb_two_link": "MJX two-link arm: PI servo with no / fixed / adaptive direct strain feedback",
    "dsfb_tune_two_link": "MJX two-link arm: adaptive DSFB alpha, beta, k0 tuned by gradient, scored on held-out tip masses",
    "shaping_feedforward": "Point-to-point moves: step vs trapezoid vs ZV/ZVD shaping vs feed-forward, ± DSFB, tip mass ±50%",
    "rl_rewards": "RL on the reach-and-settle task: reward forms R12/R13/R14, the R14 beta sweep, TRPO vs PPO on one wall-clock budget",
}


def names() -> list[str]:
    """Registered experiment names, in registration order."""
    return list(EXPERIMENTS)


def _check(name: str) -> None:
    if name not in EXPERIMENTS:
        raise ValueError(f"experiment: unknown name {name!r}; choose one of {', '.join(EXPERIMENTS)}")


def load(name: str) -> Callable[..., dict]:
    """The ``run(out_dir, quick)`` function of experiment ``name``.

    Raises:
      ValueError: unknown name (the message lists the known ones).
    """
    _check(name)
    return importlib.import_module(f"flexjax.experiments.{name}").run


def run(name: str, out_dir, quick: bool = False, **options) -> dict:
    """Run experiment ``name`` into ``out_dir`` and return its metrics.

    ``options`` go to the experiment's ``run`` as keyword arguments: the
    parameters its ``run`` names (beyond ``out_dir`` and ``quick``), or any for
    one that takes ``**options`` (see :func:`check_options`).
    float64 is switched on first (``jax_enable_x64``): the Riccati, observer
    and modal computations of the experiments need it, and the MJX arm's
    strains (~1e-6) are compared across runs.
    """
    _check(name)
    import inspect

    import jax

    fn = load(name)
    check_options(name, fn, options)
    jax.config.update("jax_enable_x64", True)
    return fn(pathlib.Path(out_dir), quick=bool(quick), **options)


def check_options(name: str, fn, options: dict) -> None:
    """Refuse options ``fn`` (an experiment's ``run``) does not take, naming those it does; and values
    of the wrong kind for a parameter annotated ``int`` / ``float`` / ``bool``, naming the key."""
    import inspect

    params = {p.name: p for p in inspect.signature(fn).parameters.values()
              if p.name not in ("out_dir", "quick") and p.kind is not p.VAR_POSITIONAL}
    var_kw = any(p.kind is p.VAR_KEYWORD for p in params.values())
    named = {n: p for n, p in params.items() if p.kind is not p.VAR_KEYWORD}
    unknown = sorted(k for k in options if k not in named)
    if unknown and not var_kw:
        takes = f"takes {', '.join(sorted(named))}" if named else "takes no options"
        raise ValueError(f"options: experiment {name!r} {takes}, got {unknown}")
    for k, v in options.items():
        if k not in named:
            continue
        ann = str(named[k].annotation)
        if "bool" in ann and not isinstance(v, bool) and v is not None:
            raise ValueError(f"{k}: expected true or false, got {v!r}")
        if "int" in ann and (isinstance(v, bool) or not isinstance(v, int)) and not (v is None and "None" in ann):
            raise ValueError(f"{k}: expected an integer, got {v!r}")
        if "float" in ann and (isinstance(v, bool) or not isinstance(v, (int, float))) and not (v is None and "None" in ann):
            raise ValueError(f"{k}: expected a number, got {v!r}")


def format_table(headers: list[str], rows: list[list], floatfmt: str = ".4g") -> str:
    """Plain-text table: ``headers`` and ``rows`` (numbers formatted with ``floatfmt``)."""

    def cell(v):
        if isinstance(v, float):
            return format(v, floatfmt)
        return str(v)

    body = [[cell(v) for v in r] for r in rows]
    widths = [max(len(h), *(len(r[i]) for r in body)) if body else len(h) for i, h in enumerate(headers)]
    line = lambda r: "  ".join(c.rjust(w) for c, w in zip(r, widths))  # noqa: E731
    return "\n".join([line(headers), line(["-" * w for w in widths])] + [line(r) for r in body])
