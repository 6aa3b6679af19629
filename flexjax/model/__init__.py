"""model: the arm's static structure (spec), its traced params and presets, the segment layout,
the MJCF writer, modal analysis and the stable physics step."""

from flexjax._util.lazy import lazy_exports

_EXPORTS = {
    "ArmSpec": "flexjax.model.spec",
    "ArmParams": "flexjax.model.params",
    "make_params": "flexjax.model.params",
    "validate_params": "flexjax.model.params",
    "PRESETS": "flexjax.model.params",
    "preset": "flexjax.model.params",
    "sasaki_two_link": "flexjax.model.params",
    "abduljabbar_one_link": "flexjax.model.params",
    "composite_one_link": "flexjax.model.params",
    "Layout": "flexjax.model.layout",
    "model_arrays": "flexjax.model.layout",
    "build_xml": "flexjax.model.mjcf",
    "build_model": "flexjax.model.mjcf",
    "TimestepChoice": "flexjax.model.timestep",
    "choose_timestep": "flexjax.model.timestep",
    "modal_frequencies": "flexjax.model.timestep",
    "stable_model": "flexjax.model.timestep",
    "convergence_table": "flexjax.model.convergence",
    "power_spectrum": "flexjax.model.analysis",
    "spectral_peaks": "flexjax.model.analysis",
}

__all__ = [*_EXPORTS]
__getattr__, __dir__ = lazy_exports(__name__, _EXPORTS)
