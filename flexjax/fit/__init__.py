"""fit: gradients through rollouts, the one optimiser loop, and the problems built on it.

- :mod:`flexjax.fit.optimize`: :func:`tune` (Adam / L-BFGS in log space), :class:`TuneResult`.
- :mod:`flexjax.fit.autodiff`: :func:`value_and_grad` in reverse or forward mode.
- :mod:`flexjax.fit.dsfb`: the adaptive strain-feedback tuning problem.
- :mod:`flexjax.fit.lqr`: LQR weights through the differentiable CARE.
- :mod:`flexjax.fit.identify`: model parameters from time series or modal targets.
- :mod:`flexjax.fit.costs`: tip error, strain energy, settling, effort.
"""

from flexjax._util.lazy import lazy_exports

_EXPORTS = {
    "tune": "flexjax.fit.optimize",
    "TuneResult": "flexjax.fit.optimize",
    "make_optimizer": "flexjax.fit.optimize",
    "save_result": "flexjax.fit.optimize",
    "to_plain": "flexjax.fit.optimize",
    "format_values": "flexjax.fit.optimize",
    "value_and_grad": "flexjax.fit.autodiff",
    "GRADIENTS": "flexjax.fit.dsfb",
    "DSFBTuneConfig": "flexjax.fit.dsfb",
    "make_dsfb_problem": "flexjax.fit.dsfb",
    "tune_dsfb": "flexjax.fit.dsfb",
    "LQRTuneConfig": "flexjax.fit.lqr",
    "LQR_REFERENCE": "flexjax.fit.lqr",
    "lqr_metric": "flexjax.fit.lqr",
    "tune_lqr": "flexjax.fit.lqr",
    "nelder_mead_lqr": "flexjax.fit.lqr",
    "grid_lqr": "flexjax.fit.lqr",
    "identify_timeseries": "flexjax.fit.identify",
    "identify_modal": "flexjax.fit.identify",
    "calibrate_sasaki": "flexjax.fit.identify",
}

__all__ = list(_EXPORTS)
__getattr__, __dir__ = lazy_exports(__name__, _EXPORTS)
