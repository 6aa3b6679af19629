"""Evaluate a trained reach policy on the nominal arm and on held-out arms.

:func:`load_policy` reads a policy from a ``policy.npz``
(:func:`flexjax.rl.export.export_policy`), a training output folder, or any
checkpoint written by ``flexjax train`` (TRPO training states, PPO
checkpoints, policy snapshots), without needing a template pytree: leaves are
found by their stored key paths.

:func:`evaluate_policy` rolls out the *deterministic* policy
(:func:`flexjax.rl.agents.networks.deterministic_action`) for full episodes:

* ``episodes`` episodes on the nominal arm (random targets, no sensor noise);
* ``held_out`` episodes on arms drawn by
  :func:`flexjax.rl.envs.randomize.held_out_set` (every factor at or beyond the
  edge of its training range) with the held-out sensor noise
  (:func:`~flexjax.rl.envs.randomize.held_out_noise`), via
  :meth:`ReachEnv.reset_with_params`.

Reported per set (means over episodes, plus per-episode arrays):

``final_tip_error``
    ‖e − g‖ at the last step, m.
``strain_dev_rms``, ``strain_dev_band``
    the post-settle root strain (the last ``1 - settle_fraction`` of the
    episode) as its deviation from the pose's static strain ε_pose, the
    reward channel's strain of the episode's arm at rest with its tip on the
    target (:meth:`~flexjax.rl.envs.reach.ReachEnv.static_strain`, whatever the
    policy's ``strain_target``): the RMS of ε − ε_pose over that window, and
    the band max |ε − ε_pose| it stays within. An arm settled on its target
    scores 0 on both; the scripted baseline, whose tip sags below the target,
    keeps the offset of its own rest pose.
``strain_rms``
    RMS of ε − ε_st, the source's constant, over the same window (the
    quantity R13/R14 rewarded with ``strain_target='constant'``).
``strain_vib_rms``
    RMS of ε about its own mean over the same window: residual vibration.
``success_rate``
    fraction of episodes with final tip error < ``success_tol`` (and no
    divergence); ``settled_rate``: tip error < ``success_tol`` throughout the
    post-settle window.
``episode_return``
    sum of the env's reward.
``tip_error_episode_mean``
    ‖e − g‖ averaged over the episode, m: how fast the tip got there.
``r_pos_episode_mean``, ``r_strain_episode_mean``
    the reward's two terms (docs/train.md) averaged over the episode (reach env):
    which of them a return comes from. R14 multiplies them, so a policy can
    out-earn the baseline by holding ε near ε_st while it approaches slowly.

Beside them, ``baseline``: the same metrics of :func:`servo_baseline_action`
(a scripted servo move to the target's joint angles, no vibration control) on
the nominal episodes' targets, the yardstick a learned policy should beat.

Episodes that end early because the simulation diverged (the env's
non-finite termination) count as failures with NaN errors.
"""

from __future__ import annotations

import dataclasses
import math
import pathlib
from typing import Any

import numpy as np

from flexjax._util import validate


ACTION_RULES = ("mean", "expected", "sampled")  # networks.ACTION_RULES, and sampling (evaluation only)


@dataclasses.dataclass(frozen=True)
class EvalConfig:
    """Evaluation settings.

    Attributes:
      episodes: episodes on the nominal arm.
      held_out: held-out arms (one episode each); 0 for none.
      seed: PRNG seed of targets and of the held-out draw.
      success_tol: m, final tip error counted as a success.
      settle_fraction: the post-settle window starts at this fraction of the episode.
      held_out_noise: add the held-out sensor noise on the held-out arms.
      action_repeat: env steps each policy action is held for, as in training
        (brax PPO's ``action_repeat``; ``flexjax eval`` takes it from the policy).
      action_rule: ``"mean"`` (the policy's deterministic action as trained, what
        ``flexjax export`` deploys by default), ``"expected"`` (TRPO only: the mean
        of the clipped sampled action, :func:`~flexjax.rl.agents.networks.with_action_rule`)
        or ``"sampled"`` (TRPO only: the training-time action, noise seeded by ``seed``).
      render_episodes: the first this many episodes of each set (reach env) keep their joint
        trajectories (``qpos`` every control step, float32) and their arm's MJCF, for
        ``flexjax render --from eval``; 0 keeps none (and records none: a large batch of episodes
        records ``qpos`` for all of them on the device before the first ones are kept).
    """

    episodes: int = 16
    held_out: int = 8
    seed: int = 0
    success_tol: float = 0.02
    settle_fraction: float = 0.5
    held_out_noise: bool = True
    action_repeat: int = 1
    action_rule: str = "mean"
    render_episodes: int = 4

    def __post_init__(self):
        validate.integer("episodes", self.episodes, 1)
        validate.choice("action_rule", self.action_rule, ACTION_RULES)
        validate.integer("action_repeat", self.action_repeat, 1)
        validate.integer("held_out", self.held_out, 0)
        validate.integer("seed", self.seed, 0, 2**31 - 1)
        validate.integer("render_episodes", self.render_episodes, 0)
        validate.positive("success_tol", self.success_tol)
        validate.in_range("settle_fraction", self.settle_fraction, 0.0, 1.0, hi_open=True)


