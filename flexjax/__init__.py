"""flexjax: flexible-link robot arms in MuJoCo MJX, batched, differentiable, in JAX.

The public names below are imported on first use, so ``import flexjax`` is cheap and changes
nothing in the process (no XLA flags, no float64, no patches): :func:`set_cpu_xla_flags` and
:func:`flexjax.viz.configure_gl` are the explicit calls the ``flexjax`` command makes first.

Layers, each importing only those below it::

    _util -> model -> plants -> control -> viz -> fit | rl -> bench -> cli
"""

from flexjax._util.lazy import lazy_exports

__version__ = "0.2.0"

_MODULES = """
flexjax._util.xla_flags: set_cpu_xla_flags=apply
flexjax.model.spec: ArmSpec
flexjax.model.params: ArmParams make_params preset sasaki_two_link abduljabbar_one_link composite_one_link
flexjax.model.mjcf: build_model build_xml
flexjax.model.timestep: choose_timestep
flexjax.model.modes: modal_frequencies
flexjax.plants.mjx_arm: ArmPlant ArmState
flexjax.plants.modal: ModalBeamPlant ModalBeamParams
flexjax.plants.rayleigh: RayleighChordPlant RayleighParams
flexjax.plants.flexjoint: FlexJointPlant FlexJointParams
flexjax.plants.rollout: rollout rollout_batch stack_params
flexjax.plants.adjoint: FullAdjoint CheckpointAdjoint TruncatedAdjoint ForwardAdjoint
flexjax.control.base: Controller compose
flexjax.control.servo: pid_servo servo_params
flexjax.control.dsfb: dsfb dsfb_params
flexjax.control.lqr: lqr dlqr
flexjax.control.riccati: care dare
flexjax.control.tracking: lq_tracking
flexjax.control.place: place
flexjax.control.closed_loop: closed_loop
flexjax.fit.autodiff: value_and_grad
flexjax.fit.optimize: tune
flexjax.fit.dsfb: tune_dsfb
flexjax.fit.lqr: tune_lqr
flexjax.fit.identify: identify_timeseries calibrate_sasaki
flexjax.rl.envs.reach: ReachEnv ReachConfig
flexjax.rl.envs.rewards: RewardConfig
flexjax.rl.envs.randomize: RandomizationConfig
flexjax.rl.agents.ppo: train_ppo
flexjax.rl.agents.trpo: train_trpo=train
flexjax.rl.train: TrainJobConfig run_training
flexjax.rl.evaluate: evaluate_policy
flexjax.rl.export: export_policy NumpyPolicy
"""

_EXPORTS, __getattr__, __dir__ = lazy_exports(__name__, _MODULES)
__all__ = ["__version__", *_EXPORTS]
