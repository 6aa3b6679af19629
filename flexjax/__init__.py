"""flexjax: flexible-link robot arms in MuJoCo MJX, batched, differentiable, in JAX.

The public names below are imported on first use, so ``import flexjax`` is cheap and changes
nothing in the process (no XLA flags, no float64, no patches): :func:`set_cpu_xla_flags` and
:func:`flexjax.viz.configure_gl` are the explicit calls the ``flexjax`` command makes first.

Layers, each importing only those below it::

    _util -> model -> plants -> control -> viz -> fit | rl -> bench -> cli
"""

from flexjax._util.lazy import lazy_exports

__version__ = "0.2.0"

_EXPORTS = {
    # set-up
    "set_cpu_xla_flags": "flexjax._util.xla_flags:apply",
    # model: static structure and traced params
    "ArmSpec": "flexjax.model.spec",
    "ArmParams": "flexjax.model.params",
    "make_params": "flexjax.model.params",
    "preset": "flexjax.model.params",
    "sasaki_two_link": "flexjax.model.params",
    "abduljabbar_one_link": "flexjax.model.params",
    "composite_one_link": "flexjax.model.params",
    "build_model": "flexjax.model.mjcf",
    "build_xml": "flexjax.model.mjcf",
    "choose_timestep": "flexjax.model.timestep",
    "modal_frequencies": "flexjax.model.timestep",
    # plants: init / step / observe
    "ArmPlant": "flexjax.plants.mjx_arm",
    "ArmState": "flexjax.plants.mjx_arm",
    "ModalBeamPlant": "flexjax.plants.modal",
    "ModalBeamParams": "flexjax.plants.modal",
    "RayleighChordPlant": "flexjax.plants.rayleigh",
    "RayleighParams": "flexjax.plants.rayleigh",
    "FlexJointPlant": "flexjax.plants.flexjoint",
    "FlexJointParams": "flexjax.plants.flexjoint",
    "rollout": "flexjax.plants.rollout",
    "rollout_batch": "flexjax.plants.rollout",
    "stack_params": "flexjax.plants.rollout",
    "FullAdjoint": "flexjax.plants.adjoint",
    "CheckpointAdjoint": "flexjax.plants.adjoint",
    "TruncatedAdjoint": "flexjax.plants.adjoint",
    "ForwardAdjoint": "flexjax.plants.adjoint",
    # control: Controller(init, apply) pairs and design tools
    "Controller": "flexjax.control.base",
    "compose": "flexjax.control.base",
    "pid_servo": "flexjax.control.servo",
    "servo_params": "flexjax.control.servo",
    "dsfb": "flexjax.control.dsfb",
    "dsfb_params": "flexjax.control.dsfb",
    "lqr": "flexjax.control.lqr",
    "dlqr": "flexjax.control.lqr",
    "care": "flexjax.control.riccati",
    "dare": "flexjax.control.riccati",
    "lq_tracking": "flexjax.control.tracking",
    "place": "flexjax.control.place",
    "closed_loop": "flexjax.control.closed_loop",
    # fit: gradients, tuning, identification
    "value_and_grad": "flexjax.fit.autodiff",
    "tune": "flexjax.fit.optimize",
    "tune_dsfb": "flexjax.fit.dsfb",
    "tune_lqr": "flexjax.fit.lqr",
    "identify_timeseries": "flexjax.fit.identify",
    "calibrate_sasaki": "flexjax.fit.identify",
    # rl: env, trainers, evaluation, export
    "ReachEnv": "flexjax.rl.envs.reach",
    "ReachConfig": "flexjax.rl.envs.reach",
    "RewardConfig": "flexjax.rl.envs.rewards",
    "RandomizationConfig": "flexjax.rl.envs.randomize",
    "train_ppo": "flexjax.rl.agents.ppo",
    "train_trpo": "flexjax.rl.agents.trpo:train",
    "TrainJobConfig": "flexjax.rl.train",
    "run_training": "flexjax.rl.train",
    "evaluate_policy": "flexjax.rl.evaluate",
    "export_policy": "flexjax.rl.export",
    "NumpyPolicy": "flexjax.rl.export",
}

__all__ = ["__version__", *_EXPORTS]
__getattr__, __dir__ = lazy_exports(__name__, _EXPORTS)