# ------------------------------------------------------------- loading


def _read_leaves(ckpt_path: pathlib.Path) -> tuple[dict[str, np.ndarray], dict]:
    from flexjax.rl.agents import checkpoint as ckpt

    paths, leaves, meta = ckpt.read_leaves(ckpt_path)  # verified against its manifest
    return dict(zip(paths, leaves)), meta


def _resolve_checkpoint(path: pathlib.Path) -> pathlib.Path:
    """A ``ckpt_*`` folder from a checkpoint, a folder of checkpoints or a training output folder
    (the newest intact one; damaged newer ones are skipped with a warning)."""
    from flexjax.rl.agents import checkpoint as ckpt

    if (path / "meta.json").is_file():
        return path
    errors = []
    for root in (path, path / "policy", path / "checkpoints"):
        try:
            latest = ckpt.latest_checkpoint(root)
        except ckpt.CheckpointError as exc:  # all damaged here: try the next place
            errors.append(exc)
            continue
        if latest is not None:
            return pathlib.Path(latest)
    if errors:
        raise errors[0]
    raise ValueError(f"checkpoint: no checkpoint under {path} (expected ckpt_*/ with meta.json, or a "
                     "training folder with policy/ or checkpoints/)")


def _run_meta(ckpt_path: pathlib.Path) -> dict:
    """Env settings of the run a checkpoint belongs to, from its ``config.json`` (if found)."""
    for parent in (ckpt_path.parent.parent, ckpt_path.parent):
        cfg = parent / "config.json"
        if cfg.is_file():
            from flexjax.rl.train import read_job_settings

            job = read_job_settings(cfg, "policy")
            keys = ("env", "reward", "beta", "strain_source", "strain_target", "segments", "spring_layout", "calibrated",
                    "episode_length", "action_mode", "randomize", "seed")
            return {"trainer": job.get("algo"), **{k: job[k] for k in keys if k in job and job[k] is not None}}
    return {}


def snapshot_from_checkpoint(path) -> tuple[Any, dict]:
    """``(PolicySnapshot, meta)`` from a flexjax checkpoint (see module docstring)."""
    from flexjax.rl.agents import networks as nets

    # numpy leaves (not jnp): they keep their stored float64 whether or not JAX runs in x64
    ckpt_path = _resolve_checkpoint(pathlib.Path(path))
    leaves, meta = _read_leaves(ckpt_path)
    if any(p.startswith(".policy_params") for p in leaves):  # a TRPO TrainState
        prefix, norm_keys = ".policy_params", (".normaliser.mean", ".normaliser.std")
        cfg = meta.get("config", {})
        obs_clip = cfg.get("obs_clip", math.inf)
        static = {"activation": cfg.get("activation", "relu"), "action_transform": "clip",
                  "obs_clip": math.inf if obs_clip == "inf" else float(obs_clip)}
        meta = {**_run_meta(ckpt_path), "trainer": "trpo", "steps": meta.get("env_steps"), **meta}
    elif any(p.startswith("['policy']") for p in leaves):  # policy snapshot or PPO checkpoint
        prefix, norm_keys = "['policy']", ("['normaliser']['mean']", "['normaliser']['std']")
        static = {k: meta[k] for k in ("activation", "action_transform", "obs_clip") if k in meta}
        meta = {**_run_meta(ckpt_path), **meta}
    else:
        raise ValueError(f"checkpoint: {ckpt_path} holds no policy (unknown layout)")
    mean, std = leaves[norm_keys[0]], leaves[norm_keys[1]]
    n_layers = sum(1 for p in leaves if p.startswith(prefix + "['layers']") and p.endswith("['w']"))
    w = [leaves[f"{prefix}['layers'][{i}]['w']"] for i in range(n_layers)]
    b = [leaves[f"{prefix}['layers'][{i}]['b']"] for i in range(n_layers)]
    if w[0].ndim == 3:  # pmap-ed TRPO state: replicated over a leading device axis
        w, b, mean, std = [x[0] for x in w], [x[0] for x in b], mean[0], std[0]
    params = {"layers": [{"w": np.asarray(wi), "b": np.asarray(bi)} for wi, bi in zip(w, b)]}
    log_std_key = f"{prefix}['log_std']"
    if log_std_key in leaves:
        ls = leaves[log_std_key]
        params["log_std"] = np.asarray(ls[0] if ls.ndim == 2 else ls)
    action_size = int(meta.get("action_size", w[-1].shape[-1]))
    norm = nets.NormaliserState(count=np.zeros(()), mean=np.asarray(mean), summed_var=np.zeros_like(np.asarray(mean)),
                                std=np.asarray(std))
    obs_clip = static.get("obs_clip", math.inf)
    snap = nets.PolicySnapshot(params=params, normaliser=norm, action_size=action_size,
                               activation=static.get("activation", "relu"),
                               action_transform=static.get("action_transform", "clip"),
                               obs_clip=math.inf if obs_clip in ("inf", None) else float(obs_clip))
    meta = dict(meta, checkpoint=str(ckpt_path))
    return snap, meta


