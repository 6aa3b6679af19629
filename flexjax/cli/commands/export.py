"""``flexjax export``: write a numpy policy (.npz) or an ONNX model from a training checkpoint.

Example::

    flexjax export --checkpoint out/trpo_r14/checkpoints --out policy.npz
    flexjax export --checkpoint out/trpo_r14/checkpoints --format onnx --out policy.onnx

``--checkpoint`` is a ``ckpt_*`` folder, a folder of them (the newest is
used) or a training output folder. The file loads without JAX::

    from flexjax.rl.export import NumpyPolicy
    policy = NumpyPolicy("policy.npz")
    action = policy(obs)          # obs [obs_size] or [B, obs_size] -> action in [-1, 1]
"""

from __future__ import annotations

import dataclasses
import pathlib

from flexjax.cli.config_args import add_config_flags, add_override_flags, resolve_args, resolve_config


def _field(default, help: str, **meta):
    return dataclasses.field(default=default, metadata=dict(help=help, **meta))


@dataclasses.dataclass(frozen=True)
class ExportCommandConfig:
    """The settings of ``flexjax export`` besides ``--checkpoint`` (each field is a flag; ``--set`` /
    ``--config`` take them too)."""

    out: str | None = _field(None, "output file (default policy.npz, or policy.onnx with --format onnx)")
    format: str = _field("npz", "npz (default: numpy only, flexjax.rl.export.NumpyPolicy) or onnx (the same policy "
                                "as an ONNX graph: observation normalisation, MLP, action transform and bounds; "
                                "needs onnx)", choices=("npz", "onnx"))
    overwrite: bool = _field(False, "replace an existing --out file (without it: refused)", negatable=False)
    action_rule: str = _field("mean", "mean (default): the policy's deterministic action as trained; expected "
                                      "(TRPO policies): E[clip(mean + std noise)], as flexjax eval --action-rule "
                                      "expected (docs/train.md)", choices=("mean", "expected"))


def add_parser(p):
    p.add_argument("--checkpoint", required=True, help="checkpoint folder, folder of checkpoints or training folder")
    add_config_flags(p, ExportCommandConfig)
    add_override_flags(p, example="format=onnx")


def run(args) -> int:
    args = resolve_args(args, resolve_config(ExportCommandConfig, args))
    from flexjax.rl import evaluate as ev
    from flexjax.rl import export

    out = pathlib.Path(args.out or f"policy.{args.format}")
    if out.suffix != f".{args.format}":
        raise ValueError(f"--out: must end in .{args.format} for --format {args.format}, got {out}")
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
    if args.format == "onnx":
        import tempfile

        from flexjax.rl.export_onnx import export_onnx

        with tempfile.TemporaryDirectory() as tmp:
            path = export_onnx(export.export_policy(pathlib.Path(tmp) / "policy.npz", snap, meta=keep), out)
        print(f"wrote {path} (ONNX: input 'obs' [B, {snap.obs_size}] float32 -> output 'action' "
              f"[B, {snap.action_size}], from {meta.get('checkpoint')})")
        return 0
    path = export.export_policy(out, snap, meta=keep)
    print(f"wrote {path} (obs {snap.obs_size} -> action {snap.action_size}, from {meta.get('checkpoint')})")
    print("load it without JAX:\n"
          "    from flexjax.rl.export import NumpyPolicy\n"
          f"    policy = NumpyPolicy({str(path)!r})\n"
          "    action = policy(obs)   # obs [obs_size] or [B, obs_size] -> action in [-1, 1]")
    return 0
