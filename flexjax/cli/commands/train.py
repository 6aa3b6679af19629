"""``flexjax train``: train a reach-and-settle policy with TRPO or Brax PPO.

Examples::

    # CPU smoke run on the pure-JAX toy env (seconds)
    flexjax train --algo trpo --env toy --num-envs 8 --timesteps 20000 --out out/toy

    # the published setting (TRPO, R14, beta 2.5e5) on the MJX arm
    flexjax train --algo trpo --reward r14 --beta 2.5e5 --timesteps 5000000 --out out/trpo_r14

    # PPO on a GPU with 4096 envs and domain randomisation; resume after an interruption
    flexjax train --algo ppo --num-envs 4096 --timesteps 50000000 --randomize --out out/ppo
    flexjax train --algo ppo --num-envs 4096 --timesteps 50000000 --randomize --out out/ppo --resume

Settings resolve as: built-in defaults < (with ``--resume``) the run's saved
``config.json`` < ``--config FILE.json`` (keys = flag names, ``-`` or ``_``;
``"agent": {...}`` overrides TRPOConfig / PPOConfig fields) < flags given on
the command line. ``--resume`` refuses flags that contradict the run (seed,
algorithm, env, reward, arm) and refuses to start when there is no checkpoint;
a fresh run into a folder holding another run's results is refused unless
``--overwrite`` (which deletes them). Outputs (``--out``): config.json, progress.csv (appended
live), checkpoints/, policy.npz, policy/, summary.json, progress.png; see
:mod:`flexjax.rl.train`.

Resume: TRPO resumes exactly (same parameters as an uninterrupted run). PPO
resumes as a warm start: brax 0.14.2's ``ppo.train`` takes only the normaliser,
policy and value params of a previous run, and starts Adam's state, the envs'
episodes and its PRNG stream anew (:mod:`flexjax.rl.train`, "Resuming"). A
setting the run's config.json lacks resumes with the value such runs used
(``strain_target``: constant).

Devices: all local devices are used (PPO: brax's pmap; TRPO: its pmap over
``--num-devices``, default all); ``--num-envs`` must be divisible by them.
Multi-host (PPO): run the same command on every host, adding
``--coordinator HOST0:PORT --num-processes N --process-id I`` (I = 0..N-1);
``jax.distributed.initialize`` is called with them before any device is used,
and process 0 writes the outputs.
"""

from __future__ import annotations

import argparse
import json
import pathlib

import dataclasses

from flexjax.cli.config_args import add_config_flags, add_override_flags, read_config_file
from flexjax.plants.arm_config import ArmConfig
from flexjax.rl.options import ACTION_MODES, PPO_PRESETS, STRAIN_SOURCES, STRAIN_TARGETS

_ARM_FIELDS = tuple(f.name for f in dataclasses.fields(ArmConfig))
# flag dest -> TrainJobConfig field (same names; the arm's flat); used to name the flag in errors
_FIELDS = ("algo", "env", "reward", "beta", "strain_source", "strain_target", "num_envs", "timesteps", *_ARM_FIELDS,
           "episode_length", "unroll_length", "seed", "out", "resume", "checkpoint_every", "randomize", "action_mode",
           "num_devices", "ppo_preset", "agent", "float64", "tensorboard", "coordinator", "num_processes", "process_id",
           "quiet", "time_budget_s", "overwrite")


def _flag(field: str) -> str:
    if field == "time_budget_s":
        return "--time-budget"
    return "--" + field.replace("_", "-")