def snapshot_from_npz(path) -> tuple[Any, dict]:
    """``(PolicySnapshot, meta)`` from an exported ``policy.npz``."""
    from flexjax.rl.agents import networks as nets
    from flexjax.rl.export import NumpyPolicy

    pol = NumpyPolicy(path)
    if np.any(pol.action_low != -1.0) or np.any(pol.action_high != 1.0):
        raise ValueError(f"policy: {path} has an action box other than [-1, 1]; evaluation expects the env's")
    params = {"layers": [{"w": np.asarray(w), "b": np.asarray(b)} for w, b in pol.layers]}
    if pol.log_std is not None:
        params["log_std"] = np.asarray(pol.log_std)
    norm = nets.NormaliserState(count=np.zeros(()), mean=np.asarray(pol.obs_mean),
                                summed_var=np.zeros_like(np.asarray(pol.obs_mean)), std=np.asarray(pol.obs_std))
    snap = nets.PolicySnapshot(params=params, normaliser=norm, action_size=pol.action_size,
                               activation=pol.activation, action_transform=pol.action_transform,
                               obs_clip=pol.obs_clip)
    return snap, dict(pol.meta, policy=str(path))


def load_policy(path) -> tuple[Any, dict]:
    """``(PolicySnapshot, meta)`` from a ``.npz``, a training folder or a checkpoint."""
    p = pathlib.Path(path)
    if p.is_file():
        if p.suffix != ".npz":
            raise ValueError(f"policy: expected a .npz file or a folder, got {p}")
        return snapshot_from_npz(p)
    if not p.is_dir():
        raise ValueError(f"policy: {p} does not exist")
    if (p / "policy.npz").is_file():
        return snapshot_from_npz(p / "policy.npz")
    return snapshot_from_checkpoint(p)


def make_eval_env(meta: dict, env: str | None = None, segments: int | None = None):
    """The env a policy was trained on (nominal arm, no randomisation), from its metadata."""
    env = env or meta.get("env", "reach")
    validate.choice("env", env, ("reach", "toy"))
    if env == "toy":
        from flexjax.rl.envs.toy import PointMassConfig, PointMassReach

        return PointMassReach(PointMassConfig(episode_length=int(meta.get("episode_length", 50))))
    from flexjax.rl.envs import rewards as rw
    from flexjax.rl.envs.reach import ReachConfig, ReachEnv

    from flexjax.plants.arm_config import ArmConfig

    arm = ArmConfig(segments=int(segments or meta.get("segments", 5)),
                    spring_layout=meta.get("spring_layout", "uniform"),
                    joint_type=meta.get("joint_type", "hinge2"),
                    dynamics=meta.get("dynamics", "mjx"),
                    chain_sums=meta.get("chain_sums", "reduce"),
                    margin=float(meta.get("margin", 0.5)),  # the physics step the policy was trained at
                    calibrated=bool(meta.get("calibrated", False)))
    rc = ReachConfig(arm=arm,
                     episode_length=int(meta.get("episode_length", 500)),
                     action_mode=meta.get("action_mode", "target_increment"),
                     reward=rw.RewardConfig(kind=meta.get("reward", "r14"), beta=float(meta.get("beta", 2.5e5)),
                                            # metadata without it: the policy was trained on 'torque'
                                            strain_source=meta.get("strain_source", "torque"),
                                            # metadata without it: the policy was trained on the constant target
                                            strain_target=meta.get("strain_target", "constant")))
    return ReachEnv(rc)


# ------------------------------------------------------------ rollouts


