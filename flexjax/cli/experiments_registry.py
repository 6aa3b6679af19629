"""Registry of the controller experiments in the top-level ``experiments/`` folder.

Each experiment is a module ``experiments.<name>`` with a function
``run(out_dir, quick: bool) -> dict`` that writes PNG plots, a ``metrics.json``
and (where useful) a ``timeseries.npz`` into ``out_dir``, prints a table and
returns the metrics. ``quick=True`` is the reduced CI version.

``experiments/`` lives next to ``flexjax/`` in the repository, not inside the
package, so ``import experiments.<name>`` works when Python runs from the
repository root (the current directory is on ``sys.path``). For an installed
``flexjax`` (``pip install -e .``, or run from elsewhere) :func:`load` adds the
repository root, i.e. the parent folder of the ``flexjax`` package, to
``sys.path`` when ``experiments`` cannot be imported otherwise. Modules are
imported only when an experiment runs, so listing them needs no JAX.
"""

from __future__ import annotations

import importlib
import pathlib
import sys
from typing import Callable

# name -> one-line description (module: experiments.<name>)
EXPERIMENTS: dict[str, str] = {
    "modal_lqr": "SPEC §4 modal beam: uncontrolled vs LQR, LQ tracking of r1(t), observer-based LQR",
    "flexjoint_compare": "SPEC §5 flexible-joint link: PID vs pole placement vs LQR for kc = 0, 1, 5",
    "dsfb_two_link": "SPEC §2 MJX two-link arm: PI servo with no / fixed / adaptive direct strain feedback",
    "dsfb_tune_two_link": "SPEC §2 MJX arm: adaptive DSFB alpha, beta, k0 tuned by gradient, scored on held-out tip masses",
    "shaping_feedforward": "Point-to-point moves: step vs trapezoid vs ZV/ZVD shaping vs feed-forward, ± DSFB, tip mass ±50%",
    "rl_rewards": "SPEC §3 RL: reward forms R12/R13/R14, the R14 beta sweep, TRPO vs PPO on one wall-clock budget",
}

REPO_ROOT = pathlib.Path(__file__).resolve().parents[2]  # flexjax/cli/ -> the repository root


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
    module = f"experiments.{name}"
    try:
        mod = importlib.import_module(module)
    except ModuleNotFoundError as exc:
        if exc.name not in ("experiments", module):
            raise
        # Installed package / other working directory: experiments/ sits next
        # to the flexjax package folder in the source tree.
        if not (REPO_ROOT / "experiments" / f"{name}.py").exists():
            raise ValueError(
                f"experiment: module {module} not found (looked in the current directory and {REPO_ROOT}); "
                "run from the flexjax repository root"
            ) from exc
        sys.path.insert(0, str(REPO_ROOT))
        sys.modules.pop("experiments", None)
        mod = importlib.import_module(module)
    return mod.run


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
