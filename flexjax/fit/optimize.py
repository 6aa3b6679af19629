"""The one optimiser loop of flexjax: minimise a differentiable loss over a params pytree.

    result = tune(loss_fn, init_params, optimizer=optax.adam(0.05), steps=100)

``loss_fn(params) -> scalar`` is any differentiable function of a params
pytree. With ``log_space=True`` the optimiser works on ``z = log(params)``
(every leaf must be > 0; gains and rates spanning decades then get steps of
comparable relative size and stay positive). Each iteration prints cost,
gradient norm (w.r.t. z) and params; ``result.history`` keeps them and
:func:`save_result` writes JSON + a cost-vs-iteration plot atomically. Tuning
(:mod:`flexjax.fit.dsfb`, :mod:`flexjax.fit.lqr`) and identification
(:mod:`flexjax.fit.identify`) are problem builders over this loop.
"""

from __future__ import annotations

import dataclasses
import functools
import math
from typing import Any, Callable, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from flexjax._util import validate
from flexjax.fit import autodiff


class TuneResult(NamedTuple):
    """Outcome of :func:`tune`.

    Attributes:
      params: params after the last step (natural space).
      best_params: params with the lowest cost seen.
      cost: cost at ``params``. best_cost: the lowest cost seen.
      history: list of dicts ``{iter, cost, grad_norm, params}`` (cost and
        gradient evaluated at the params of that iteration, before its update).
    """

    params: Any
    best_params: Any
    cost: float
    best_cost: float
    history: list


def to_plain(tree) -> Any:
    """Params pytree -> nested dicts/lists of floats (for JSON and printing)."""
    if dataclasses.is_dataclass(tree) and not isinstance(tree, type):
        return {f.name: to_plain(getattr(tree, f.name)) for f in dataclasses.fields(tree)}
    if isinstance(tree, dict):
        return {str(k): to_plain(v) for k, v in tree.items()}
    if isinstance(tree, (list, tuple)):
        return [to_plain(v) for v in tree]
    if tree is None or isinstance(tree, str):  # a static field (e.g. ModalBeamParams.formulation)
        return tree
    arr = np.asarray(tree, dtype=float)
    return arr.item() if arr.ndim == 0 else arr.tolist()


def format_values(tree) -> str:
    leaves = [np.asarray(x, dtype=float).reshape(-1) for x in jax.tree_util.tree_leaves(tree)]
    flat = np.concatenate(leaves) if leaves else np.zeros(0)
    return "[" + ", ".join(f"{v:.4g}" for v in flat) + "]"


def _mask(params, log_space):
    if isinstance(log_space, bool):
        return jax.tree_util.tree_map(lambda _: log_space, params)
    return log_space


def to_unconstrained(params, log_space=True):
    """Natural params -> optimiser variables z (log of the masked leaves)."""
    mask = _mask(params, log_space)
    for leaf, m in zip(jax.tree_util.tree_leaves(params), jax.tree_util.tree_leaves(mask)):
        if m and not isinstance(leaf, jax.core.Tracer) and np.any(np.asarray(leaf) <= 0):
            raise ValueError(f"init_params: log-space leaves must be > 0, got {np.asarray(leaf).tolist()}")
    return jax.tree_util.tree_map(lambda x, m: jnp.log(x) if m else jnp.asarray(x, float), params, mask)


def to_natural(z, log_space=True):
    """Optimiser variables z -> natural params (exp of the masked leaves)."""
    mask = _mask(z, log_space)
    return jax.tree_util.tree_map(lambda x, m: jnp.exp(x) if m else x, z, mask)


def make_optimizer(name: str = "adam", learning_rate: float = 0.05):
    """``"adam"`` (optax.adam) or ``"lbfgs"`` (optax.lbfgs with zoom line search)."""
    import optax

    validate.choice("optimizer", name, ("adam", "lbfgs"))
    validate.in_range("learning_rate", learning_rate, 0.0, 10.0, lo_open=True)
    return optax.adam(learning_rate) if name == "adam" else optax.lbfgs()