def servo_baseline_action(env, state):
    """The scripted reference controller of a reach env in a target action mode.

    It is told the target's joint angles (``pipeline_state.target_angles``,
    which no policy observes) and moves the servo target to them as fast as the
    action allows: at the full increment rate (``'target_increment'``) or at
    once (``'target_position'``). No vibration control: what it leaves is the
    arm's own swing. A trained policy is judged against it on the same targets.
    """
    import jax.numpy as jnp

    c, ps = env.config, state.pipeline_state
    if c.action_mode == "target_increment":
        return jnp.clip((ps.target_angles - ps.command) / c.max_increment, -1.0, 1.0)
    if c.action_mode == "target_position":
        return jnp.clip(ps.target_angles / c.command_limit, -1.0, 1.0)
    raise ValueError(f"action_mode: the servo baseline needs a target mode, got {c.action_mode!r}")


def has_servo_baseline(env) -> bool:
    """Whether :func:`servo_baseline_action` applies (the reach env in a target action mode)."""
    return hasattr(env, "reset_with_params") and env.config.action_mode != "torque"


SAMPLING_STREAM = 0x5A11  # fold_in tag of an episode's action-noise key (rollout(sample=True))


class _EpisodeView:
    """An env as a plant of the rollout engine (:func:`flexjax.control.closed_loop.closed_loop`): its
    step is the env's, its observation the env state itself (for the policy) and what an episode
    records of it (``record(state)``, reward, done, truncation)."""

    def __init__(self, env, record):
        self.env, self.record = env, record
        self.action_size = int(env.action_size)

    def step(self, params, state, action):
        return self.env.step(state, action)

    def observe(self, params, state):
        import jax.numpy as jnp

        out = self.record(state)
        out.update(state=state, reward=state.reward, done=state.done,
                   truncation=jnp.asarray(state.info.get("truncation", 0.0)))
        return out


def rollout(env, snapshot, keys, params=None, noise=None, action_repeat: int = 1,
            controller=None, sample: bool = False, keep_qpos: int = 0) -> dict[str, np.ndarray]:
    """Deterministic-policy episodes, batched over ``keys`` [B] (and ``params`` [B], reach only).

    The policy acts at steps 0, ``action_repeat``, 2 ``action_repeat``, ...; its
    action is held in between (as brax's training wrapper does).
    ``controller(env, state) -> action`` replaces the policy (``snapshot`` is
    then ignored), e.g. :func:`servo_baseline_action`.

    Returns numpy arrays: ``tip`` [B, T, D] (m; D = 3 reach, 2 toy), ``target``
    [B, D], ``reward`` [B, T], ``done`` [B, T], ``truncation`` [B, T], and for
    the reach env ``strain`` [B, T] (the reward's strain channel),
    ``strain_links`` [B, T, nl, 2], ``strain_pose`` [B] (the channel's static
    strain at rest on the target, :meth:`~flexjax.rl.envs.reach.ReachEnv.static_strain`)
    and ``strain_target`` [B] (what the reward centred r_strain on). T = the
    env's episode length. With ``keep_qpos`` = K > 0 (reach env), also ``qpos``
    [K, T, nq] float32: the MuJoCo joint positions after every step of the first
    K episodes (what :mod:`flexjax.viz.render` draws; row t is the state whose
    tip is ``tip[:, t]``).
    """
    run = _episodes(env, None if controller else snapshot, action_repeat, controller, sample, keep_qpos)
    return run(keys, params, noise, scripted=controller is not None)