def add_parser(p: argparse.ArgumentParser):
    p.formatter_class = argparse.RawDescriptionHelpFormatter
    p.epilog = (
        "multi-host (PPO): run on every host with --coordinator HOST0:PORT --num-processes N --process-id I;\n"
        "jax.distributed.initialize(coordinator_address, num_processes, process_id) runs first.\n"
        "--config FILE.json: keys are flag names; flags given here override the file.")
    a = p.add_argument
    # every default is None so that only flags actually given override the config file
    a("--algo", choices=["trpo", "ppo"], default=None, help="trainer (default trpo, the published one)")
    a("--env", choices=["reach", "toy"], default=None, help="reach: MJX two-link arm; toy: point mass (CPU tests)")
    a("--reward", default=None, help="r12 | r13 | r14 (default r14)")
    a("--beta", type=float, default=None, help="strain weight of R13/R14, in [1e4, 3.5e5] (default 2.5e5)")
    a("--strain-source", choices=STRAIN_SOURCES, default=None,
      help="strain of R13/R14: paper (the paper's force-sensor formula, the channel of eps_st; default) or torque "
           "(root bending moment)")
    a("--strain-target", choices=STRAIN_TARGETS, default=None,
      help="what R13/R14's strain term is centred on: pose (default: each episode's static strain at rest with "
           "the tip on the target), joints (at rest with the motors at the target's joint angles) or constant "
           "(the source's eps_st = -2.982e-6)")
    a("--num-envs", type=int, default=None, help="parallel envs (default: TRPO 10, PPO 1024)")
    a("--timesteps", type=int, default=None, help="total env steps (default 1e6)")
    add_config_flags(p, ArmConfig)  # --segments, --spring-layout, --joint-type, --calibrated, --dynamics, ...
    a("--episode-length", type=int, default=None, help="control steps per episode (default: reach 500, toy 50)")
    a("--unroll-length", type=int, default=None, help="rollout steps per iteration (TRPO) / per unroll (PPO)")
    a("--seed", type=int, default=None, help="PRNG seed (default 0)")
    add_override_flags(p, example="arm.margin=0.7")  # --config FILE.json, --set KEY=VALUE
    a("--out", default=None, help="output folder (default out/train)")
    a("--resume", action="store_true", default=None,
      help="continue from the newest intact checkpoint in OUT/checkpoints (refused when there is none, or "
           "with a --seed / --algo / --env / --reward / --beta / arm setting other than the run's). TRPO resumes "
           "exactly. PPO resumes as a warm start, not exactly: brax 0.14.2's ppo.train accepts only the "
           "normaliser, policy and value params, so Adam's moments restart at zero, every env starts a new "
           "episode and the PRNG stream is a new one (seeded from --seed and the checkpoint's step)")
    a("--overwrite", action="store_true", default=None,
      help="a fresh run into an OUT that holds another run's results deletes them first (without it: refused)")
    a("--checkpoint-every", type=int, default=None, help="iterations (TRPO) / eval epochs (PPO) per checkpoint")
    a("--randomize", action="store_true", default=None, help="domain randomisation of the arm and sensors")
    a("--action-mode", choices=ACTION_MODES, default=None, help="reach env action mode")
    a("--num-devices", type=int, default=None, help="local devices to use (TRPO; default all)")
    a("--ppo-preset", choices=PPO_PRESETS, default=None, help="base PPOConfig preset (flexjax.rl.agents.ppo.PRESETS)")
    a("--agent", default=None, metavar="JSON", help='TRPOConfig / PPOConfig overrides, e.g. \'{"max_kl": 0.02}\'')
    a("--float64", action="store_true", default=None, help="train in float64")
    a("--tensorboard", action="store_true", default=None, help="also log to OUT/tb (needs tensorboardX)")
    a("--coordinator", default=None, metavar="HOST:PORT", help="multi-host: address of process 0")
    a("--num-processes", type=int, default=None, help="multi-host: number of processes")
    a("--process-id", type=int, default=None, help="multi-host: this process's index")
    a("--quiet", action="store_true", default=None, help="no progress lines")
    a("--time-budget", dest="time_budget_s", type=float, default=None, metavar="SECONDS",
      help="stop after the first progress line past this wall-clock time (compile included) and write "
           "the outputs; --resume continues")


def resolve(args) -> "TrainJobConfig":  # noqa: F821
    """The :class:`flexjax.rl.train.TrainJobConfig` of parsed args (see module docstring)."""
    from flexjax.rl.train import TrainJobConfig

    settings: dict = {}
    given = {f: getattr(args, f) for f in _FIELDS if getattr(args, f, None) is not None}
    if isinstance(given.get("agent"), str):
        try:
            given["agent"] = json.loads(given["agent"])
        except json.JSONDecodeError as exc:
            raise ValueError(f"--agent: not valid JSON ({exc})") from exc
    file_settings: dict = {}
    if args.config_file is not None:
        file_settings = _file_settings(read_config_file(args.config_file))
    resume = given.get("resume", file_settings.get("resume", False))
    out = given.get("out", file_settings.get("out", TrainJobConfig.out))
    saved = pathlib.Path(out) / "config.json"
    if resume and saved.is_file():
        from flexjax.rl.train import read_job_settings

        # a resumed run keeps its settings unless overridden (e.g. a larger --timesteps); one its
        # config.json lacks takes the value such runs used (flexjax.rl.train.SAVED_DEFAULTS)
        job = read_job_settings(saved, "--resume")
        settings.update({k: v for k, v in job.items() if k not in ("resume", "coordinator", "num_processes",
                                                                    "process_id", "quiet",
                                                                    "time_budget_s", "overwrite")})
    settings.update(file_settings)
    settings.update(given)
    from flexjax.cli.config_args import apply_overrides

    try:
        return apply_overrides(TrainJobConfig.from_dict(settings), args.overrides)
    except ValueError as exc:
        raise ValueError(_name_flag(str(exc))) from exc


def _file_settings(data: dict) -> dict:
    """A settings file's keys as :meth:`TrainJobConfig.from_dict` takes them: flag names (``-`` or
    ``_``), the arm's dotted (``arm.margin``) or flat, the agent's dotted (``agent.max_kl``) or nested."""
    out: dict = {}
    for key, value in data.items():
        name = key.replace("-", "_")
        head, dot, rest = name.partition(".")
        if dot and head == "agent":
            out.setdefault("agent", {})[rest] = value
        elif dot and head == "arm" and "." not in rest:
            out[rest] = value
        elif name == "arm" and isinstance(value, dict):
            out.update({k.replace("-", "_"): v for k, v in value.items()})
        elif name != "config":
            out[name] = value
    return out


def _name_flag(msg: str) -> str:
    field, sep, rest = msg.partition(":")
    if sep and field.strip() in _FIELDS:
        return f"{_flag(field.strip())}:{rest}"
    return msg


def run(args) -> int:
    from flexjax._util import xla_flags
    from flexjax.rl.train import run_training

    config = resolve(args)
    if not config.runs_mjx:
        xla_flags.fuse_this_process()  # brax's jits take no compiler_options; before JAX starts
    try:
        run_training(config)
    except ValueError as exc:
        raise ValueError(_name_flag(str(exc))) from exc
    return 0
