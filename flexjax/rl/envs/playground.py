"""The reach env in MuJoCo Playground's ``MjxEnv`` shape.

:class:`PlaygroundReachEnv` is :class:`~flexjax.rl.envs.reach.ReachEnv` with Playground's
interface, so that Playground's ``wrapper.wrap_for_brax_training``, its ``render_array`` and
training scripts that take an ``MjxEnv`` run on the flexible arm:

* ``reset(rng) -> State`` and ``step(state, action) -> State`` with Playground's ``State`` fields
  ``data, obs, reward, done, metrics, info``. ``data`` is the env's whole episode state
  (:class:`~flexjax.rl.envs.reach.ReachPipelineState`: the arm's MuJoCo data, target, servo
  target, step counter), so Playground's auto-reset, which swaps ``data`` back to the first
  reset's, restarts all of it; it exposes ``qpos``, ``qvel``, ``mocap_pos``, ``mocap_quat`` and
  ``xfrc_applied`` of the arm's MuJoCo data, what a renderer reads. A replayed start draws a new
  target (and arm, with ``randomize``) at its first step, as under brax's auto-reset (module
  docstring of :mod:`flexjax.rl.envs.reach`, "Auto-resets").
* ``mj_model`` (the arm's ``mujoco.MjModel``), ``mjx_model`` (its ``mjx.Model`` at the nominal
  params), ``xml_path`` (its MJCF, written to a temporary file on first use), ``dt`` (control
  period), ``sim_dt`` / ``n_substeps`` (the physics step the arm's modes need),
  ``observation_size``, ``action_size``, ``render(trajectory, height, width, camera, ...)``.
* ``default_config()``: an ``ml_collections.ConfigDict`` of the :class:`ReachConfig` fields
  (nested ``arm``, ``reward``, ``randomization``) plus Playground's ``ctrl_dt``, ``sim_dt`` and
  ``action_repeat``; ``PlaygroundReachEnv(config_overrides={"arm.segments": 1, ...})`` overrides
  any of them by its dotted name.

Domain randomisation goes through the arm's parameters (``randomize=True``: a new arm every
episode; :meth:`~flexjax.rl.envs.reach.ReachEnv.randomization_fn` with brax's own wrap): the
plant builds its MuJoCo model from ArmParams at every step, so a Playground
``randomization_fn`` that edits an ``mjx.Model`` has nothing to act on and is refused.

Needs ``ml_collections`` (the ``playground`` extra) for the config; ``mujoco_playground``
itself is not imported.
"""

from __future__ import annotations

import copy
import dataclasses
import hashlib
import pathlib
import tempfile
from typing import Any, Callable, Mapping, Sequence

import jax
import numpy as np
from flax import struct

from flexjax.plants.arm_config import ArmConfig
from flexjax.rl.envs import reach as reach_mod
from flexjax.rl.envs.randomize import RandomizationConfig
from flexjax.rl.envs.rewards import RewardConfig

_NESTED = {"arm": ArmConfig, "reward": RewardConfig, "randomization": RandomizationConfig}
# Playground's own config keys; the arm fixes the first two (its drives' period, its modes' step)
_PLAYGROUND_KEYS = ("ctrl_dt", "sim_dt", "action_repeat")


@struct.dataclass
class State:
    """Playground's ``mjx_env.State`` fields: ``data`` is a :class:`~flexjax.rl.envs.reach.ReachPipelineState`."""

    data: Any
    obs: jax.Array
    reward: jax.Array
    done: jax.Array
    metrics: dict = struct.field(default_factory=dict)
    info: dict = struct.field(default_factory=dict)

    def tree_replace(self, params: Mapping[str, Any]) -> "State":
        """Playground's ``State.tree_replace``: set nested fields by dotted name (``{"data.t": t}``)."""
        new = self
        for key, value in params.items():
            new = _tree_replace(new, key.split("."), value)
        return new


def _tree_replace(base, attr: Sequence[str], value):
    if len(attr) == 1:
        return base.replace(**{attr[0]: value})
    return base.replace(**{attr[0]: _tree_replace(getattr(base, attr[0]), attr[1:], value)})


