"""``flexjax eval``: evaluate a trained policy on the nominal arm and on held-out arms.

Examples::

    flexjax eval --policy out/trpo_r14 --episodes 32 --held-out 16 --out out/trpo_r14/eval
    flexjax eval --policy out/toy/policy.npz --env toy --held-out 0 --out out/toy/eval

``--policy`` is a ``policy.npz``, a training output folder or a checkpoint
folder. The env is rebuilt from the policy's metadata (reward, beta, segments,
episode length); ``--env`` / ``--segments`` override it. The deterministic
policy runs ``--episodes`` episodes on the nominal arm and one episode on each
of ``--held-out`` arms drawn outside the training randomisation ranges, with
2x sensor noise (:func:`flexjax.rl.envs.randomize.held_out_set`). Reports final
tip error, post-settle strain RMS and success rate (final tip error <
``--success-tol``); writes eval.json, trajectories.npz, tip_<set>.png (tip
x/y/z vs time with the target) and strain_<set>.png (root strain vs time).
The first ``--render-episodes`` episodes of each set keep their joint
trajectories in trajectories.npz, for ``flexjax render --from eval OUT``.
"""

from __future__ import annotations

import dataclasses

from flexjax.cli.commands.simulate import preset_arm
from flexjax.cli.config_args import add_config_flags, add_override_flags, resolve_args, resolve_config


def _field(default, help: str, **meta):
    return dataclasses.field(default=default, metadata=dict(help=help, **meta))


EvalArm = preset_arm("EvalArm", fields=("segments",), segments="segments per link (default: the policy's)")


@dataclasses.dataclass(frozen=True)
class EvalCommandConfig:
    """The settings of ``flexjax eval`` besides ``--policy`` (each field is a flag; ``--set`` /
    ``--config`` take them too); they resolve into :class:`flexjax.rl.evaluate.EvalConfig`."""

    env: str | None = _field(None, "env (default: the policy's)", choices=("reach", "toy"))
    arm: EvalArm = dataclasses.field(default_factory=EvalArm)
    episodes: int = _field(16, "episodes on the nominal arm")
    held_out: int | None = _field(None, "held-out perturbed arms", default_text="reach 8, toy 0")
    seed: int = _field(0, "seed of targets and held-out arms")
    success_tol: float = _field(0.02, "final tip error counted a success, m")
    settle_fraction: float = _field(0.5, "post-settle window starts at this fraction of the episode")
    no_held_out_noise: bool = _field(False, "no sensor noise on the held-out arms", negatable=False)
    action_rule: str = _field(
        "mean", "mean (default): the deterministic action flexjax export deploys; TRPO policies also: expected, "
                "E[clip(mean + std noise)] (flexjax export --action-rule expected deploys it), or sampled, the "
                "training-time clip(mean + std noise) with noise seeded by --seed", choices=("mean", "expected", "sampled"))
    float64: bool = _field(False, "evaluate in float64", negatable=False)
    out: str | None = _field(None, "output folder (default: <policy folder>/eval; checked writable before anything "
                                   "compiles)")
    overwrite: bool = _field(False, "replace a previous evaluation in --out (without it: refused)", negatable=False)
    render_episodes: int = _field(4, "keep the joint trajectories (float32) of the first N episodes of each set, for "
                                     "flexjax render --from eval (reach env; 0: none)")


def add_parser(p):
    p.add_argument("--policy", required=True, help="policy.npz, training folder or checkpoint folder")
    add_config_flags(p, EvalCommandConfig)
    add_override_flags(p, example="episodes=32")
    p.add_argument("--quiet", action="store_true", help="no progress bar")


def run(args) -> int:
    args = resolve_args(args, resolve_config(EvalCommandConfig, args))
    import pathlib

    import jax

    if args.float64:
        jax.config.update("jax_enable_x64", True)
    from flexjax.rl import evaluate as ev

    from flexjax._util import io

    snap, meta = ev.load_policy(args.policy)
    src = pathlib.Path(args.policy)
    out = pathlib.Path(args.out) if args.out else (src.parent if src.is_file() else src) / "eval"
    io.check_output_dir(out, ev.RESULTS, args.overwrite)  # before any compile
    env_name = args.env or meta.get("env", "reach")
    held_out = args.held_out if args.held_out is not None else (8 if env_name == "reach" else 0)
    try:
        cfg = ev.EvalConfig(episodes=args.episodes, held_out=held_out, seed=args.seed, success_tol=args.success_tol,
                            settle_fraction=args.settle_fraction, held_out_noise=not args.no_held_out_noise,
                            action_repeat=int(meta.get("action_repeat", 1)), action_rule=args.action_rule,
                            render_episodes=args.render_episodes)
    except ValueError as exc:
        field, _, rest = str(exc).partition(":")
        raise ValueError(f"--{field.replace('_', '-')}:{rest}") from exc
    if held_out and env_name != "reach":
        raise ValueError(f"--held-out: perturbed arms need --env reach, got {held_out} with --env {env_name}")
    env = ev.make_eval_env(meta, env_name, args.segments)
    results = ev.evaluate_policy(snap, env, cfg, quiet=args.quiet)
    files = ev.write_report(results, out, meta)
    print(ev.format_summary("nominal", results["nominal"]))
    if results["held_out"] is not None:
        print(ev.format_summary("held-out", results["held_out"]))
    if results["baseline"] is not None:  # the scripted servo move on the nominal targets: the yardstick
        print(ev.format_summary("baseline", results["baseline"]))
    print(f"wrote {out}/: " + ", ".join(pathlib.Path(f).name for f in files))
    return 0