def _episodes(env, snapshot, action_repeat: int, controller, sample: bool, keep_qpos: int):
    """:func:`rollout`'s episodes as one jitted program, ``run(keys, params=None, noise=None,
    scripted=False)``. With both a ``snapshot`` and a ``controller`` the program holds both and
    ``scripted`` picks one when it runs: a policy and its scripted baseline on the same episodes share
    one trace and one compile. The controller acts every step, the policy every ``action_repeat``."""
    import jax
    import jax.numpy as jnp

    from flexjax.control.base import Controller
    from flexjax.control.closed_loop import closed_loop
    from flexjax.rl.agents import networks as nets

    steps = int(env.config.episode_length)
    if snapshot is None and controller is None:
        raise ValueError("rollout: needs a policy snapshot or a controller")
    if snapshot is not None and int(env.observation_size) != snapshot.obs_size:
        raise ValueError(f"policy: expects observations of size {snapshot.obs_size}, the env gives "
                         f"{int(env.observation_size)} (different env or arm?)")
    reach = hasattr(env, "reset_with_params")
    validate.integer("keep_qpos", keep_qpos, 0)
    if keep_qpos and not reach:
        raise ValueError("keep_qpos: joint trajectories need the reach env (the toy env has no arm)")

    def record(state):
        if reach:
            from flexjax.rl.envs import rewards as rw

            y = env.plant.observe(state.info["params"], state.pipeline_state.arm)
            out = {"tip": y["tip"], "strain": rw.strain_channel(env.config.reward, y), "strain_links": y["strain"],
                   "r_pos": state.metrics["r_pos"], "r_strain": state.metrics["r_strain"]}
            if keep_qpos:
                out["qpos"] = state.pipeline_state.arm.data.qpos.astype(jnp.float32)
            return out
        return {"tip": state.pipeline_state.pos}

    def episode(snap, scripted, key, prm, nz):
        state = env.reset(key) if prm is None else env.reset_with_params(key, prm, nz)
        noise_key = jax.random.fold_in(key, SAMPLING_STREAM)  # sample=True: the action noise, apart from the reset's

        def policy(s, t):
            if sample:
                return nets.sampled_action(snap, s.obs, jax.random.fold_in(noise_key, t))
            return nets.deterministic_action(snap, s.obs)

        if controller is None:
            choose, repeat = policy, action_repeat
        elif snap is None:
            choose, repeat = (lambda s, t: controller(env, s)), 1
        else:  # both: `scripted` (not batched, so a real branch) picks one for the whole batch
            def choose(s, t):
                return jax.lax.cond(scripted, lambda: controller(env, s), lambda: policy(s, t))

            repeat = jnp.where(scripted, 1, action_repeat)

        def act(_, held, y, t):  # the policy's (or controller's) action every `repeat` steps, else held
            s = y["state"]
            a = jax.lax.cond(t % repeat == 0, lambda: choose(s, t), lambda: held)
            return a, a

        no_action = jnp.zeros(int(env.action_size), state.obs.dtype)
        view = _EpisodeView(env, record)
        # the rollout engine observes before each step; a trajectory row is the state after it
        final, ys, _ = closed_loop(view, None, Controller(lambda _: no_action, act), None, state, jnp.arange(steps),
                                   final_state=True)
        last = view.observe(None, final)
        traj = {k: jnp.concatenate([ys[k][1:], last[k][None]]) for k in last if k != "state"}
        ps = state.pipeline_state
        traj["target"] = ps.target
        if reach:
            traj["strain_target"] = ps.strain_target
            traj["strain_pose"] = (ps.strain_target if env.config.reward.strain_target == "pose" else
                                   env.static_strain(state.info["params"], ps.target_angles, ps.target, "pose"))
        return traj

    from flexjax._util.xla_flags import compiler_options

    # XLA:CPU fusion for the chain step and the toy env (flexjax._util.xla_flags; None keeps it off for mjx.step)
    opts = compiler_options(getattr(env, "plant", None))

    def kept(out):  # only the first keep_qpos episodes' joint trajectories leave the device
        if keep_qpos:
            out = dict(out, qpos=out["qpos"][:keep_qpos])
        return out

    # params None (the env's own arms) or [B]; noise shared by the batch
    fn = jax.jit(lambda snap, scripted, k, p, nz: kept(jax.vmap(lambda ki, pi: episode(snap, scripted, ki, pi, nz))(
        k, p)), compiler_options=opts)

    def run(keys, params=None, noise=None, scripted: bool = False):
        if params is not None and not reach:
            raise ValueError("held_out: perturbed arms need the reach env")
        validate.integer("keep_qpos", keep_qpos, 0, len(keys))
        out = fn(snapshot, jnp.asarray(bool(scripted)), keys, params, noise)
        return {k: np.asarray(v) for k, v in jax.device_get(out).items()}

    return run