def _plain(v):
    """Tuples stay tuples (ConfigDict keeps them); nested dataclasses become dicts."""
    return v.to_dict() if hasattr(v, "to_dict") else (dataclasses.asdict(v) if dataclasses.is_dataclass(v) else v)


def default_config(reach_config: reach_mod.ReachConfig | None = None):
    """The env's ``ml_collections.ConfigDict``: every :class:`ReachConfig` field (``arm``, ``reward``,
    ``randomization`` nested) and Playground's ``ctrl_dt`` (0.002 s, the arm's control period),
    ``sim_dt`` (None: the physics step the arm's modes need) and ``action_repeat`` (1)."""
    from ml_collections import config_dict

    rc = reach_mod.ReachConfig() if reach_config is None else reach_config
    d = {f.name: _plain(getattr(rc, f.name)) for f in dataclasses.fields(rc)}
    d.update(ctrl_dt=rc.arm.spec_params()[0].control_dt, sim_dt=None, action_repeat=1)
    return config_dict.ConfigDict(d)


def _tuples(v):
    return tuple(_tuples(x) for x in v) if isinstance(v, (list, tuple)) else v


def reach_config(config) -> reach_mod.ReachConfig:
    """The :class:`ReachConfig` of a :func:`default_config`-shaped ConfigDict (or dict); an unknown key
    is an error naming it."""
    d = config.to_dict() if hasattr(config, "to_dict") else dict(config)
    known = {f.name for f in dataclasses.fields(reach_mod.ReachConfig)}
    kw = {}
    for k, v in d.items():
        if k in _PLAYGROUND_KEYS:
            continue
        if k not in known:
            raise ValueError(f"{k}: unknown setting (known: {', '.join(sorted(known | set(_PLAYGROUND_KEYS)))})")
        if k == "arm":
            kw[k] = ArmConfig.from_dict(dict(v))
        elif k in _NESTED:
            fields = {f.name for f in dataclasses.fields(_NESTED[k])}
            bad = sorted(set(v) - fields)
            if bad:
                raise ValueError(f"{k}.{bad[0]}: unknown setting (known: {', '.join(sorted(fields))})")
            kw[k] = _NESTED[k](**{n: _tuples(x) for n, x in v.items()})
        else:
            kw[k] = _tuples(v)
    return reach_mod.ReachConfig(**kw)


