"""plants: every plant implements the same pure ``init / step / observe`` API
(:mod:`flexjax.plants.base`); rollouts and how they are differentiated (adjoints)."""

# how :class:`flexjax.plants.mjx_arm.ArmPlant` may step the arm; here, not in mjx_arm, so that the
# CLI's parsers offer the same choices without importing the plant (and flax) at start-up
DYNAMICS = ("auto", "mjx", "chain", "fused")


def dynamics_for(dynamics: str, joint_type: str) -> str:
    """``"mjx"`` or ``"chain"`` for ``dynamics`` on an arm with elastic joints ``joint_type``:
    ``"auto"`` takes the chain step for hinge joints (every segment model the builder writes with
    them is a serial hinge chain it models) and ``mjx.step`` for ball joints; ``"fused"`` (the
    whole control step as one kernel) is asked for explicitly."""
    if dynamics not in DYNAMICS:
        raise ValueError(f"dynamics: must be one of {DYNAMICS}, got {dynamics!r}")
    if dynamics != "auto":
        return dynamics
    return "mjx" if joint_type == "ball" else "chain"


# how the chain step writes its 3- and 6-term sums (flexjax.plants.chain_dynamics.ChainStructure.sums)
SMALL_SUMS = ("reduce", "unrolled")

from flexjax._util.lazy import lazy_exports

_MODULES = """
flexjax.plants.mjx_arm: ArmPlant ArmState
flexjax.plants.modal: ModalBeamPlant ModalBeamParams
flexjax.plants.modal_prepared: PreparedModalPlant
flexjax.plants.rayleigh: RayleighChordPlant RayleighParams
flexjax.plants.flexjoint: FlexJointPlant FlexJointParams
flexjax.plants.rollout: rollout_batch rollout_in_chunks stack_params
flexjax.plants.arm_config: ArmConfig
flexjax.plants.adjoint: Adjoint FullAdjoint CheckpointAdjoint TruncatedAdjoint ForwardAdjoint as_adjoint
"""

_EXPORTS, __getattr__, __dir__ = lazy_exports(__name__, _MODULES)
__all__ = ['DYNAMICS', 'SMALL_SUMS', 'dynamics_for', *_EXPORTS]
