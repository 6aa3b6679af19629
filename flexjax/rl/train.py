"""Training jobs: one frozen :class:`TrainJobConfig` -> a trained, saved policy.

:func:`run_training` is what ``flexjax train`` runs. It builds the env
(``reach``: the MJX two-link arm of :mod:`flexjax.rl.envs.reach`; ``toy``: the
pure-JAX :class:`~flexjax.rl.envs.toy.PointMassReach` for tests and CI), trains
with TRPO (:mod:`flexjax.rl.agents.trpo`) or Brax PPO (:mod:`flexjax.rl.agents.ppo`)
and writes into ``config.out``:

``config.json``
    the resolved settings (job, algorithm and env configs, devices, versions),
    written before training starts.
``progress.csv``
    one row per iteration (TRPO) or per evaluation epoch (PPO), appended and
    flushed as training runs, so a crashed or running job can be plotted.
    With ``tensorboard=True`` and tensorboardX installed the same scalars go
    to ``tb/``.
``checkpoints/ckpt_<step>/``
    atomic checkpoints (:mod:`flexjax.rl.agents.checkpoint`) every
    ``checkpoint_every`` iterations / epochs and at the end.
``policy.npz``
    the final deterministic policy (:func:`flexjax.rl.export.export_policy`;
    load it with :class:`flexjax.rl.export.NumpyPolicy`, numpy only), and
``policy/ckpt_<step>/`` the same policy as a snapshot checkpoint.
``summary.json``
    final metrics and timing.
``progress.png``
    the learning curves of ``progress.csv`` (return, tip error, |strain|
    against env steps; :func:`flexjax.viz.plots.training_progress`), the whole
    run's when it was resumed.

Resuming (``resume=True``)
    TRPO: continues from the newest full training state (params, Adam state,
    normaliser, env states, PRNG key) and gives the same parameters as an
    uninterrupted run. PPO cannot resume exactly through brax 0.14.2's
    ``ppo.train``, which flexjax calls rather than owning the training loop:
    its only inputs of a previous state are ``restore_params`` /
    ``restore_checkpoint_path`` = ``(normaliser, policy, value)``, and it
    builds the rest anew: the Adam state (``optimizer.init``: moments and step
    count zero), every env's state (a reset of all envs), the PRNG stream
    (from ``seed`` alone) and the step counter. Nor does it hand the Adam
    state out (``policy_params_fn`` gets the three params only), so a
    checkpoint could not hold it. A resumed PPO run is therefore a *warm
    start*: the newest checkpoint's normaliser, policy and value networks,
    fresh Adam moments, new episodes, and a PRNG stream seeded from ``seed``
    and the checkpoint's step (:func:`resume_seed`), so that the resumed part
    does not replay the random numbers the run began with; it trains the
    remaining ``timesteps - steps_done`` steps. Resuming the same checkpoint
    twice gives the same run; it is not the uninterrupted one.
    Settings a run's ``config.json`` lacks take the value runs written without
    them used (:data:`SAVED_DEFAULTS`).

Devices
    One host: every local device is used (``jax.local_device_count()``):
    PPO through brax's ``pmap``, TRPO through its ``num_devices`` (``pmap``
    with ``pmean``-ed statistics); ``num_envs`` must divide evenly.
    Several hosts (PPO only): start the same command on every host with
    ``coordinator='host0:1234'``, ``num_processes=N`` and this host's
    ``process_id``; :func:`jax.distributed.initialize` is called before
    anything touches a device and brax's PPO splits the envs over all
    processes. Only process 0 writes files.
"""

from __future__ import annotations

import csv
import dataclasses
import json
import math
import pathlib
import platform
import sys
import time
import warnings
from typing import Any, Callable, Mapping

from flexjax._util import validate

from flexjax.plants.arm_config import ArmConfig
from flexjax.rl.options import ACTION_MODES, BETA_RANGE, PPO_PRESETS, STRAIN_SOURCES, STRAIN_TARGETS
from flexjax.rl.options import REWARD_KINDS as REWARDS

ALGOS = ("trpo", "ppo")
ENVS = ("reach", "toy")


