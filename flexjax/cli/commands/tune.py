"""``flexjax tune dsfb|lqr``: gradient-based controller tuning (see :mod:`flexjax.fit.dsfb`, :mod:`flexjax.fit.lqr`)."""

from __future__ import annotations

import dataclasses

from flexjax.cli.config_args import add_config_flags, add_override_flags, resolve_args, resolve_config
from flexjax.plants.adjoint import ADJOINTS as GRADIENTS


def _field(default, help: str, **meta):
    return dataclasses.field(default=default, metadata=dict(help=help, **meta))


@dataclasses.dataclass(frozen=True)
class TuneCommandConfig:
    """The settings of ``flexjax tune`` besides the problem (each field is a flag; ``--set`` /
    ``--config`` take them too)."""

    plant: str = _field("modal", "dsfb plant (mjx is slow on CPU)", choices=("modal", "mjx"))
    steps: int | None = _field(None, "optimiser iterations", default_text="dsfb 30, lqr 40")
    horizon: int | None = _field(None, "dsfb control steps per scenario", default_text="modal 1000, mjx 10")
    # forward by default: three tuned params, the same gradient as full, faster here (docs/tune.md)
    gradient: str = _field("forward", "dsfb: forward-mode AD (default: one tangent per tuned param, nothing stored), "
                                      "backprop through the horizon (full), with jax.checkpoint per control step "
                                      "(remat), or in windows (truncated, biased)", choices=GRADIENTS)
    window: int | None = _field(None, "window for --gradient truncated", default_text="none")
    lr: float = _field(0.2, "Adam learning rate in log space (dsfb), in (0, 10]")
    out: str = _field("out/tune", "output folder")


def add_parser(p):
    p.add_argument("problem", choices=["dsfb", "lqr"], help="dsfb: adaptive strain-feedback alpha/beta/k0; lqr: weights a, p")
    add_config_flags(p, TuneCommandConfig)
    add_override_flags(p, example="lr=0.1")
    p.add_argument("--quiet", action="store_true", help="no progress bar or per-iteration lines (the result still prints)")


def check_flags(args) -> None:
    """Refuse out-of-range flags before anything is built (each error names its flag)."""
    import math

    if args.steps is not None and args.steps < 1:
        raise ValueError(f"--steps: must be >= 1, got {args.steps}")
    if args.horizon is not None and args.horizon < 1:
        raise ValueError(f"--horizon: must be >= 1 control step, got {args.horizon}")
    if args.window is not None and args.window < 1:
        raise ValueError(f"--window: must be >= 1, got {args.window}")
    if not (math.isfinite(args.lr) and 0 < args.lr <= 10):
        raise ValueError(f"--lr: must be a finite learning rate in (0, 10], got {args.lr}")


def run(args) -> int:
    args = resolve_args(args, resolve_config(TuneCommandConfig, args))
    import jax

    jax.config.update("jax_enable_x64", True)
    import numpy as np

    from flexjax import fit as tn

    from flexjax._util import io

    check_flags(args)
    out = io.check_writable_dir(args.out)  # before any compile
    if args.problem == "lqr":
        cfg = tn.LQRTuneConfig()
        res = tn.tune_lqr(cfg, steps=args.steps or 40, progress=None if args.quiet else print)
        nm = tn.nelder_mead_lqr(cfg)
        ref = float(tn.lqr_metric({k: np.float64(v) for k, v in tn.LQR_REFERENCE.items()}, cfg))
        extra = dict(metric=vars(cfg) if hasattr(cfg, "__dict__") else str(cfg), reference=dict(tn.LQR_REFERENCE, cost=ref),
                     nelder_mead=nm)
        tn.save_result(res, out, "lqr", extra)
        print(f"tuned a = {float(res.best_params['a']):.5g}, p = {float(res.best_params['p']):.5g}, cost {res.best_cost:.6g}")
        print(f"Nelder-Mead a = {nm['a']:.5g}, p = {nm['p']:.5g}, cost {nm['cost']:.6g}; reference (0.01, 0.1): {ref:.6g}")
        print(f"wrote {out}/lqr.json, lqr_cost.png")
        return 0
    horizon = args.horizon if args.horizon is not None else (1000 if args.plant == "modal" else 10)
    kw = dict(plant=args.plant, T=horizon, gradient=args.gradient, window=args.window)
    if args.plant == "mjx":
        kw.update(tip_masses=(0.02453, 0.06), moves=(0.2,))
    cfg = tn.DSFBTuneConfig(**kw)
    res = tn.tune_dsfb(cfg, steps=args.steps or 30, learning_rate=args.lr, progress=None if args.quiet else print)
    loss, _ = tn.make_dsfb_problem(cfg)
    m, mv = cfg.scenarios()
    held_m = np.array([0.04, 0.09, 0.15]) if args.plant == "modal" else np.array([0.04])
    hm, hmv = np.meshgrid(held_m, np.asarray(cfg.moves), indexing="ij")
    f = jax.jit(lambda p: loss(p, hm.ravel(), hmv.ravel()))
    init = dict(alpha=1e6, beta=1.0, k0=5.0)
    held = dict(untuned=float(f({k: np.float64(v) for k, v in init.items()})), tuned=float(f(res.best_params)))
    extra = dict(config=dict(plant=cfg.plant, tip_masses=cfg.tip_masses, moves=cfg.moves, T=cfg.T, gradient=cfg.gradient,
                             window=cfg.window), held_out_tip_masses=held_m.tolist(), held_out_cost=held)
    tn.save_result(res, out, "dsfb", extra)
    print(f"tuned {tn.format_values(res.best_params)} (alpha, beta, k0); held-out cost untuned {held['untuned']:.4g} -> tuned {held['tuned']:.4g}")
    print(f"wrote {out}/dsfb.json, dsfb_cost.png")
    return 0