class PlaygroundReachEnv:
    """The reach env as a Playground ``MjxEnv`` (module docstring).

    Args:
      config: a :func:`default_config` ConfigDict (default that), or a :class:`ReachConfig`.
      config_overrides: ``{"dotted.name": value}`` applied to ``config`` (Playground's convention).
      spec, params: the arm, as for :class:`~flexjax.rl.envs.reach.ReachEnv`.
    """

    def __init__(self, config=None, config_overrides: Mapping[str, Any] | None = None, spec=None, params=None):
        if isinstance(config, reach_mod.ReachConfig):
            config = default_config(config)
        config = default_config() if config is None else copy.deepcopy(config)
        if hasattr(config, "lock"):
            config.lock()  # an override names an existing setting, as Playground's envs have it
        if config_overrides:
            try:
                config.update_from_flattened_dict(dict(config_overrides))
            except (KeyError, AttributeError, TypeError) as exc:
                raise ValueError(f"config_overrides: {exc}") from exc
        self._config = config
        self.reach = reach_mod.ReachEnv(reach_config(config), spec, params)
        plant = self.reach.plant
        if abs(float(config["ctrl_dt"]) - plant.control_dt) > 1e-12:
            raise ValueError(f"ctrl_dt: the arm's control period is {plant.control_dt} s (its servo drives), "
                             f"got {config['ctrl_dt']}")
        if config["sim_dt"] is not None and abs(float(config["sim_dt"]) - plant.physics_dt) > 1e-12:
            raise ValueError(f"sim_dt: the arm's modes fix its physics step at {plant.physics_dt:.6g} s "
                             f"({plant.substeps} substeps; set arm.margin to change it), got {config['sim_dt']}")
        if int(config["action_repeat"]) != 1:
            raise ValueError("action_repeat: the env takes one control step per step; repeat actions with "
                             f"wrap_for_brax_training(action_repeat=...), got {config['action_repeat']}")
        self._xml_path: str | None = None

    # --- Playground MjxEnv interface ---------------------------------------------------
    @property
    def config(self):
        """The locked ConfigDict the env was built from."""
        return self._config

    def reset(self, rng: jax.Array) -> State:
        return _to_playground(self.reach.reset(rng))

    def step(self, state: State, action: jax.Array) -> State:
        return _to_playground(self.reach.step(_to_brax(state), action))

    @property
    def observation_size(self) -> int:
        return self.reach.observation_size

    @property
    def action_size(self) -> int:
        return self.reach.action_size

    @property
    def dt(self) -> float:
        """Control period, s."""
        return self.reach.dt

    @property
    def sim_dt(self) -> float:
        """Physics step, s."""
        return self.reach.plant.physics_dt

    @property
    def n_substeps(self) -> int:
        return self.reach.plant.substeps

    @property
    def mj_model(self):
        """The arm's ``mujoco.MjModel`` (nominal params)."""
        return self.reach.plant.mj_model

    @property
    def mjx_model(self):
        """The arm's ``mjx.Model`` at the nominal params (the plant rebuilds it from each episode's
        ArmParams at every step)."""
        return self.reach.plant.model(self.reach.params)

    @property
    def _mjx_model(self):
        return self.mjx_model

    @_mjx_model.setter
    def _mjx_model(self, value) -> None:  # what Playground's BraxDomainRandomizationVmapWrapper sets
        raise ValueError("randomization_fn: this env randomises its arm through ArmParams, not an mjx.Model "
                         "(the plant builds its model from them every step); set randomize=True in the config, or "
                         "use brax's wrap on ReachEnv with ReachEnv.randomization_fn()")

    @property
    def xml_path(self) -> str:
        """The arm's MJCF (what ``mj_model`` was built from), written to a temporary file on first use."""
        if self._xml_path is None:
            from flexjax._util import io
            from flexjax.model.mjcf import build_xml

            spec, params = self.reach.spec, self.reach.params
            xml = build_xml(spec, jax.tree_util.tree_map(np.asarray, params), timestep=spec.control_dt)
            folder = pathlib.Path(tempfile.gettempdir()) / "flexjax-playground"
            folder.mkdir(parents=True, exist_ok=True)
            path = folder / f"arm-{hashlib.sha1(xml.encode()).hexdigest()[:12]}.xml"
            if not path.exists():
                io.write_text(path, xml)
            self._xml_path = str(path)
        return self._xml_path

    @property
    def unwrapped(self) -> "PlaygroundReachEnv":
        return self

    def render(self, trajectory, height: int = 240, width: int = 320, camera: str | None = None,
               scene_option=None, modify_scene_fns: Sequence[Callable] | None = None):
        """Frames [H, W, 3] uint8, one per state of ``trajectory`` (a list of unbatched states, or
        one state: one frame), as Playground's ``render_array``; the GL backend as
        :func:`flexjax.viz.render.make_renderer` picks it (RenderBackendError when none works)."""
        from flexjax.viz import render as viz

        import mujoco

        model = self.mj_model
        renderer = viz.make_renderer(model, height, width)
        data = mujoco.MjData(model)
        single = not isinstance(trajectory, (list, tuple))
        states = [trajectory] if single else list(trajectory)
        frames = []
        try:
            for i, state in enumerate(states):
                data.qpos[:] = np.asarray(state.data.qpos)
                data.qvel[:] = np.asarray(state.data.qvel)
                mujoco.mj_forward(model, data)
                renderer.update_scene(data, camera=-1 if camera is None else camera, scene_option=scene_option)
                if modify_scene_fns is not None:
                    modify_scene_fns[i](renderer.scene)
                frames.append(renderer.render().copy())
        finally:
            renderer.close()
        return frames[0] if single else frames


def _to_playground(s) -> State:
    return State(data=s.pipeline_state, obs=s.obs, reward=s.reward, done=s.done, metrics=s.metrics, info=s.info)


def _to_brax(s: State):
    return reach_mod.State(pipeline_state=s.data, obs=s.obs, reward=s.reward, done=s.done, metrics=s.metrics,
                           info=s.info)


__all__ = ["PlaygroundReachEnv", "State", "default_config", "reach_config"]