@dataclasses.dataclass(frozen=True)
class TrainJobConfig:
    """Everything one training job needs (field names = CLI flag names, ``_`` for ``-``).

    Attributes:
      algo: ``'trpo'`` (the published trainer) or ``'ppo'`` (Brax).
      env: ``'reach'`` (MJX arm) or ``'toy'`` (point mass; reward/beta/segments unused).
      reward: ``'r12'`` | ``'r13'`` | ``'r14'`` (docs/train.md).
      beta: strain weight of R13/R14, in [1e4, 3.5e5].
      strain_source: the strain R13/R14 (and the eval's strain figures) use:
        ``'paper'`` (the paper's force-sensor formula, the channel of eps_st) or
        ``'torque'`` (root bending moment); see :mod:`flexjax.rl.envs.rewards`.
      strain_target: what R13/R14's strain term is centred on: ``'pose'`` (each
        episode's static strain at rest with the tip on the target; default),
        ``'joints'`` (at rest with the motors at the target's joint angles) or
        ``'constant'`` (the source's eps_st = -2.982e-6); see :mod:`flexjax.rl.envs.rewards`.
      num_envs: parallel envs; None: the algorithm's default (TRPO 10, the
        published update interval of 5000 steps with 500-step rollouts; PPO 1024).
      timesteps: total env steps to train for (the run ends at the first
        iteration boundary at or past it).
      arm: the reach arm (:class:`~flexjax.plants.arm_config.ArmConfig`: segments, spring
        layout, joint type, calibrated drives, dynamics, physics-step margin); its fields are
        also accepted flat (``segments``, ``margin``, ...), as the command line gives them.
      episode_length: control steps per episode; None: the env's (reach 500, toy 50).
      unroll_length: TRPO rollout length per iteration (None: 500, or the toy
        episode length) / PPO unroll length (None: PPOConfig's 20).
      seed: PRNG seed (network init, env resets, sampling).
      out: output folder.
      resume: continue from ``out/checkpoints`` (see module docstring).
      checkpoint_every: iterations (TRPO) / evaluation epochs (PPO) between checkpoints.
      randomize: domain randomisation of the reach arm (tip mass, damping,
        stiffness, torque limits, sensor noise) each episode.
      action_mode: reach env's ``'target_increment'``, ``'target_position'`` or ``'torque'``.
      num_devices: local devices to use (None: all); TRPO only, brax picks its own.
      ppo_preset: base :data:`flexjax.rl.agents.ppo.PRESETS` entry for PPO.
      agent: overrides of :class:`~flexjax.rl.agents.trpo.TRPOConfig` /
        :class:`~flexjax.rl.agents.ppo.PPOConfig` fields (e.g. ``{'max_kl': 0.02}``).
      float64: train in float64 (slower; CPU tests).
      tensorboard: also log to ``out/tb`` with tensorboardX (if installed).
      coordinator, num_processes, process_id: multi-host launch (PPO), see module docstring.
      quiet: no progress lines on stdout.
      time_budget_s: wall-clock budget in seconds (compile included); training
        stops after the first progress row (TRPO iteration / PPO evaluation)
        past it and writes its outputs as if it had finished. None: no budget.
      overwrite: a fresh run into a folder that already holds another run's
        results (config.json, progress.csv, checkpoints/, policy.npz, ...)
        deletes them first; without it such a run is refused. A resumed run
        always continues its own files.
    """

    algo: str = "trpo"
    env: str = "reach"
    reward: str = "r14"
    beta: float = 2.5e5
    strain_source: str = "paper"
    strain_target: str = "pose"
    num_envs: int | None = None
    timesteps: int = 1_000_000
    arm: ArmConfig = dataclasses.field(default_factory=ArmConfig)
    episode_length: int | None = None
    unroll_length: int | None = None
    seed: int = 0
    out: str = "out/train"
    resume: bool = False
    checkpoint_every: int = 10
    randomize: bool = False
    action_mode: str = "target_increment"
    num_devices: int | None = None
    ppo_preset: str = "reach"
    agent: Mapping[str, Any] = dataclasses.field(default_factory=dict)
    float64: bool = False
    tensorboard: bool = False
    coordinator: str | None = None
    num_processes: int | None = None
    process_id: int | None = None
    quiet: bool = False
    time_budget_s: float | None = None
    overwrite: bool = False

    def __post_init__(self):
        validate.choice("algo", self.algo, ALGOS)
        validate.choice("env", self.env, ENVS)
        validate.choice("reward", self.reward, REWARDS)
        validate.in_range("beta", self.beta, *BETA_RANGE)
        validate.choice("strain_source", self.strain_source, STRAIN_SOURCES)
        validate.choice("strain_target", self.strain_target, STRAIN_TARGETS)
        if self.num_envs is not None:
            validate.integer("num_envs", self.num_envs, 1)
        validate.integer("timesteps", self.timesteps, 1)
        if not isinstance(self.arm, ArmConfig):
            raise ValueError(f"arm: expected an ArmConfig, got {self.arm!r}")
        if self.episode_length is not None:
            validate.integer("episode_length", self.episode_length, 1)
        if self.unroll_length is not None:
            validate.integer("unroll_length", self.unroll_length, 1)
        validate.integer("seed", self.seed, 0, 2**31 - 1)
        if not isinstance(self.out, str) or not self.out:
            raise ValueError(f"out: expected a folder path, got {self.out!r}")
        validate.integer("checkpoint_every", self.checkpoint_every, 1)
        validate.boolean("resume", self.resume)
        validate.boolean("overwrite", self.overwrite)
        validate.choice("action_mode", self.action_mode, ACTION_MODES)
        validate.choice("ppo_preset", self.ppo_preset, PPO_PRESETS)
        if self.num_devices is not None:
            validate.integer("num_devices", self.num_devices, 1)
        if not isinstance(self.agent, Mapping):
            raise ValueError(f"agent: expected a mapping of algorithm-config overrides, got {self.agent!r}")
        if self.time_budget_s is not None:
            validate.positive("time_budget_s", self.time_budget_s)
        multi = (self.coordinator, self.num_processes, self.process_id)
        if any(v is not None for v in multi):
            if any(v is None for v in multi):
                raise ValueError("coordinator / num_processes / process_id: give all three for a multi-host "
                                 f"launch, got {multi!r}")
            validate.integer("num_processes", self.num_processes, 1)
            validate.integer("process_id", self.process_id, 0, self.num_processes - 1)
            if self.algo == "trpo" and self.num_processes > 1:
                raise ValueError("num_processes: TRPO trains on one host's devices; use algo='ppo' for a "
                                 f"multi-host run, got num_processes={self.num_processes}")
            if self.num_processes > 1 and self.time_budget_s is not None:
                # only process 0 sees brax's progress rows, so the others could not stop with it
                raise ValueError("time_budget_s: not supported in a multi-host run (num_processes="
                                 f"{self.num_processes}); set timesteps instead")

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> "TrainJobConfig":
        """Build from a dict with field names (``-`` accepted for ``_``); unknown keys are an error."""
        fields = {f.name for f in dataclasses.fields(cls)}
        arm_fields = {f.name for f in dataclasses.fields(ArmConfig)}
        kw, arm = {}, {}
        for k, v in d.items():
            name = k.replace("-", "_")
            if name == "arm":
                arm.update(v.to_dict() if isinstance(v, ArmConfig) else dict(v))
            elif name in arm_fields:
                arm[name] = v
            elif name not in fields:
                raise ValueError(f"{k}: unknown setting (known: {', '.join(sorted(fields | arm_fields))})")
            else:
                kw[name] = v
        if arm:
            kw["arm"] = ArmConfig.from_dict(arm)
        if "beta" in kw and isinstance(kw["beta"], (int, str)):
            kw["beta"] = float(kw["beta"])
        return cls(**kw)

    def to_dict(self) -> dict:
        d = dataclasses.asdict(self)
        d["agent"] = dict(self.agent)
        return d

    @property
    def runs_mjx(self) -> bool:
        """Whether the job's env steps through MJX (then XLA:CPU's fusion must stay off)."""
        return self.env == "reach" and self.arm.runs_mjx


