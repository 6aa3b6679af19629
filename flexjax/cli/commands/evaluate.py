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


def add_parser(p):
    a = p.add_argument
    a("--policy", required=True, help="policy.npz, training folder or checkpoint folder")
    a("--env", choices=["reach", "toy"], default=None, help="env (default: the policy's)")
    a("--segments", type=int, default=None, help="segments per link (default: the policy's)")
    a("--episodes", type=int, default=16, help="episodes on the nominal arm (default 16)")
    a("--held-out", type=int, default=None, help="held-out perturbed arms (default: reach 8, toy 0)")
    a("--seed", type=int, default=0, help="seed of targets and held-out arms")
    a("--success-tol", type=float, default=0.02, help="final tip error counted a success, m (default 0.02)")
    a("--settle-fraction", type=float, default=0.5,
      help="post-settle window starts at this fraction of the episode (default 0.5)")
    a("--no-held-out-noise", action="store_true", help="no sensor noise on the held-out arms")
    a("--action-rule", choices=["mean", "expected", "sampled"], default="mean",
      help="mean (default): the deterministic action flexjax export deploys; TRPO policies also: expected, "
           "E[clip(mean + std noise)] (flexjax export --action-rule expected deploys it), or sampled, the "
           "training-time clip(mean + std noise) with noise seeded by --seed")
    a("--float64", action="store_true", help="evaluate in float64")
    a("--out", default=None, help="output folder (default: <policy folder>/eval; checked writable before anything "
                                 "compiles)")
    a("--overwrite", action="store_true", help="replace a previous evaluation in --out (without it: refused)")
    a("--render-episodes", type=int, default=4,
      help="keep the joint trajectories (float32) of the first N episodes of each set, for flexjax render --from "
           "eval (reach env; default 4, 0: none)")
    a("--quiet", action="store_true", help="no progress bar")


def run(args) -> int:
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
