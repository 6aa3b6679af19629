"""plants: every plant implements the same pure ``init / step / observe`` API
(:mod:`flexjax.plants.base`); rollouts and how they are differentiated (adjoints)."""

# how :class:`flexjax.plants.mjx_arm.ArmPlant` may step the arm; here, not in mjx_arm, so that the
# CLI's parsers offer the same choices without importing the plant (and flax) at start-up
DYNAMICS = ("auto", "mjx", "chain")

from flexjax._util.lazy import lazy_exports

_EXPORTS = {
    "ArmPlant": "flexjax.plants.mjx_arm",
    "ArmState": "flexjax.plants.mjx_arm",
    "ModalBeamPlant": "flexjax.plants.modal",
    "ModalBeamParams": "flexjax.plants.modal",
    "PreparedModalPlant": "flexjax.plants.modal_prepared",
    "RayleighChordPlant": "flexjax.plants.rayleigh",
    "RayleighParams": "flexjax.plants.rayleigh",
    "FlexJointPlant": "flexjax.plants.flexjoint",
    "FlexJointParams": "flexjax.plants.flexjoint",
    "rollout_batch": "flexjax.plants.rollout",
    "rollout_in_chunks": "flexjax.plants.rollout",
    "stack_params": "flexjax.plants.rollout",
    "Adjoint": "flexjax.plants.adjoint",
    "FullAdjoint": "flexjax.plants.adjoint",
    "CheckpointAdjoint": "flexjax.plants.adjoint",
    "TruncatedAdjoint": "flexjax.plants.adjoint",
    "ForwardAdjoint": "flexjax.plants.adjoint",
    "as_adjoint": "flexjax.plants.adjoint",
}

__all__ = ['DYNAMICS', *_EXPORTS]
__getattr__, __dir__ = lazy_exports(__name__, _EXPORTS)