# --------------------------------------------------------------- pieces


def make_env(config: TrainJobConfig):
    """The env of a job (reach: :class:`~flexjax.rl.envs.reach.ReachEnv`, toy: point mass)."""
    if config.env == "toy":
        from flexjax.rl.envs.toy import PointMassConfig, PointMassReach

        kw = {} if config.episode_length is None else {"episode_length": config.episode_length}
        return PointMassReach(PointMassConfig(**kw))
    from flexjax.rl.envs import rewards as rw
    from flexjax.rl.envs.reach import ReachConfig, ReachEnv

    kw = {} if config.episode_length is None else {"episode_length": config.episode_length}
    rc = ReachConfig(arm=config.arm,
                     reward=rw.RewardConfig(kind=config.reward, beta=config.beta, strain_source=config.strain_source,
                                            strain_target=config.strain_target),
                     randomize=config.randomize, action_mode=config.action_mode, **kw)
    return ReachEnv(rc)


def env_episode_length(env) -> int:
    return int(env.config.episode_length)


def _replace_checked(cfg, overrides: Mapping[str, Any], what: str, **base_kw):
    """``cfg`` with ``base_kw`` and then ``overrides`` applied in one step (so checks that
    relate fields, e.g. value_batch_size <= batch, see the final values)."""
    fields = {f.name: f for f in dataclasses.fields(cfg)}
    kw = dict(base_kw)
    for k, v in overrides.items():
        if k not in fields:
            raise ValueError(f"agent.{k}: not a {what} field (known: {', '.join(sorted(fields))})")
        if isinstance(getattr(cfg, k), tuple) and isinstance(v, list):
            v = tuple(v)
        kw[k] = v
    try:
        return dataclasses.replace(cfg, **kw)
    except ValueError as exc:  # name the --agent override it came from
        field, sep, rest = str(exc).partition(":")
        if sep and field.strip() in overrides:
            raise ValueError(f"agent.{field.strip()}:{rest}") from exc
        raise


def make_agent_config(config: TrainJobConfig, env):
    """The resolved :class:`TRPOConfig` / :class:`PPOConfig` of a job."""
    ep = env_episode_length(env)
    if config.algo == "trpo":
        from flexjax.rl.agents import trpo

        base = trpo.default_config()
        kw = dict(checkpoint_every=config.checkpoint_every, num_devices=config.num_devices,
                  unroll_length=config.unroll_length or (ep if config.env == "toy" else base.unroll_length))
        if config.num_envs is not None:
            kw["num_envs"] = config.num_envs
        return _replace_checked(base, config.agent, "TRPOConfig", **kw)
    from flexjax.rl.agents import ppo

    base = ppo.preset(config.ppo_preset)
    kw = dict(episode_length=ep)
    if config.num_envs is not None:
        kw["num_envs"] = config.num_envs
    if config.unroll_length is not None:
        kw["unroll_length"] = config.unroll_length
    overrides = dict(config.agent)
    if "num_envs" in kw and "batch_size" not in overrides:
        kw.update(_fit_batch_to_envs(base, kw["num_envs"], overrides.get("num_minibatches")))
    return _replace_checked(base, overrides, "PPOConfig", **kw)