def summarize(traj: dict, config: EvalConfig, eps_st: float = 0.0) -> dict:
    """Per-episode and mean metrics of :func:`rollout` output (see module docstring)."""
    T = traj["reward"].shape[1]
    start = int(config.settle_fraction * T)
    err = np.linalg.norm(traj["tip"] - traj["target"][:, None, :], axis=-1)  # [B, T]
    # the env ends an episode early only when the simulation diverged
    diverged = np.any((traj["done"][:, :-1] > 0) & (traj["truncation"][:, :-1] == 0), axis=1) | ~np.all(
        np.isfinite(err), axis=1)
    final = np.where(diverged, np.nan, err[:, -1])
    settled = ~diverged & np.all(err[:, start:] < config.success_tol, axis=1)
    success = ~diverged & (final < config.success_tol)
    res = {
        "episodes": int(err.shape[0]),
        "final_tip_error": _nanmean(final),
        "final_tip_error_median": float(np.nanmedian(final)) if np.any(np.isfinite(final)) else math.nan,
        "final_tip_error_max": float(np.nanmax(final)) if np.any(np.isfinite(final)) else math.nan,
        "success_rate": float(np.mean(success)),
        "settled_rate": float(np.mean(settled)),
        "diverged": int(np.sum(diverged)),
        "episode_return": _nanmean(np.where(diverged, np.nan, traj["reward"].sum(axis=1))),
        "per_episode": {"final_tip_error": final, "success": success.astype(int)},
        # how the whole episode went, not just its end: a policy can finish near the target after a slow
        # approach, and R14's product rewards time spent near eps_st as much as time near the target
        "tip_error_episode_mean": _nanmean(np.where(diverged, np.nan, err.mean(axis=1))),
    }
    for term in ("r_pos", "r_strain"):
        if term in traj:
            res[f"{term}_episode_mean"] = _nanmean(np.where(diverged, np.nan, traj[term].mean(axis=1)))
    if "strain" in traj:
        s = traj["strain"][:, start:]
        rms = np.where(diverged, np.nan, np.sqrt(np.mean((s - eps_st) ** 2, axis=1)))
        vib = np.where(diverged, np.nan, np.std(s, axis=1))
        res.update(strain_rms=_nanmean(rms), strain_vib_rms=_nanmean(vib))
        res["per_episode"].update(strain_rms=rms, strain_vib_rms=vib)
    if "strain_pose" in traj:  # deviation from the pose's static strain (module docstring)
        dev = traj["strain"][:, start:] - traj["strain_pose"][:, None]
        dev_rms = np.where(diverged, np.nan, np.sqrt(np.mean(dev**2, axis=1)))
        band = np.where(diverged, np.nan, np.max(np.abs(dev), axis=1))
        res.update(strain_dev_rms=_nanmean(dev_rms), strain_dev_band=_nanmean(band),
                   strain_dev_rms_median=_nanmedian(dev_rms), strain_dev_band_max=_nanmax(band))
        res["per_episode"].update(strain_dev_rms=dev_rms, strain_dev_band=band, strain_pose=traj["strain_pose"])
    return res


def _nanmean(x) -> float:
    x = np.asarray(x, float)
    return float(np.nanmean(x)) if np.any(np.isfinite(x)) else math.nan


def _nanmedian(x) -> float:
    x = np.asarray(x, float)
    return float(np.nanmedian(x)) if np.any(np.isfinite(x)) else math.nan


def _nanmax(x) -> float:
    x = np.asarray(x, float)
    return float(np.nanmax(x)) if np.any(np.isfinite(x)) else math.nan


def _check_held_out_step(env, arms) -> None:
    """Warn (naming the arms) when held-out arms, which lie beyond the training ranges, need a smaller
    physics step than the eval env takes: their results then carry the step's error."""
    import warnings

    check = getattr(getattr(env, "plant", None), "check_params", None)
    if check is None:
        return
    bad = []
    n = len(np.asarray(arms.tip_mass))
    for i in range(n):
        try:
            check(jax_tree_index(arms, i), what=f"held-out arm {i}")
        except ValueError as exc:
            bad.append(str(exc))
    if bad:
        warnings.warn(f"{len(bad)} of {n} held-out arms need a smaller physics step than the eval env takes; their "
                      f"scores carry that error ({bad[0]})", RuntimeWarning, stacklevel=3)


def jax_tree_index(tree, i):
    import jax

    return jax.tree_util.tree_map(lambda x: np.asarray(x)[i], tree)


def arm_mjcf(env, params=None) -> str:
    """The MJCF of the reach env's arm with ``params`` (default: the env's nominal params): the model
    that :func:`flexjax.viz.render.render_frames` draws a kept ``qpos`` trajectory on."""
    from flexjax.model.mjcf import build_xml

    plant = env.plant
    return build_xml(plant.spec, env.params if params is None else params, timestep=plant.physics_dt)


