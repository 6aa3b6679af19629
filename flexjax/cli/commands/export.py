"""``flexjax export``: write a numpy policy (.npz) from a training checkpoint.

Example::

    flexjax export --checkpoint out/trpo_r14/checkpoints --out policy.npz

``--checkpoint`` is a ``ckpt_*`` folder, a folder of them (the newest is
used) or a training output folder. The file loads without JAX::

    from flexjax.rl.export import NumpyPolicy
    policy = NumpyPolicy("policy.npz")
    action = policy(obs)          # obs [obs_size] or [B, obs_size] -> action in [-1, 1]
"""

from __future__ import annotations

import pathlib


def add_parser(p):
    p.add_argument("--checkpoint", required=True, help="checkpoint folder, folder of checkpoints or training folder")
    p.add_argument("--out", default="policy.npz", help="output .npz (default policy.npz)")
    p.add_argument("--overwrite", action="store_true", help="replace an existing --out file (without it: refused)")
    p.add_argument("--action-rule", choices=["mean", "expected"], default="mean",
                   help="mean (default): the policy's deterministic action as trained; expected (TRPO policies): "
                        "E[clip(mean + std noise)], as flexjax eval --action-rule expected (docs/train.md)")


def run(args) -> int:
    from flexjax.rl import evaluate as ev
    from flexjax.rl import export

    out = pathlib.Path(args.out)
    if out.suffix != ".npz":
        raise ValueError(f"--out: must end in .npz, got {out}")
    from flexjax._util import io

    io.check_output_file(out, args.overwrite)
    src = pathlib.Path(args.checkpoint)
    if not src.is_dir():
        raise ValueError(f"--checkpoint: {src} is not a folder")
    try:
        snap, meta = ev.snapshot_from_checkpoint(src)
    except ValueError as exc:
        raise ValueError(f"--checkpoint: {exc}") from exc
    from flexjax.rl.agents import networks as nets

    snap = nets.with_action_rule(snap, args.action_rule)
    keep = {k: v for k, v in meta.items() if k not in ("config", "activation", "action_transform", "obs_clip",
                                                          "action_size")}
    path = export.export_policy(out, snap, meta=keep)
    print(f"wrote {path} (obs {snap.obs_size} -> action {snap.action_size}, from {meta.get('checkpoint')})")
    print("load it without JAX:\n"
          "    from flexjax.rl.export import NumpyPolicy\n"
          f"    policy = NumpyPolicy({str(path)!r})\n"
          "    action = policy(obs)   # obs [obs_size] or [B, obs_size] -> action in [-1, 1]")
    return 0
