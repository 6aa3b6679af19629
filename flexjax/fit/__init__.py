"""fit: gradients through rollouts, the one optimiser loop, and the problems built on it.

- :mod:`flexjax.fit.optimize`: :func:`tune` (Adam / L-BFGS in log space), :class:`TuneResult`.
- :mod:`flexjax.fit.autodiff`: :func:`value_and_grad` in reverse or forward mode.
- :mod:`flexjax.fit.dsfb`: the adaptive strain-feedback tuning problem.
- :mod:`flexjax.fit.lqr`: LQR weights through the differentiable CARE.
- :mod:`flexjax.fit.identify`: model parameters from time series or modal targets.
- :mod:`flexjax.fit.costs`: tip error, strain energy, settling, effort.
"""

from flexjax._util.lazy import lazy_exports

_MODULES = """
flexjax.fit.optimize: tune TuneResult make_optimizer save_result to_plain format_values
flexjax.fit.autodiff: value_and_grad
flexjax.fit.dsfb: GRADIENTS DSFBTuneConfig make_dsfb_problem tune_dsfb
flexjax.fit.lqr: LQRTuneConfig LQR_REFERENCE lqr_metric tune_lqr nelder_mead_lqr grid_lqr
flexjax.fit.identify: identify_timeseries identify_modal calibrate_sasaki
"""

_EXPORTS, __getattr__, __dir__ = lazy_exports(__name__, _MODULES)
__all__ = [*_EXPORTS]