def evaluate_policy(snapshot, env, config: EvalConfig | None = None, quiet: bool = False) -> dict:
    """Nominal and held-out evaluation. Returns ``{'nominal': summary, 'held_out': summary | None,
    'baseline': summary | None, 'trajectories': {'nominal': traj, 'held_out': traj | None}, 'dt': s,
    'eps_st': ...}``; ``baseline`` is :func:`servo_baseline_action` on the nominal episodes' targets
    (reach env in a target action mode; else None). In the reach env the first
    ``config.render_episodes`` episodes of each set keep ``qpos`` [K, T, nq] (float32) and ``mjcf``
    (their arm's MJCF, :func:`arm_mjcf`: [1], the nominal arm of every episode, or [K], one per held-out
    arm) for ``flexjax render --from eval``; every episode records its ``qpos`` on the device, the first
    K leave it. A progress bar
    (:func:`flexjax._util.progress.progress`) counts the sets' rollouts unless ``quiet``."""
    import jax

    from flexjax._util.progress import progress

    config = config or EvalConfig()
    reach = hasattr(env, "reset_with_params")
    if config.held_out and not reach:
        raise ValueError(f"held_out: perturbed arms need the reach env, got held_out={config.held_out} "
                         "with the toy env (use 0)")
    from flexjax.rl.agents import networks as nets

    sample = config.action_rule == "sampled"
    if sample:
        nets.require_clipped_gaussian(snapshot, "sampled")
    else:
        snapshot = nets.with_action_rule(snapshot, config.action_rule)  # refuses a policy it does not apply to
    eps_st = float(env.config.reward.eps_st) if reach else 0.0
    dt = float(env.dt) if reach else float(env.config.dt)
    keep = (lambda n: min(config.render_episodes, n)) if reach else (lambda n: 0)
    nominal_xml = arm_mjcf(env) if reach and config.render_episodes else None
    sets = ["nominal"] + (["baseline"] if has_servo_baseline(env) else []) + (["held_out"] if config.held_out else [])
    key = jax.random.PRNGKey(config.seed)
    k_nom, k_held = jax.random.split(key)
    nominal_keys = jax.random.split(k_nom, config.episodes)
    with progress(total=len(sets), desc="eval", unit="set", quiet=quiet) as bar:
        bar.set_postfix_str(f"nominal: {config.episodes} episodes (compiling)")
        # the policy and the scripted baseline on the nominal episodes: one program, one compile
        nominal = _episodes(env, snapshot, config.action_repeat,
                            servo_baseline_action if has_servo_baseline(env) else None, sample, keep(config.episodes))
        traj = nominal(nominal_keys)
        if keep(config.episodes):
            traj["mjcf"] = np.array([nominal_xml])  # one arm for every nominal episode
        bar.update()
        results = {"nominal": summarize(traj, config, eps_st), "held_out": None, "baseline": None, "dt": dt,
                   "eps_st": eps_st, "trajectories": {"nominal": traj, "held_out": None},
                   "config": dataclasses.asdict(config)}
        if has_servo_baseline(env):  # the scripted reference on the nominal episodes' targets
            bar.set_postfix_str(f"servo baseline: {config.episodes} episodes")
            base = nominal(nominal_keys, scripted=True)
            if keep(config.episodes):
                base["mjcf"] = np.array([nominal_xml])
            bar.update()
            results["baseline"] = summarize(base, config, eps_st)
            results["trajectories"]["baseline"] = base
        if config.held_out:
            from flexjax.rl.envs import randomize as rnd

            rcfg = env.config.randomization
            arms = rnd.held_out_set(env.params, rcfg, config.held_out, seed=config.seed)
            noise = rnd.held_out_noise(rcfg) if config.held_out_noise else None
            _check_held_out_step(env, arms)
            bar.set_postfix_str(f"held-out: {config.held_out} arms")
            traj_h = rollout(env, snapshot, jax.random.split(k_held, config.held_out), params=arms, noise=noise,
                             action_repeat=config.action_repeat, sample=sample, keep_qpos=keep(config.held_out))
            if keep(config.held_out):
                traj_h["mjcf"] = np.array([arm_mjcf(env, jax_tree_index(arms, i)) for i in range(keep(config.held_out))])
            bar.update()
            results["held_out"] = summarize(traj_h, config, eps_st)
            results["trajectories"]["held_out"] = traj_h
            results["held_out_arms"] = {f: np.asarray(getattr(arms, rnd.FACTORS[f][0])) for f in rnd.FACTORS}
    return results


# --------------------------------------------------------------- report


def plot_episode(out: pathlib.Path, name: str, traj: dict, index: int, dt: float, eps_st: float) -> list:
    """Tip trajectory (each component vs time, target dashed) and root strain vs time of one episode."""
    from flexjax.viz.plots import figure
    from flexjax._util.io import save_figure

    T = traj["tip"].shape[1]
    t = dt * np.arange(1, T + 1)
    tip, target = traj["tip"][index], traj["target"][index]
    D = tip.shape[-1]
    fig, axes = figure(D, 1, size=(7, 2.0 * D))
    for j, label in zip(range(D), "xyz"):
        ax = axes[j, 0]
        ax.plot(t, tip[:, j], label=f"tip e{label}")
        ax.axhline(target[j], ls="--", color="k", lw=0.9, label=f"target g{label}")
        ax.set_ylabel(f"e{label} [m]")
        ax.grid(alpha=0.3)
        ax.legend(loc="best", fontsize=7)
    axes[-1, 0].set_xlabel("time [s]")
    axes[0, 0].set_title(f"{name}: tip position, episode {index}")
    paths = [save_figure(fig, out / f"tip_{name}.png")]
    if "strain" in traj:
        fig, axes = figure(1, 1, size=(7, 2.6))
        ax = axes[0, 0]
        ax.plot(t, traj["strain"][index], label="root strain ε (link 1)")
        if "strain_pose" in traj:
            ax.axhline(traj["strain_pose"][index], ls="--", color="k", lw=0.9, label="static strain at the target pose")
        ax.axhline(eps_st, ls=":", color="0.5", lw=0.9, label="ε_st (source's constant)")
        ax.set_xlabel("time [s]")
        ax.set_ylabel("strain [-]")
        ax.set_title(f"{name}: root strain, episode {index}")
        ax.grid(alpha=0.3)
        ax.legend(loc="best", fontsize=7)
        paths.append(save_figure(fig, out / f"strain_{name}.png"))
    return paths