def tune(
    loss_fn: Callable[[Any], jax.Array],
    init_params: Any,
    optimizer: Any = None,
    steps: int = 100,
    log_space: bool | Any = True,
    progress: Callable[[str], None] | None = print,
    every: int = 1,
    tol_grad: float = 0.0,
    compiler_options: dict | None = None,
    ad_mode: str = "auto",
    desc: str = "tune",
) -> TuneResult:
    """Minimise ``loss_fn`` over a params pytree by a gradient method.

    Args:
      loss_fn: ``params -> scalar`` (jax-differentiable, jit-able).
      init_params: starting params pytree.
      optimizer: an optax transformation, ``"adam"``/``"lbfgs"`` or None
        (adam, learning rate 0.05 in z). L-BFGS (``optax.lbfgs``) is detected
        and given the value and a value function for its line search.
      steps: number of iterations (>= 1).
      log_space: True (optimise log of every leaf; leaves > 0), False
        (identity), or a pytree of bools like ``init_params``.
      progress: callable receiving one line per printed iteration (None: quiet). Unless None, a
        progress bar (:func:`flexjax._util.progress.progress`, on a terminal) shows the iterations and
        the cost.
      every: print every ``every`` iterations.
      tol_grad: stop early when ||grad_z|| < tol_grad.
      compiler_options: of the jitted step (``flexjax._util.xla_flags.compiler_options(plant)``:
        CPU fusion back on for an analytic plant).
      ad_mode: ``"reverse"``, ``"forward"`` (:func:`flexjax.fit.autodiff.value_and_grad`:
        forward for a few params over a long horizon, no residuals stored) or
        ``"auto"`` (forward on a GPU for up to 32 params, else reverse:
        :func:`flexjax.fit.autodiff.resolve_mode`). A loss through a ``custom_vjp``
        needs ``"reverse"``.
      desc: the progress bar's label.

    Returns:
      :class:`TuneResult`.
    """
    import optax

    validate.integer("steps", steps, 1)
    validate.integer("every", every, 1)
    validate.choice("ad_mode", ad_mode, autodiff.AD_CHOICES)
    if optimizer is None:
        optimizer = make_optimizer("adam")
    elif isinstance(optimizer, str):
        optimizer = make_optimizer(optimizer)
    mask = _mask(init_params, log_space)
    z = to_unconstrained(init_params, mask)
    ad_mode = autodiff.resolve_mode(ad_mode, z)
    f = lambda z: loss_fn(to_natural(z, mask))  # noqa: E731
    opt_state = optimizer.init(z)
    # L-BFGS's state carries its line-search info; it needs value and value_fn.
    is_lbfgs = "ScaleByLBFGSState" in repr(jax.tree_util.tree_structure(opt_state)) or any(
        type(s).__name__ == "ScaleByLBFGSState" for s in jax.tree_util.tree_leaves(opt_state, is_leaf=lambda s: hasattr(s, "_fields"))
    )

    if is_lbfgs:
        # reverse mode reuses the value and gradient of the line search's last point
        vg = optax.value_and_grad_from_state(f) if ad_mode == "reverse" else _stateless(autodiff.value_and_grad(f, "forward"))

        @functools.partial(jax.jit, compiler_options=compiler_options)
        def step(z, s):
            value, grad = vg(z, state=s)
            updates, s = optimizer.update(grad, s, z, value=value, grad=grad, value_fn=f)
            return optax.apply_updates(z, updates), s, value, grad
    else:
        vg = autodiff.value_and_grad(f, ad_mode)

        @functools.partial(jax.jit, compiler_options=compiler_options)
        def step(z, s):
            value, grad = vg(z)
            updates, s = optimizer.update(grad, s, z)
            return optax.apply_updates(z, updates), s, value, grad

    from flexjax._util.progress import progress as progress_bar

    history, best_cost, best_z = [], math.inf, z
    with progress_bar(total=steps, desc=desc, unit="iter", quiet=progress is None) as bar:
        for i in range(steps):
            z_new, opt_state, value, grad = step(z, opt_state)
            cost = float(value)
            gnorm = float(optax.tree.norm(grad) if hasattr(optax, "tree") else optax.global_norm(grad))
            natural = to_natural(z, mask)
            history.append(dict(iter=i, cost=cost, grad_norm=gnorm, params=to_plain(natural)))
            bar.set_postfix_str(f"cost {cost:.4e} |grad| {gnorm:.2e}", refresh=False)
            bar.update()
            if progress is not None and (i % every == 0 or i == steps - 1):
                _emit(bar, progress, f"iter {i:4d}  cost {cost:.6e}  |grad| {gnorm:.3e}  params {format_values(natural)}")
            if not np.isfinite(cost):
                raise ValueError(f"loss_fn: non-finite cost {cost} at iteration {i}, params {format_values(natural)}")
            if cost < best_cost:
                best_cost, best_z = cost, z
            z = z_new
            if gnorm < tol_grad:
                break
    final_cost = float(f(z))
    if final_cost < best_cost:
        best_cost, best_z = final_cost, z
    return TuneResult(to_natural(z, mask), to_natural(best_z, mask), final_cost, best_cost, history)


def _emit(bar, progress: Callable[[str], None], line: str) -> None:
    """``progress(line)`` with a drawn bar lifted out of the way (tqdm's external write mode)."""
    lift = getattr(bar, "external_write_mode", None)
    if lift is None:
        progress(line)
        return
    with lift():
        progress(line)


def _stateless(vg):
    return lambda z, state: vg(z)  # noqa: ARG005 - the signature of optax.value_and_grad_from_state's result


def save_result(result: TuneResult, out_dir, name: str = "tune", extra: dict | None = None):
    """Write ``<name>.json`` (history, final/best params and costs, ``extra``) and
    ``<name>_cost.png`` (cost vs iteration, log scale) atomically. Returns paths."""
    import pathlib

    from flexjax._util import io
    from flexjax.viz import plots

    out = pathlib.Path(out_dir)
    payload = dict(
        params=to_plain(result.params), best_params=to_plain(result.best_params), cost=result.cost,
        best_cost=result.best_cost, history=result.history, **(extra or {}),
    )
    p_json = io.write_json(out / f"{name}.json", payload)
    it = np.array([h["iter"] for h in result.history])
    c = np.array([h["cost"] for h in result.history])
    positive = bool(np.all(c > 0))
    p_png = plots.lines(out / f"{name}_cost.png", it, {"cost": c}, "iteration", "cost", title=name, logy=positive)
    return p_json, p_png
