"""Reach-and-settle env on the MJX two-link flexible arm (docs/train.md).

Each episode the arm starts at rest in the vertical posture (or, with
``start_low`` / ``start_high``, at joint angles drawn from that box) and must bring its
tip e to a target g drawn in the reachable space, while keeping the root strain
near its steady value: by default the static strain of the episode's arm at rest
with its tip on the target, solved at reset (``pipeline_state.strain_target``,
:meth:`ReachEnv.strain_target`; rewards in :mod:`flexjax.rl.envs.rewards`). One env step is
one control period of the plant (0.002 s); an episode is ``episode_length``
steps (500 = 1 s, the paper's).

Interface (Brax): ``reset(rng) -> State``,
``step(state, action) -> State`` with ``brax.envs.base.State`` (fields
``pipeline_state, obs, reward, done, metrics, info``), ``observation_size``,
``action_size``, ``backend``, ``unwrapped``, ``sys``; so ``brax.envs.training.wrap``
/ brax's ``ppo.train`` and flexjax's TRPO accept it. All functions are pure and vmap-safe.
The same env in MuJoCo Playground's ``MjxEnv`` shape (``State.data``, ``mj_model``,
``render``, ...) is :class:`flexjax.rl.envs.playground.PlaygroundReachEnv`.

Targets. Joint angles are drawn uniformly in ``[target_low, target_high]``
(rad) and mapped through the rigid-arm forward kinematics
(:meth:`ReachEnv.forward_kinematics`), so every target is a tip position the
undeformed arm reaches with in-range joint angles.

Actions [nj] in [-1, 1] (clipped):
  * ``'target_increment'``: the servo target (motor-side angles) moves by
    ``max_increment * a`` rad per step, clipped to ``+-command_limit``; the
    plant's PI servo tracks it.
  * ``'target_position'``: the servo target is ``command_limit * a`` rad
    (absolute), held by the PI servo. An action's effect then lasts a few servo
    time constants instead of the rest of the episode (an increment's): each
    sample's credit is more local (PPO did a little better with it,
    docs/train.md; TRPO learned with either).
  * ``'torque'``: joint torques ``a * torque_limit`` of the *nominal* arm; the
    plant clips at the episode's (possibly randomised) limit, so a reduced
    actuator limit saturates instead of rescaling the policy.

Observation (float, [observation_size]), in order:
  q [nj] link-side joint angles (rad), qd [nj] x ``rate_scale``,
  root strain [nl, 2] flattened x ``strain_scale``, tip [3] (m), target [3] (m),
  target - tip [3] (m), and with ``include_command`` in the target modes
  the current servo target [nj] (rad) (it is part of the env state: without it
  the policy cannot know where the servo is pulling). Sensor noise (per-episode
  stds in ``info['noise']``: angle, rate, strain) is added to q, qd and strain.

Episode end (``episode_limit``). ``'env'``: ``done = 1`` after ``episode_length`` steps
with ``info['truncation'] = 1`` (a time limit, not a failure); flexjax's TRPO and
:meth:`ReachEnv.step` on its own read that. ``'wrapper'``: the env never ends an episode on
time and leaves the limit to brax's ``EpisodeWrapper``, which then flags ``truncation = 1``
at its ``episode_length`` (it writes ``truncation = 1 - done``, so an env that ends the
episode on the same step itself gets ``truncation = 0`` there, a termination to PPO).
``'auto'`` (default) is ``'wrapper'`` when a brax ``EpisodeWrapper`` drives the env (its
``info['steps']`` counter is in the state: ``brax.envs.training.wrap``, brax's ``ppo.train``,
Playground's ``wrap_for_brax_training``, flexjax's own wrap) and ``'env'`` otherwise.
Either way the episode also ends at once when the state or sensors are not finite: then
the reward, observation and metrics of that step are zeroed (termination,
``truncation = 0``) so no NaN reaches a learner.

Per-episode data in ``info``: ``params`` (the episode's ArmParams: randomised
by :func:`flexjax.rl.envs.randomize.randomize` around :attr:`ReachEnv.sys` when
``randomize`` is on, else :attr:`ReachEnv.sys` itself), ``noise`` [3], ``rng`` (advanced
every step, for the noise) and ``at_reset`` (1 in the state ``reset`` returns, 0 after a step).

Auto-resets. Brax's ``AutoResetWrapper`` (and Playground's ``BraxAutoResetWrapper``) restart a
finished env from the state of its *first* reset (``pipeline_state`` / ``data`` and ``obs``)
and keep ``info``. When the env finds such a replayed start (``t = 0`` with ``at_reset = 0``,
under a wrapper that stores a first state), it draws a new episode from ``info['rng']``
before stepping: a new target, start posture and strain target, and with ``randomize`` a new
arm and noise, as ``reset`` would. So every episode has its own target under brax's own
wrappers too. What differs from a real reset: the first observation of such an episode (the
one the auto-reset returns) is the stored first reset's, showing the first episode's target;
the observation after the first step shows the new one. Under vmap the draw is a select, so
each step also evaluates a reset (the static strain solve included); flexjax's
:class:`~flexjax.rl.agents.brax_wrappers.FreshAutoResetWrapper` resets only finished envs,
with a true first observation, and compiles no draw into the step.

Domain randomisation through brax: :attr:`ReachEnv.sys` is the arm (ArmParams), so brax's
``DomainRandomizationVmapWrapper`` (``ppo.train(randomization_fn=...)``) sets one arm per env;
:meth:`ReachEnv.randomization_fn` draws them from a
:class:`~flexjax.rl.envs.randomize.RandomizationConfig`. That arm is fixed per env for the
run (brax's model); ``randomize`` draws a new one every episode.
For evaluation on chosen arms (e.g. :func:`~flexjax.rl.envs.randomize.held_out_set`)
use :meth:`ReachEnv.reset_with_params`.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from flexjax._util import validate
from flexjax.rl.envs.randomize import RandomizationConfig, noise_std
from flexjax.rl.envs.randomize import randomize as randomize_params
from flexjax.rl.envs import rewards as rw
from flexjax._util.mjx_import import import_mjx
from flexjax.model.params import ArmParams
from flexjax.model.spec import ArmSpec
from flexjax.plants.arm_config import ArmConfig
from flexjax.plants.mjx_arm import ArmState
from flexjax.rl.options import ACTION_MODES

try:  # brax is the optional 'rl' extra; its State / Env are the interface we match
    import_mjx()  # before brax, which imports mjx and would print its Warp notice
    from brax.envs.base import Env as _EnvBase
    from brax.envs.base import State
except ImportError:  # pragma: no cover - exercised only without brax

    _EnvBase = object

    @struct.dataclass
    class State:  # same fields as brax.envs.base.State
        pipeline_state: Any
        obs: jax.Array
        reward: jax.Array
        done: jax.Array
        metrics: dict = struct.field(default_factory=dict)
        info: dict = struct.field(default_factory=dict)


METRICS = ("tip_error", "strain_abs", "strain_dev", "r_pos", "r_strain")
EPISODE_LIMITS = ("auto", "env", "wrapper")
# info keys by which the auto-reset wrappers that replay a stored first state are known: brax's
# AutoResetWrapper and Playground's BraxAutoResetWrapper (module docstring, "Auto-resets")
_REPLAY_KEYS = ("first_pipeline_state", "AutoResetWrapper_first_data")
# The static solve behind each reset's strain target (and rest_state): steps on the spring
# stiffness alone (static.rest_qpos, hessian="springs"), no Hessian and no autodiff; the step count
# that brings the strain target to within 1e-6 of the converged one (tests/test_static_strain.py;
# docs/design.md, "The static solve at reset")
STATIC_ITERATIONS = 8
STATIC_HESSIAN = "springs"


@struct.dataclass
class ReachPipelineState:
    """Physical state of one episode.

    Attributes:
      arm: the plant state (:class:`~flexjax.plants.mjx_arm.ArmState`).
      target: [3] m, tip target g (world).
      target_angles: [nj] rad, the joint angles g was drawn from.
      command: [nj] rad, current servo target (target modes; zeros in torque mode).
      t: [] int32, control steps taken this episode.
      strain_target: [] the strain r_strain is centred on this episode
        (:meth:`ReachEnv.strain_target`; ``reward.eps_st`` with ``strain_target='constant'``).
    """

    arm: ArmState
    target: jax.Array
    target_angles: jax.Array
    command: jax.Array
    t: jax.Array
    strain_target: jax.Array

    # MuJoCo's data fields a renderer reads (Playground's ``render_array`` reads ``state.data.qpos``, ...)
    @property
    def qpos(self) -> jax.Array:
        return self.arm.data.qpos

    @property
    def qvel(self) -> jax.Array:
        return self.arm.data.qvel

    @property
    def mocap_pos(self) -> jax.Array:
        return self.arm.data.mocap_pos

    @property
    def mocap_quat(self) -> jax.Array:
        return self.arm.data.mocap_quat

    @property
    def xfrc_applied(self) -> jax.Array:
        return self.arm.data.xfrc_applied


@dataclasses.dataclass(frozen=True)
class ReachConfig:
    """Reach-and-settle task.

    Attributes:
      arm: the arm and how it is stepped (:class:`~flexjax.plants.arm_config.ArmConfig`: segments,
        spring layout, joint type, calibrated drives, dynamics, physics-step margin).
      episode_length: control steps per episode (500 x 2 ms, the paper's).
      action_mode: ``'target_increment'``, ``'target_position'`` or ``'torque'``.
      max_increment: rad per step at |a| = 1 (target-increment mode).
      command_limit: rad, bound on the servo target of every joint (the
        target at |a| = 1 in target-position mode).
      reward: :class:`~flexjax.rl.envs.rewards.RewardConfig` (kind, beta, strain channel and
        the strain target: by default each episode's static strain at rest on its target).
      target_low, target_high: [nj] rad, joint-angle box the targets are drawn
        from (default yaw +-60 deg, shoulder pitch +-45 deg, elbow pitch +-60 deg).
      rate_scale: observation scale of joint rates (s/rad).
      strain_scale: observation scale of strains (1e5: 1e-5 strain -> 1).
      include_command: append the servo target to the observation (target modes only; in
        target-position mode it is the last action scaled, still the servo's set point).
      start_low, start_high: [nj] rad, joint-angle box the episode's start posture is drawn
        from (motor angles and servo target; links straight, at rest, so gravity sags them
        at first); None (default): upright, all zero, the paper's start. Away from upright
        the yaw joint moves the tip from the first step, which upright it does not.
      randomize: draw a new arm (and apply sensor noise) each reset.
      randomization: ranges and noise (:class:`~flexjax.rl.envs.randomize.RandomizationConfig`).
      episode_limit: who ends an episode after ``episode_length`` steps: ``'env'``, ``'wrapper'``
        (brax's ``EpisodeWrapper``, which then flags the truncation) or ``'auto'`` (default:
        ``'wrapper'`` when an ``EpisodeWrapper`` drives the env, else ``'env'``); module docstring.
    """

    arm: ArmConfig = dataclasses.field(default_factory=ArmConfig)
    episode_length: int = 500
    action_mode: str = "target_increment"
    max_increment: float = 0.005
    command_limit: float = math.pi / 2
    reward: rw.RewardConfig = dataclasses.field(default_factory=rw.RewardConfig)
    target_low: tuple[float, ...] = (math.radians(-60), math.radians(-45), math.radians(-60))
    target_high: tuple[float, ...] = (math.radians(60), math.radians(45), math.radians(60))
    rate_scale: float = 0.1
    strain_scale: float = 1e5
    include_command: bool = True
    start_low: tuple[float, ...] | None = None
    start_high: tuple[float, ...] | None = None
    randomize: bool = False
    randomization: RandomizationConfig = dataclasses.field(default_factory=RandomizationConfig)
    episode_limit: str = "auto"

    def __post_init__(self):
        if not isinstance(self.arm, ArmConfig):
            raise ValueError(f"arm: expected an ArmConfig, got {self.arm!r}")
        validate.integer("episode_length", self.episode_length, 1)
        validate.choice("action_mode", self.action_mode, ACTION_MODES)
        validate.choice("episode_limit", self.episode_limit, EPISODE_LIMITS)
        validate.in_range("max_increment", self.max_increment, 0.0, 0.5, lo_open=True)
        validate.in_range("command_limit", self.command_limit, 0.0, math.pi, lo_open=True)
        if not isinstance(self.reward, rw.RewardConfig):
            raise ValueError(f"reward: expected a RewardConfig, got {self.reward!r}")
        if not isinstance(self.randomization, RandomizationConfig):
            raise ValueError(f"randomization: expected a RandomizationConfig, got {self.randomization!r}")
        if len(self.target_low) != len(self.target_high):
            raise ValueError(
                f"target_low / target_high: need equal lengths, got {len(self.target_low)} and {len(self.target_high)}"
            )
        validate.in_range("target_low", self.target_low, -math.pi, math.pi)
        validate.in_range("target_high", self.target_high, -math.pi, math.pi)
        _check_ordered("target", self.target_low, self.target_high)
        if self.action_mode != "torque":
            validate.in_range("target_low", self.target_low, -self.command_limit, self.command_limit)
            validate.in_range("target_high", self.target_high, -self.command_limit, self.command_limit)
        if (self.start_low is None) != (self.start_high is None):
            raise ValueError("start_low / start_high: give both or neither, got "
                             f"{self.start_low!r} and {self.start_high!r}")
        if self.start_low is not None:
            if len(self.start_low) != len(self.start_high) or len(self.start_low) != len(self.target_low):
                raise ValueError(f"start_low / start_high: need one angle per joint like target_low "
                                 f"({len(self.target_low)}), got {len(self.start_low)} and {len(self.start_high)}")
            validate.in_range("start_low", self.start_low, -self.command_limit, self.command_limit)
            validate.in_range("start_high", self.start_high, -self.command_limit, self.command_limit)
            _check_ordered("start", self.start_low, self.start_high)
        validate.positive("rate_scale", self.rate_scale)
        validate.positive("strain_scale", self.strain_scale)


def _check_ordered(box: str, low, high) -> None:
    """``{box}_low[i] <= {box}_high[i]`` for every joint, else a ValueError naming the entry."""
    for i, (lo, hi) in enumerate(zip(low, high)):
        if lo > hi:
            raise ValueError(f"{box}_low[{i}]: must be <= {box}_high[{i}] = {hi}, got {lo}")


def _draw_angles(key: jax.Array, low, high) -> jax.Array:
    """Joint angles [nj] drawn uniformly in the box [low, high] (rad)."""
    dtype = jnp.result_type(float)
    lo, hi = jnp.asarray(low, dtype), jnp.asarray(high, dtype)
    return jax.random.uniform(key, lo.shape, dtype, lo, hi)


def default_config() -> ReachConfig:
    return ReachConfig()


def _rot(axis: str, angle: jax.Array) -> jax.Array:
    c, s = jnp.cos(angle), jnp.sin(angle)
    o, z = jnp.ones_like(c), jnp.zeros_like(c)
    rows = {
        "x": [[o, z, z], [z, c, -s], [z, s, c]],
        "y": [[c, z, s], [z, o, z], [-s, z, c]],
        "z": [[c, -s, z], [s, c, z], [z, z, o]],
    }[axis]
    return jnp.stack([jnp.stack(r) for r in rows])


def rigid_forward_kinematics(spec: ArmSpec, link_length: jax.Array, q: jax.Array) -> jax.Array:
    """Tip position [3] (m, world) of the undeformed arm at joint angles q [nj] (rad).

    Links are built along +z from the origin; the joints at each link root
    rotate about their axes (in order) in the frame of the link below.
    """
    rot = jnp.eye(3, dtype=q.dtype)
    tip = jnp.zeros(3, q.dtype)
    j = 0
    for i, axes in enumerate(spec.joint_axes):
        for axis in axes:
            rot = rot @ _rot(axis, q[j])
            j += 1
        tip = tip + rot[:, 2] * link_length[i]
    return tip


class ReachEnv(_EnvBase):
    """Reach-and-settle env (see module docstring).

    Args:
      config: :class:`ReachConfig` (default :func:`default_config`).
      spec, params: the arm; default ``config.arm.spec_params()`` (``sasaki_two_link`` with the
        config's segments, spring layout, joint type and drives).
        ``params`` is the nominal arm (randomisation perturbs it); it is also :attr:`sys`.
    """

    def __init__(self, config: ReachConfig | None = None, spec: ArmSpec | None = None,
                 params: ArmParams | None = None):
        self.config = config or default_config()
        c = self.config
        if spec is None or params is None:
            d_spec, d_params = c.arm.spec_params()
            spec = spec or d_spec
            params = params if params is not None else d_params
        nj = spec.n_joints
        if len(c.target_low) != nj:
            raise ValueError(f"target_low: need one angle per joint ({nj}), got {len(c.target_low)}")
        if c.reward.strain_link >= spec.n_links:
            raise ValueError(f"reward.strain_link: must be < n_links = {spec.n_links}, got {c.reward.strain_link}")
        self.spec = spec
        self.params = params
        # torque mode scales actions by the nominal arm's limits, also when sys is set to another arm
        self._torque_scale = np.asarray(params.torque_limit, float)
        self.plant = c.arm.plant("torque" if c.action_mode == "torque" else "target", (spec, params))
        if c.randomize:  # the physics step must hold for every arm the ranges draw, not only the nominal one
            from flexjax.rl.envs.randomize import stiffest_params

            self.plant.check_params(stiffest_params(params, c.randomization),
                                    what="randomization: the stiffest arm of its ranges (lightest tip_mass, "
                                         "highest drive_stiffness_scale)")
        self._use_command = c.include_command and c.action_mode != "torque"

    # --- Brax Env interface -----------------------------------------------------
    @property
    def observation_size(self) -> int:
        nj, nl = self.spec.n_joints, self.spec.n_links
        return 2 * nj + 2 * nl + 9 + (nj if self._use_command else 0)

    @property
    def action_size(self) -> int:
        return self.spec.n_joints

    @property
    def backend(self) -> str:
        return "mjx"

    @property
    def unwrapped(self) -> "ReachEnv":
        return self

    @property
    def dt(self) -> float:
        """Control period, s."""
        return self.plant.control_dt

    @property
    def sys(self) -> ArmParams:
        """The arm episodes start from (brax's ``env.sys``): ``params``, which ``reset`` randomises
        with ``randomize`` on. brax's ``DomainRandomizationVmapWrapper`` sets it per env."""
        return self.params

    @sys.setter
    def sys(self, value: ArmParams) -> None:
        self.params = value

    def randomization_fn(self, config: RandomizationConfig | None = None):
        """brax's ``randomization_fn(sys, rng) -> (sys_batched, in_axes)``: one arm per key of ``rng``
        [B, 2] drawn from ``config``'s ranges (default ``config.randomization``), for
        ``ppo.train(randomization_fn=...)`` or ``brax.envs.training.wrap``
        (:func:`flexjax.rl.envs.randomize.randomization_fn`). Refused when the stiffest arm of the ranges
        needs more physics substeps than this env's plant takes. Sensor noise is not an arm
        parameter: it comes with ``randomize`` only."""
        from flexjax.rl.envs.randomize import randomization_fn, stiffest_params

        config = self.config.randomization if config is None else config
        if not isinstance(config, RandomizationConfig):
            raise ValueError(f"config: expected a RandomizationConfig, got {config!r}")
        self.plant.check_params(stiffest_params(self.params, config),
                                what="randomization_fn: the stiffest arm of its ranges (lightest tip_mass, "
                                     "highest drive_stiffness_scale)")
        return randomization_fn(config)

    # --- pieces -----------------------------------------------------------------
    def forward_kinematics(self, params: ArmParams, q: jax.Array) -> jax.Array:
        """Rigid tip position [3] m at joint angles q [nj] rad (see :func:`rigid_forward_kinematics`)."""
        return rigid_forward_kinematics(self.spec, jnp.asarray(params.link_length, q.dtype), q)

    def sample_target(self, key: jax.Array, params: ArmParams | None = None):
        """Draw joint angles [nj] (rad) in the target box and their rigid tip position [3] (m)."""
        params = self.params if params is None else params
        angles = _draw_angles(key, self.config.target_low, self.config.target_high)
        return angles, self.forward_kinematics(params, angles)

    def _observation(self, y: dict, ps: ReachPipelineState, noise: jax.Array, key: jax.Array) -> jax.Array:
        c = self.config
        k_q, k_qd, k_eps = jax.random.split(key, 3)
        q = y["q"] + noise[0] * jax.random.normal(k_q, y["q"].shape, y["q"].dtype)
        qd = y["qd"] + noise[1] * jax.random.normal(k_qd, y["qd"].shape, y["qd"].dtype)
        strain = y["strain"].reshape(-1)
        strain = strain + noise[2] * jax.random.normal(k_eps, strain.shape, strain.dtype)
        parts = [q, c.rate_scale * qd, c.strain_scale * strain, y["tip"], ps.target, ps.target - y["tip"]]
        if self._use_command:
            parts.append(ps.command)
        return jnp.concatenate([jnp.asarray(p, q.dtype) for p in parts])

    def rest_state(self, params: ArmParams, target_angles: jax.Array, target: jax.Array | None = None) -> ArmState:
        """The arm ``params`` at rest (:func:`flexjax.plants.static.rest_state`): with its tip on
        ``target`` [3] m (motor angles solved, ``target_angles`` [nj] the first guess), or with the
        motors at ``target_angles`` when ``target`` is None."""
        from flexjax.plants import static

        return static.rest_state(self.plant, params, target_angles, target, iterations=STATIC_ITERATIONS,
                                 hessian=STATIC_HESSIAN)

    def static_strain(self, params: ArmParams, target_angles: jax.Array, target: jax.Array,
                      at: str = "pose") -> jax.Array:
        """The reward channel's static strain [] of the arm ``params`` at rest with its tip on
        ``target`` (``at='pose'``) or with its motors at ``target_angles`` (``at='joints'``)."""
        validate.choice("at", at, ("pose", "joints"))
        arm = self.rest_state(params, target_angles, target if at == "pose" else None)
        eps = rw.strain_channel(self.config.reward, self.plant.observe(params, arm))
        return jnp.asarray(eps, jnp.asarray(target).dtype)

    def strain_target(self, params: ArmParams, target_angles: jax.Array, target: jax.Array) -> jax.Array:
        """The strain [] r_strain is centred on for a target (``reward.strain_target``): the
        :meth:`static_strain` at the pose (``'pose'``) or at the joints (``'joints'``) of the arm
        ``params``, or ``reward.eps_st`` (``'constant'``)."""
        rc = self.config.reward
        if rc.strain_target == "constant":
            return jnp.asarray(rc.eps_st, jnp.asarray(target).dtype)
        return self.static_strain(params, target_angles, target, rc.strain_target)

    def _metrics(self, y: dict, ps: ReachPipelineState) -> tuple[jax.Array, dict]:
        eps = rw.strain_channel(self.config.reward, y)
        r, terms = rw.reward(self.config.reward, y["tip"], ps.target, eps, ps.strain_target)
        metrics = dict(tip_error=jnp.linalg.norm(y["tip"] - ps.target), strain_abs=jnp.abs(eps),
                       strain_dev=jnp.abs(eps - ps.strain_target), **terms)
        return r, metrics

    # --- reset / step -----------------------------------------------------------
    def reset(self, rng: jax.Array) -> State:
        """New episode: arm at rest, vertical; random target (and arm, noise if ``randomize``)."""
        k_params, k_rest = jax.random.split(rng)
        if self.config.randomize:
            params = randomize_params(self.params, k_params, self.config.randomization)
            noise = noise_std(self.config.randomization)
        else:
            params = self.params
            noise = jnp.zeros(3, jnp.result_type(float))
        return self.reset_with_params(k_rest, params, noise)

    def reset_with_params(self, rng: jax.Array, params: ArmParams, noise: jax.Array | None = None) -> State:
        """New episode on a given arm ``params`` with sensor-noise stds ``noise`` [3] (default none).

        vmap over ``(rng, params)`` to evaluate on a batch of arms, e.g. a held-out set.
        """
        params = jax.tree_util.tree_map(lambda x: jnp.asarray(x, jnp.result_type(float)), params)
        dtype = jnp.result_type(float)
        noise = jnp.zeros(3, dtype) if noise is None else jnp.asarray(noise, dtype)
        k_target, k_obs, k_next = jax.random.split(rng, 3)
        angles, target = self.sample_target(k_target, params)
        arm, start = self._start(params, rng, dtype)
        command = start if self.config.action_mode != "torque" else jnp.zeros_like(start)
        ps = ReachPipelineState(arm=arm, target=target, target_angles=angles, command=command,
                                t=jnp.zeros((), jnp.int32), strain_target=self.strain_target(params, angles, target))
        y = self.plant.observe(params, arm)
        _, metrics = self._metrics(y, ps)
        zero = jnp.zeros((), dtype)
        return State(
            pipeline_state=ps,
            obs=self._observation(y, ps, noise, k_obs),
            # the start is not a transition: no reward for it
            reward=zero,
            done=zero,
            metrics=metrics,
            info={"params": params, "noise": noise, "rng": k_next, "truncation": zero,
                  "at_reset": jnp.ones((), dtype)},
        )

    def _start(self, params: ArmParams, rng: jax.Array, dtype):
        """Plant state and joint angles [nj] of the start posture (upright, or drawn from the start box)."""
        c = self.config
        arm = self.plant.init(params)
        if c.start_low is None:
            return arm, jnp.zeros(self.spec.n_joints, dtype)
        # a key of its own (not one more split of rng) keeps the upright default's targets as they were
        start = _draw_angles(jax.random.fold_in(rng, 1), c.start_low, c.start_high)
        qpos = arm.data.qpos.at[jnp.array(self.plant.layout.motor_qpos())].set(start)
        return arm.replace(data=arm.data.replace(qpos=qpos)), start

    def _ends_episodes(self, info: dict) -> bool:
        """Whether the env ends an episode after ``episode_length`` steps itself (``episode_limit``)."""
        if self.config.episode_limit == "auto":
            return "steps" not in info  # brax's EpisodeWrapper keeps its step counter there
        return self.config.episode_limit == "env"

    def _redraw_replayed_start(self, state: State) -> State:
        """A replayed first state (``t = 0``, ``at_reset = 0``) becomes a new episode drawn from
        ``info['rng']``; any other state is returned unchanged (module docstring, "Auto-resets")."""
        ps: ReachPipelineState = state.pipeline_state
        replay = (ps.t == 0) & (state.info["at_reset"] == 0)

        def redraw(s):
            k_draw, k_next = jax.random.split(s.info["rng"])
            fresh = self.reset(k_draw)
            info = dict(s.info)
            info.update(params=fresh.info["params"], noise=fresh.info["noise"], rng=k_next)
            return s.replace(pipeline_state=fresh.pipeline_state, info=info)

        return jax.lax.cond(replay, redraw, lambda s: s, state)

    def step(self, state: State, action: jax.Array) -> State:
        """One control period (2 ms) under ``action`` [nj] in [-1, 1]."""
        c = self.config
        if any(k in state.info for k in _REPLAY_KEYS):
            state = self._redraw_replayed_start(state)
        ps: ReachPipelineState = state.pipeline_state
        params = state.info["params"]
        dtype = ps.target.dtype
        a = jnp.clip(jnp.asarray(action, dtype), -1.0, 1.0)
        if c.action_mode == "target_increment":
            command = jnp.clip(ps.command + c.max_increment * a, -c.command_limit, c.command_limit)
            plant_action = command
        elif c.action_mode == "target_position":
            command = c.command_limit * a
            plant_action = command
        else:
            command = ps.command
            plant_action = a * jnp.asarray(self._torque_scale, dtype)
        arm = self.plant.step(params, ps.arm, plant_action)
        ps = ps.replace(arm=arm, command=command, t=ps.t + 1)
        y = self.plant.observe(params, arm)
        r, metrics = self._metrics(y, ps)
        k_obs, k_next = jax.random.split(state.info["rng"])
        obs = self._observation(y, ps, state.info["noise"], k_obs)

        finite = (jnp.all(jnp.isfinite(arm.data.qpos)) & jnp.all(jnp.isfinite(arm.data.qvel))
                  & jnp.all(jnp.isfinite(obs)) & jnp.isfinite(r))
        for v in metrics.values():
            finite = finite & jnp.isfinite(v)
        time_up = (ps.t >= c.episode_length) & self._ends_episodes(state.info)
        done = (time_up | ~finite).astype(dtype)
        zero = jnp.zeros((), dtype)
        # update (not replace) metrics / info: wrappers keep their own entries there
        new_metrics = dict(state.metrics)
        new_metrics.update({k: jnp.where(finite, v, zero) for k, v in metrics.items()})
        info = dict(state.info)
        info.update(rng=k_next, truncation=(time_up & finite).astype(dtype), at_reset=zero)
        return state.replace(
            pipeline_state=ps,
            obs=jnp.where(finite, obs, zero),
            reward=jnp.where(finite, r, zero),
            done=done,
            metrics=new_metrics,
            info=info,
        )


__all__ = ["ReachEnv", "ReachConfig", "ReachPipelineState", "State", "default_config",
           "rigid_forward_kinematics", "ACTION_MODES", "METRICS", "EPISODE_LIMITS"]