def plot_tip_error(out: pathlib.Path, results: dict) -> pathlib.Path:
    """Tip error vs time of every evaluated set: mean over episodes, shaded 10-90 % band."""
    from flexjax.viz.plots import figure
    from flexjax._util.io import save_figure

    fig, axes = figure(1, 1, size=(7, 3.0))
    ax = axes[0, 0]
    labels = {"nominal": "policy, nominal arm", "held_out": "policy, held-out arms",
              "baseline": "servo baseline, nominal arm"}
    for name, tr in results["trajectories"].items():
        if tr is None:
            continue
        err = np.linalg.norm(tr["tip"] - tr["target"][:, None, :], axis=-1)
        t = results["dt"] * np.arange(1, err.shape[1] + 1)
        line, = ax.plot(t, np.nanmean(err, axis=0), label=labels.get(name, name),
                        ls="--" if name == "baseline" else "-")
        lo, hi = np.nanpercentile(err, [10, 90], axis=0)
        ax.fill_between(t, lo, hi, color=line.get_color(), alpha=0.15, lw=0)
    ax.set_xlabel("time [s]")
    ax.set_ylabel("tip error ‖e − g‖ [m]")
    ax.set_title("tip error: mean over episodes, 10-90 % band")
    ax.grid(alpha=0.3)
    ax.legend(loc="best", fontsize=7)
    return save_figure(fig, out / "tip_error.png")


# what write_report writes (flexjax eval refuses to replace them without --overwrite)
RESULTS = ("eval.json", "trajectories.npz", "tip_error.png")


def write_report(results: dict, out, meta: dict | None = None) -> list:
    """``eval.json``, ``trajectories.npz`` and the figures of :func:`plot_episode` into ``out``."""
    from flexjax._util import io

    out = pathlib.Path(out)
    files = []
    summary = {k: results.get(k) for k in ("nominal", "held_out", "baseline", "dt", "eps_st", "config")}
    if "held_out_arms" in results:
        summary["held_out_arms"] = results["held_out_arms"]
    summary["policy_meta"] = meta or {}
    files.append(io.write_json(out / "eval.json", summary))
    arrays = {f"{s}_{k}": v for s, tr in results["trajectories"].items() if tr is not None for k, v in tr.items()}
    files.append(io.write_npz(out / "trajectories.npz", **arrays))
    for name, tr in results["trajectories"].items():
        if tr is None:
            continue
        res = results[name]
        errs = np.nan_to_num(np.asarray(res["per_episode"]["final_tip_error"]), nan=np.inf)
        # nominal: the first episode; held-out: the worst arm, the case that matters for robustness
        index = 0 if name == "nominal" else int(np.argmax(errs))
        files.extend(plot_episode(out, name, tr, index, results["dt"], results["eps_st"]))
    files.append(plot_tip_error(out, results))
    return files


def format_summary(name: str, res: dict) -> str:
    line = (f"{name:9s} episodes {res['episodes']:3d} | final tip error {res['final_tip_error']:.4f} m "
            f"(median {res['final_tip_error_median']:.4f}, max {res['final_tip_error_max']:.4f}) | "
            f"success {100 * res['success_rate']:.0f}% | settled {100 * res['settled_rate']:.0f}%")
    if "strain_dev_rms" in res:
        line += (f" | post-settle strain - pose's static: rms {res['strain_dev_rms']:.3e} "
                 f"(median {res['strain_dev_rms_median']:.3e}), band {res['strain_dev_band']:.3e}")
    if "strain_rms" in res:
        line += f" | post-settle strain rms {res['strain_rms']:.3e} (vibration {res['strain_vib_rms']:.3e})"
    line += f" | episode mean: tip error {res['tip_error_episode_mean']:.4f} m"
    if "r_strain_episode_mean" in res:
        line += f", r_pos {res['r_pos_episode_mean']:.3f}, r_strain {res['r_strain_episode_mean']:.3f}"
    if res["diverged"]:
        line += f" | diverged {res['diverged']}"
    return line


__all__ = ["EvalConfig", "load_policy", "snapshot_from_checkpoint", "snapshot_from_npz", "make_eval_env",
           "servo_baseline_action", "has_servo_baseline", "rollout", "arm_mjcf", "summarize", "evaluate_policy", "plot_tip_error",
           "write_report", "format_summary"]