def _fit_batch_to_envs(base, num_envs: int, num_minibatches: int | None) -> dict:
    """brax needs ``batch_size * num_minibatches % num_envs == 0``; the preset's batch, if it fits.

    Otherwise every SGD pass takes one unroll of every env. With ``num_minibatches``
    unset the preset's minibatch size is kept (more envs: more minibatches), so the
    policy makes as many gradient steps per env step, on minibatches of the same size,
    as the preset was tuned with; with it set, the batch is what that count leaves.
    """
    nm = base.num_minibatches if num_minibatches is None else num_minibatches
    if (base.batch_size * nm) % num_envs == 0:
        return {}
    if num_minibatches is None and num_envs % base.batch_size == 0:
        return {"num_minibatches": num_envs // base.batch_size}
    return {"batch_size": max(1, num_envs // nm) if num_envs % nm == 0 else num_envs}


class ProgressLog:
    """CSV (and optional TensorBoard) log, appended and flushed row by row.

    The header is fixed by the first row written (or by an existing file when
    resuming); later keys outside it are dropped, missing ones left empty. A
    fresh run (``resume_iteration=None``) starts a new file; a resumed one
    first drops the rows after ``resume_iteration`` (:meth:`truncate`), so the
    log matches the checkpoint it continues from.
    """

    def __init__(self, path: pathlib.Path, tensorboard_dir: pathlib.Path | None = None,
                 resume_iteration: int | None = None):
        self.path = pathlib.Path(path)
        self.columns: list[str] | None = None
        if resume_iteration is None:  # a fresh run: a log of its own
            self._file = open(self.path, "w", newline="")
        else:
            self.truncate(resume_iteration)
            self._file = open(self.path, "a", newline="")
        self._writer = None if self.columns is None else csv.DictWriter(self._file, self.columns, extrasaction="ignore")
        self._tb = None
        if tensorboard_dir is not None:
            try:
                from tensorboardX import SummaryWriter
            except ImportError:
                print("tensorboardX is not installed: logging to progress.csv only", file=sys.stderr)
            else:
                self._tb = SummaryWriter(str(tensorboard_dir))

    def truncate(self, iteration: int) -> None:
        """Keep the rows up to ``iteration`` (those of the checkpoint a run resumes from): rows
        written after that checkpoint belong to iterations the resumed run repeats."""
        from flexjax._util import io

        if not (self.path.exists() and self.path.stat().st_size > 0):
            return
        with open(self.path, newline="") as f:
            reader = csv.reader(f)
            self.columns = next(reader, None)
            rows = list(reader)
        if not self.columns:
            self.columns = None
            return
        if "iteration" in self.columns:
            i = self.columns.index("iteration")

            def keep(r):
                try:
                    return float(r[i]) <= iteration
                except (IndexError, ValueError):
                    return False

            rows = [r for r in rows if keep(r)]
        lines = [",".join(self.columns)] + [",".join(r) for r in rows]
        io.write_text(self.path, "\n".join(lines) + "\n")

    def write(self, row: Mapping[str, Any]):
        row = {k: v for k, v in row.items() if isinstance(v, (int, float))}
        if self._writer is None:
            order = ("iteration", "steps", "elapsed_s", "wall_time", "steps_per_sec", "episode_return")
            first = [c for c in order if c in row]
            self.columns = first + sorted(k for k in row if k not in first)
            self._writer = csv.DictWriter(self._file, self.columns, extrasaction="ignore")
            self._writer.writeheader()
        elif set(row) - set(self.columns):
            # a later row brings new columns (brax PPO's first row is the initial eval, without
            # training metrics): rewrite the file once with the wider header
            self._widen(sorted(set(row) - set(self.columns)))
        self._writer.writerow({k: (f"{v:.9g}" if isinstance(v, float) else v) for k, v in row.items()})
        self._file.flush()
        if self._tb is not None:
            step = int(row.get("steps", 0))
            for k, v in row.items():
                if k != "steps" and isinstance(v, (int, float)) and math.isfinite(v):
                    self._tb.add_scalar(k, v, step)
            self._tb.flush()

    def _widen(self, extra: list[str]):
        from flexjax._util import io

        self._file.close()
        with open(self.path, newline="") as f:
            rows = list(csv.DictReader(f))
        self.columns = self.columns + extra
        lines = [",".join(self.columns)] + [",".join(r.get(c, "") or "" for c in self.columns) for r in rows]
        io.write_text(self.path, "\n".join(lines) + "\n")
        self._file = open(self.path, "a", newline="")
        self._writer = csv.DictWriter(self._file, self.columns, extrasaction="ignore")

    def close(self):
        self._file.close()
        if self._tb is not None:
            self._tb.close()


def read_progress(path) -> dict[str, list[float]]:
    """Columns of a ``progress.csv`` as float lists (empty cells -> NaN)."""
    with open(path, newline="") as f:
        rows = list(csv.DictReader(f))
    if not rows:
        return {}
    return {k: [float(r[k]) if r[k] not in ("", None) else math.nan for r in rows] for k in rows[0]}


def _fmt(v, spec=".4g"):
    # Not yet known (e.g. no episode has ended in the first TRPO iterations): say so, not "nan".
    return "n/a" if v is None or (isinstance(v, float) and not math.isfinite(v)) else format(v, spec)


def format_progress(m: Mapping[str, Any], algo: str) -> str:
    """One progress line: steps, steps/s, episode reward, KL (TRPO), tip error and strain."""
    parts = [f"it {int(m.get('iteration', 0)):4d}", f"steps {int(m.get('steps', 0)):>10d}",
             f"{_fmt(m.get('steps_per_sec', math.nan), '.0f')} steps/s",
             f"ep_reward {_fmt(m.get('episode_return', math.nan))}"]
    if algo == "trpo":
        parts.append(f"kl {_fmt(m.get('kl', math.nan), '.2e')}")
    for key, label in (("tip_error", "tip_err"), ("strain_abs", "|strain|"), ("strain_dev", "|strain-target|"),
                       ("distance", "dist")):
        if key in m:
            parts.append(f"{label} {_fmt(m[key], '.3e')}")
    return " | ".join(parts)


def _standard_row(m: dict, algo: str, steps_offset: int = 0, episode_length: int = 1, action_repeat: int = 1) -> dict:
    """Common column names over both trainers (plus every raw metric)."""
    row = dict(m)
    if algo == "trpo":
        for k, v in m.items():
            # the final value of each env metric over finished episodes is the one that
            # tells whether the tip settled on the target
            if k.startswith("env_final/"):
                row[k.split("/", 1)[1]] = v
    else:
        row["steps"] = int(m.get("steps", 0)) + steps_offset
        row["episode_return"] = m.get("eval/episode_reward", math.nan)
        row["steps_per_sec"] = m.get("training/sps", math.nan)
        row["wall_time"] = m.get("training/walltime", math.nan)
        row["kl"] = m.get("training/kl_mean", math.nan)
        length = m.get("eval/avg_episode_length", episode_length) or episode_length
        # brax sums each metric once per policy step (the last of its action_repeat env steps) while
        # its episode length counts env steps: the per-step mean divides by the policy steps
        decisions = length / action_repeat
        for name in ("tip_error", "strain_abs", "strain_dev", "distance", "r_pos", "r_strain"):
            if f"eval/episode_{name}" in m:
                row[name] = m[f"eval/episode_{name}"] / decisions
    return row


def _jax_info() -> dict:
    import jax

    return {"backend": jax.default_backend(), "local_devices": [str(d) for d in jax.local_devices()],
            "device_count": jax.device_count(), "process_count": jax.process_count(),
            "jax": jax.__version__, "python": platform.python_version()}


def _asdict(cfg) -> dict:
    d = dataclasses.asdict(cfg)
    return {k: (str(v) if isinstance(v, float) and not math.isfinite(v) else v) for k, v in d.items()}


def policy_meta(config: TrainJobConfig, env, steps: int, action_repeat: int = 1) -> dict:
    """Metadata stored with a policy so that ``flexjax eval`` rebuilds the same env and holds each
    action for ``action_repeat`` env steps, as in training."""
    meta = {"trainer": config.algo, "env": config.env, "seed": config.seed, "steps": int(steps),
            "action_repeat": int(action_repeat),
            "reward": config.reward, "beta": config.beta, "strain_source": config.strain_source,
            "strain_target": config.strain_target, "randomize": config.randomize,
            "obs_size": int(env.observation_size)}
    if config.env == "reach":
        arm = config.arm
        meta.update(segments=arm.segments, spring_layout=arm.spring_layout, joint_type=arm.joint_type,
                    dynamics=env.plant.dynamics, chain_sums=arm.chain_sums, margin=arm.margin,
                    calibrated=arm.calibrated,
                    episode_length=env.config.episode_length,
                    action_mode=config.action_mode)
    else:
        meta.update(episode_length=env.config.episode_length)
    return meta


def save_policy(out: pathlib.Path, snapshot, meta: dict) -> pathlib.Path:
    """``out/policy.npz`` plus the snapshot checkpoint ``out/policy/ckpt_<steps>``."""
    from flexjax.rl import export
    from flexjax.rl.agents import checkpoint as ckpt

    path = export.export_policy(out / "policy.npz", snapshot, meta=meta)
    tree = {"policy": snapshot.params, "normaliser": {"mean": snapshot.normaliser.mean, "std": snapshot.normaliser.std}}
    ckpt.save_checkpoint(out / "policy", int(meta["steps"]), tree,
                         {"kind": "policy_snapshot", **snapshot.meta(), **meta}, keep=1)
    return pathlib.Path(path)


# ------------------------------------------------------------------ run


def run_training(config: TrainJobConfig, progress_fn: Callable[[dict], None] | None = None) -> dict:
    """Train as ``config`` says and write the outputs listed in the module docstring.

    ``progress_fn`` (optional) gets each progress row (a dict). Returns the
    summary dict (also written to ``out/summary.json``), with the snapshot
    under ``'snapshot'`` (not written). ``config.float64`` traces the job in
    float64 for this call only (``jax.enable_x64``), not process-wide.
    """
    import jax

    if config.float64:
        with jax.enable_x64(True):
            return _run_training(config, progress_fn)
    return _run_training(config, progress_fn)


def _run_training(config: TrainJobConfig, progress_fn: Callable[[dict], None] | None) -> dict:
    if config.coordinator is not None:
        import jax

        jax.distributed.initialize(coordinator_address=config.coordinator, num_processes=config.num_processes,
                                   process_id=config.process_id)
    import jax

    from flexjax._util import io
    from flexjax.rl.agents import checkpoint as ckpt

    out = pathlib.Path(config.out)
    ckpt_dir = out / "checkpoints"
    writer = jax.process_index() == 0
    resume_from = _prepare_out(config, out, ckpt_dir, writer)
    env = make_env(config)
    agent_cfg = make_agent_config(config, env)
    resolved = {"job": config.to_dict(), "agent": _asdict(agent_cfg),
                "env_config": repr(env.config), "observation_size": int(env.observation_size),
                "action_size": int(env.action_size), "runtime": _jax_info(), "argv": sys.argv}
    if writer:
        out.mkdir(parents=True, exist_ok=True)
        io.write_json(out / "config.json", resolved)
    resume_iteration = int(ckpt.read_metadata(resume_from).get("iteration", 0)) if resume_from else None
    log = (ProgressLog(out / "progress.csv", out / "tb" if config.tensorboard else None,
                       resume_iteration=resume_iteration) if writer else None)
    if not config.quiet and writer:
        print(_start_line(config, env, agent_cfg), flush=True)
        note = _value_fit_note(agent_cfg) if config.algo == "trpo" else None
        if note:
            print(note, flush=True)
    t_start = time.time()
    from flexjax._util.progress import bars_enabled, progress

    # a bar of env steps on a terminal (stderr), none with quiet, off a terminal or on other processes
    quiet_bar = config.quiet or not writer
    bar = progress(total=config.timesteps, desc=f"{config.algo.upper()} {config.env}", unit="step", quiet=quiet_bar)
    bar_on = bars_enabled(quiet_bar)

    def report(row):
        # one wall-clock for both trainers (since the job started, compile included), so that
        # learning curves of TRPO and PPO compare on the same clock
        row["elapsed_s"] = time.time() - t_start
        if log is not None:
            log.write(row)
        bar.update(max(0, int(row.get("steps", 0)) - bar.n))
        bar.set_postfix_str(f"return {_fmt(row.get('episode_return', math.nan))}")
        if not config.quiet and writer:
            line = format_progress(row, config.algo)
            bar.write(line) if bar_on else print(line, flush=True)  # above the bar, not through it
        if progress_fn is not None:
            progress_fn(row)

    def over_budget(_row) -> bool:
        return config.time_budget_s is not None and time.time() - t_start >= config.time_budget_s

    try:
        if config.algo == "trpo":
            snapshot, metrics, steps = _run_trpo(config, env, agent_cfg, ckpt_dir, report, over_budget, resume_from)
        else:
            snapshot, metrics, steps = _run_ppo(config, env, agent_cfg, ckpt_dir, report, writer, over_budget,
                                                resume_from)
    finally:
        bar.close()
        if log is not None:
            log.close()
    wall = time.time() - t_start
    summary = {"algo": config.algo, "env": config.env, "steps": int(steps), "wall_time_s": wall,
               "final": {k: v for k, v in metrics.items() if k != "history" and isinstance(v, (int, float))}}
    if writer:
        save_policy(out, snapshot, policy_meta(config, env, steps, getattr(agent_cfg, "action_repeat", 1)))
        io.write_json(out / "summary.json", summary)
        _plot_progress(out, config)
        if not config.quiet and metrics.get("stopped_early"):
            print(f"time budget {config.time_budget_s:g} s reached: stopped at {steps} of "
                  f"{config.timesteps} steps", flush=True)
        if not config.quiet:
            print(f"trained {steps} steps in {wall:.1f} s; wrote {out}/: config.json, progress.csv, "
                  f"checkpoints/, policy.npz, policy/, summary.json, progress.png", flush=True)
    summary["snapshot"] = snapshot
    return summary


# what a training run writes into its folder (TrainJobConfig.overwrite)
RESULTS = ("config.json", "progress.csv", "checkpoints", "policy.npz", "policy", "summary.json", "progress.png", "tb")
# settings a resumed run must share with the run it continues (the run's provenance); the arm's are
# ArmConfig fields (config.arm)
RESUME_FIXED = ("algo", "env", "seed", "reward", "beta", "strain_source", "strain_target", "action_mode", "randomize", "episode_length")
RESUME_FIXED_ARM = ("segments", "spring_layout", "joint_type", "calibrated", "dynamics", "margin")
_TOY_FIXED = ("algo", "env", "seed", "episode_length")


def _prepare_out(config: TrainJobConfig, out: pathlib.Path, ckpt_dir: pathlib.Path, writer: bool):
    """Check the output folder before anything is built or compiled; returns the checkpoint to resume
    (None for a fresh run). Fresh: refused when ``out`` holds another run's results unless
    ``overwrite`` (which deletes them). Resume: refused without an intact checkpoint, or with settings
    that contradict the run's (:data:`RESUME_FIXED`). Removes orphan checkpoint temp folders."""
    import shutil

    from flexjax._util import io
    from flexjax.rl.agents import checkpoint as ckpt

    if writer:
        io.check_writable_dir(out, "out")
    if config.resume:
        if not ckpt.list_checkpoints(ckpt_dir):
            raise ValueError(f"resume: no checkpoint in {ckpt_dir} to resume; start a fresh run without resume")
        if writer:
            ckpt.remove_orphans(ckpt_dir)
        latest = ckpt.latest_checkpoint(ckpt_dir)  # the newest intact one; CheckpointError if none is
        _check_resume_settings(config, out, latest)
        return latest
    if ckpt.list_checkpoints(ckpt_dir) and not config.overwrite:
        raise ValueError(f"out: {out} already holds checkpoints; pass resume to continue that run, overwrite to "
                         "replace it, or choose another output folder")
    present = [n for n in RESULTS if (out / n).exists()]
    if present and not config.overwrite:
        raise ValueError(f"out: {out} already holds {', '.join(present)} of another run; pass overwrite to replace "
                         "them, or choose another output folder")
    if present and writer:
        for n in present:
            path = out / n
            shutil.rmtree(path) if path.is_dir() else path.unlink()
    return None


# settings that runs written without them had, and the value they used then: a run's saved
# settings lacking one continue (resume) and evaluate with that value, not the default
SAVED_DEFAULTS = {"strain_target": "constant"}  # r_strain centred on the source's eps_st


def read_job_settings(path: pathlib.Path, field: str) -> dict:
    """The job settings a run's ``config.json`` holds, flat: the arm's fields beside the others (a
    run written before the arm had its own config stored them flat already), and the
    :data:`SAVED_DEFAULTS` of settings it lacks. ``field`` names the setting an invalid file is
    reported under."""
    try:
        job = json.loads(pathlib.Path(path).read_text()).get("job", {})
    except (json.JSONDecodeError, UnicodeDecodeError, AttributeError) as exc:
        raise ValueError(f"{field}: {path} is not a valid config.json ({exc})") from exc
    if not isinstance(job, dict):
        raise ValueError(f"{field}: {path} is not a valid config.json (its job is not an object)")
    arm = job.get("arm") if isinstance(job.get("arm"), dict) else {}
    settings = {**arm, **{k: v for k, v in job.items() if k != "arm"}}
    if settings:
        settings.update({k: v for k, v in SAVED_DEFAULTS.items() if k not in settings})
    return settings


def resume_seed(seed: int, steps_done: int) -> int:
    """The seed a resumed PPO run hands brax (module docstring, "Resuming"): one of its own for
    each ``(seed, steps_done)``, in [0, 2**31)."""
    import numpy as np

    validate.integer("seed", seed, 0)
    validate.integer("steps_done", steps_done, 0)
    if steps_done == 0:
        return seed
    return int(np.random.SeedSequence([seed, steps_done]).generate_state(1)[0] % 2**31)


def _check_resume_settings(config: TrainJobConfig, out: pathlib.Path, latest: str) -> None:
    from flexjax.rl.agents import checkpoint as ckpt

    reach = config.env == "reach"
    fixed = RESUME_FIXED if reach else _TOY_FIXED
    want = {k: getattr(config, k) for k in fixed}
    if reach:
        want.update({k: getattr(config.arm, k) for k in RESUME_FIXED_ARM})
    source = None
    cfg_path = out / "config.json"
    saved = read_job_settings(cfg_path, "resume") if cfg_path.is_file() else {}
    if saved:
        source = str(cfg_path)
    if not saved:  # no config.json: the checkpoint's own record
        meta = ckpt.read_metadata(latest)
        saved = {"algo": meta.get("trainer", meta.get("kind") if meta.get("kind") in ALGOS else None),
                 **{k: meta[k] for k in want if k in meta and k not in ("algo", "dynamics")}}
        if meta.get("env") == "reach":
            saved.update({k: v for k, v in SAVED_DEFAULTS.items() if k not in meta})
        source = latest
    for k, v in want.items():
        if saved.get(k) is not None and saved[k] != v:
            raise ValueError(f"{k}: the run in {out} has {k}={saved[k]!r} ({source}), got {k}={v!r}; "
                             "a resumed run keeps its settings (drop the setting, or start a fresh run in another "
                             "folder)")


def _plot_progress(out: pathlib.Path, config: TrainJobConfig):
    from flexjax.viz import plots

    columns = read_progress(out / "progress.csv") if (out / "progress.csv").exists() else {}
    if columns.get("steps"):  # none when the budget ran out before the first row
        title = f"{config.algo.upper()} on {config.env}" + (f", {config.reward}" if config.env == "reach" else "")
        plots.training_progress(out / "progress.png", columns, title, algo=config.algo)


def _value_minibatches(agent_cfg) -> int:
    return max(1, agent_cfg.batch_size // agent_cfg.value_batch_size)


# Adam steps per update above which train says so: the value fit runs them one after another, however
# many envs run side by side (the published 5000 samples in minibatches of 64 take 390)
VALUE_STEPS_NOTE = 2000


def _value_fit_note(agent_cfg) -> str | None:
    steps = agent_cfg.value_epochs * _value_minibatches(agent_cfg)
    if steps <= VALUE_STEPS_NOTE:
        return None
    suggested = 2 ** max(6, round(math.log2(agent_cfg.batch_size * agent_cfg.value_epochs / 390)))
    return (f"note: the value function takes {steps} Adam steps in sequence per update ({agent_cfg.value_epochs} "
            f"epochs of {_value_minibatches(agent_cfg)} minibatches of value_batch_size="
            f"{agent_cfg.value_batch_size}); the published trainer took 390. For large batches, --agent "
            f"'{{\"value_batch_size\": {suggested}}}' takes about as many as it did")


def _start_line(config, env, agent_cfg) -> str:
    # Compiling the first iteration (PPO: the first evaluation) of a many-substep arm takes
    # minutes; say so before going quiet.
    import jax

    substeps = getattr(getattr(env, "plant", None), "substeps", None)
    arm = f", {substeps} physics substeps per step" if substeps else ""
    first = "iteration" if config.algo == "trpo" else f"evaluation (of {agent_cfg.num_evals})"
    reward = f" (reward {config.reward}, beta {config.beta:.3g})" if config.env == "reach" else ""
    if config.algo == "ppo":
        from flexjax.rl.agents import ppo

        # how many policy updates the steps buy: the figure to check when PPO stalls (docs/train.md)
        sgd = (f" (per training step {ppo.env_steps_per_training_step(agent_cfg):,} env steps, "
               f"{agent_cfg.num_updates_per_batch} epochs of {agent_cfg.num_minibatches} minibatches "
               f"of {agent_cfg.batch_size} unrolls)")
    else:
        sgd = (f" (per update {agent_cfg.batch_size:,} env steps; value function: {agent_cfg.value_epochs} epochs "
               f"of {_value_minibatches(agent_cfg)} minibatches of {agent_cfg.value_batch_size})")
    return (f"{config.algo.upper()} on {config.env}{reward}: {agent_cfg.num_envs} envs{sgd}, "
            f"{config.timesteps:.3g} steps, obs {env.observation_size}, actions {env.action_size}{arm}; "
            f"on {jax.devices()[0].device_kind} x{jax.local_device_count()}; "
            f"compiling - the first progress line follows the first {first}")


def _run_trpo(config, env, agent_cfg, ckpt_dir, report, stop_fn, resume_from=None):
    from flexjax.rl.agents import trpo

    def progress(m):
        report(_standard_row(m, "trpo"))

    snapshot, metrics = trpo.train(env, agent_cfg, num_timesteps=config.timesteps, seed=config.seed,
                                   progress_fn=progress, stop_fn=stop_fn, checkpoint_dir=ckpt_dir,
                                   resume=config.resume, resume_from=resume_from)
    iterations = -(-config.timesteps // agent_cfg.batch_size)
    return snapshot, metrics, int(metrics.get("steps", iterations * agent_cfg.batch_size))


def _ppo_template(env, agent_cfg):
    """A (normaliser, policy, value) pytree of brax PPO's structure, for loading checkpoints."""
    import jax
    import jax.numpy as jnp
    from flexjax._util.mjx_import import import_mjx

    import_mjx()  # before brax (see flexjax._util.mjx_import)
    from brax.training.acme import running_statistics, specs

    from flexjax.rl.agents import ppo

    net = ppo.make_networks(agent_cfg, int(env.observation_size), int(env.action_size), running_statistics.normalize)
    key = jax.random.PRNGKey(0)
    norm = running_statistics.init_state(specs.Array((int(env.observation_size),), jnp.dtype("float32")))
    return (norm, net.policy_network.init(key), net.value_network.init(key))


def _run_ppo(config, env, agent_cfg, ckpt_dir, report, writer, stop_fn, resume_from=None):
    from flexjax.rl.agents import checkpoint as ckpt
    from flexjax.rl.agents import ppo

    steps_done = epoch_offset = 0
    restore = None
    if config.resume:
        latest = resume_from if resume_from is not None else ckpt.latest_checkpoint(ckpt_dir)
        if latest is None:
            raise ValueError(f"resume: no checkpoint in {ckpt_dir} to resume")
        with warnings.catch_warnings():  # brax's float64 normaliser count under float32 JAX: harmless
            warnings.simplefilter("ignore", UserWarning)
            template, _ = _ppo_checkpoint_tree(env, agent_cfg, _ppo_template(env, agent_cfg))
            tree, meta = ckpt.load_checkpoint(latest, template)
        restore = tree["brax"]
        steps_done = int(meta["env_steps"])
        epoch_offset = int(meta.get("iteration", 0))
        if writer:
            print(f"resuming PPO from {latest} at {steps_done} steps (a warm start: brax's ppo.train restores "
                  "the normaliser, policy and value networks; Adam's state, the envs' episodes and the PRNG "
                  "stream start anew)", flush=True)
    remaining = config.timesteps - steps_done
    if remaining <= 0:
        raise ValueError(f"timesteps: the checkpoint already has {steps_done} steps >= timesteps={config.timesteps}")
    planned = ppo.brax_timesteps(agent_cfg, remaining)
    if planned >= 2 * remaining and writer:
        print(f"note: brax PPO trains {planned} env steps for timesteps={remaining}: whole training steps of "
              f"{ppo.env_steps_per_training_step(agent_cfg)} (batch_size x unroll_length x num_minibatches x "
              f"action_repeat), at least one in each of its {ppo.training_epochs(agent_cfg)} epochs "
              "(num_evals - 1); lower those in --agent for a shorter run", flush=True)
    epochs = [epoch_offset]

    def policy_params_fn(step, make_policy, params):
        if step == 0 or not writer:
            return
        _check_ppo_params(params, epochs[0] + 1, ckpt_dir)  # before this epoch's checkpoint
        epochs[0] += 1
        if epochs[0] % config.checkpoint_every == 0:
            _save_ppo(ckpt_dir, env, agent_cfg, config, params, steps_done + int(step), epochs[0])

    def progress(m):
        if int(m.get("steps", 0)) == 0 and steps_done:
            return  # brax's initial eval of a resumed run repeats the checkpoint's last row
        _check_ppo_losses(m, epochs[0], ckpt_dir)
        row = _standard_row(m, "ppo", steps_done, env_episode_length(env), agent_cfg.action_repeat)
        # brax reports after its policy_params_fn hook, so epochs[0] is this epoch's number
        row["iteration"] = epochs[0] if int(m.get("steps", 0)) else 0
        report(row)

    snapshot, metrics, _, params = ppo.train_ppo(env, agent_cfg, num_timesteps=remaining,
                                                 seed=resume_seed(config.seed, steps_done),
                                                 progress_fn=progress, return_brax=True,
                                                 policy_params_fn=policy_params_fn, restore_params=restore,
                                                 stop_fn=stop_fn)
    steps = steps_done + int(metrics.get("steps", remaining))
    if writer:
        _save_ppo(ckpt_dir, env, agent_cfg, config, params, steps, epochs[0])
    return snapshot, metrics, steps


def _kept(ckpt_dir) -> str:
    from flexjax.rl.agents import checkpoint as ckpt

    if ckpt_dir is None:
        return ""
    try:
        last = ckpt.latest_checkpoint(ckpt_dir)
    except ValueError:
        last = None
    return f"; kept the last finite checkpoint {last}" if last else "; no checkpoint was written"


def _check_ppo_params(params, epoch: int, ckpt_dir) -> None:
    """PPO: every (normaliser, policy, value) parameter finite after an epoch, else NonFiniteError."""
    import jax
    import numpy as np

    from flexjax._util.errors import NonFiniteError

    for name, part in zip(("normaliser", "policy parameters", "value parameters"), params):
        leaves = [np.asarray(x) for x in jax.device_get(jax.tree_util.tree_leaves(part))]
        if not all(np.all(np.isfinite(x)) for x in leaves if x.dtype.kind == "f"):
            raise NonFiniteError(f"training diverged at epoch {epoch}: PPO {name} hold NaN or inf{_kept(ckpt_dir)}. "
                                 "Lower learning_rate / reward_scaling (--agent) and start again",
                                 what=name, iteration=epoch)


def _check_ppo_losses(m: Mapping[str, Any], epoch: int, ckpt_dir) -> None:
    """PPO: brax's training losses and gradient metrics of an epoch finite, else NonFiniteError."""
    from flexjax._util.errors import NonFiniteError

    for k, v in m.items():
        if k.startswith("training/") and ("loss" in k or "grad" in k) and isinstance(v, float) and not math.isfinite(v):
            raise NonFiniteError(f"training diverged at epoch {epoch}: {k} is {v!r}{_kept(ckpt_dir)}. "
                                 "Lower learning_rate / reward_scaling (--agent) and start again",
                                 what=k, iteration=epoch)


def _ppo_checkpoint_tree(env, agent_cfg, params):
    """A PPO checkpoint's tree: brax's raw params (for resume) and their policy snapshot (for export).
    Of :func:`_ppo_template`'s params it is the template that loads a checkpoint."""
    from flexjax.rl.agents import ppo

    snap = ppo.brax_params_to_snapshot(params, int(env.action_size), agent_cfg)
    tree = {"brax": params, "policy": snap.params,
            "normaliser": {"mean": snap.normaliser.mean, "std": snap.normaliser.std}}
    return tree, snap


def _save_ppo(ckpt_dir, env, agent_cfg, config, params, steps, epoch):
    """A PPO checkpoint (:func:`_ppo_checkpoint_tree`) with its metadata."""
    from flexjax.rl.agents import checkpoint as ckpt

    tree, snap = _ppo_checkpoint_tree(env, agent_cfg, params)
    meta = {"kind": "ppo", "env_steps": int(steps), "iteration": int(epoch), **snap.meta(),
            **policy_meta(config, env, steps, agent_cfg.action_repeat),
            "config": _asdict(agent_cfg)}
    ckpt.save_checkpoint(ckpt_dir, int(steps), tree, meta, keep=3)


__all__ = ["TrainJobConfig", "run_training", "make_env", "make_agent_config", "ProgressLog", "read_progress",
           "format_progress", "save_policy", "policy_meta", "read_job_settings", "resume_seed", "ALGOS", "ENVS",
           "REWARDS", "BETA_RANGE", "SAVED_DEFAULTS"]
