"""model: the arm's static structure (spec), its traced params and presets, the segment layout,
the MJCF writer, modal analysis (numpy and JAX) and the stable physics step."""

from flexjax._util.lazy import lazy_exports

_MODULES = """
flexjax.model.spec: ArmSpec
flexjax.model.params: ArmParams make_params validate_params PRESETS preset sasaki_two_link abduljabbar_one_link composite_one_link
flexjax.model.layout: Layout model_arrays
flexjax.model.mjcf: build_xml build_model
flexjax.model.modes: modal_frequencies
flexjax.model.timestep: TimestepChoice choose_timestep stable_model
flexjax.model.convergence: convergence_table
flexjax.model.analysis: power_spectrum spectral_peaks
"""

_EXPORTS, __getattr__, __dir__ = lazy_exports(__name__, _MODULES)
__all__ = [*_EXPORTS]
