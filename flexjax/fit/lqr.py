"""Tuning LQR weights by gradient through the differentiable CARE.

Q = C'C + a G'G, R = p (C, G: tip position and velocity rows of the modal
beam), scored by :func:`lqr_metric` on the closed loop; compared with
Nelder-Mead and a grid search.
"""

from __future__ import annotations

import dataclasses
import jax
import jax.numpy as jnp
import numpy as np

from flexjax._util import validate
from flexjax._util.xla_flags import FUSION_ON
from flexjax.fit import costs
from flexjax.fit.optimize import tune


@dataclasses.dataclass(frozen=True)
class LQRTuneConfig:
    """Closed-loop metric for tuning the modal beam's LQR weights (a, p).

    From x(0) with q1(0) = ``q1_0`` (first flexible mode excited, as published)
    the continuous closed loop u = -K(a, p) x is sampled exactly every ``dt``
    for ``T`` s and scored by

        J = sum_k dt (y_k^2 + c ydot_k^2 + w u_k^2) + lam * softpeak(|u|)^2

    (tip position y [m], velocity ydot [m/s], torque u [N m]; softpeak =
    :func:`flexjax.fit.costs.peak_torque`). With lam = 0 and T -> inf the optimum
    is the LQR itself, a = c, p = w (a built-in check); the peak-torque
    (actuator-effort) penalty lam > 0 moves the optimum to a larger p and a,
    still interior. Defaults c = 0.01, w = 1e-3, lam = 3e-3.
    """

    q1_0: float = 0.15
    T: float = 2.0
    dt: float = 0.002
    c: float = 0.01
    w: float = 1e-3
    lam: float = 3e-3
    temperature: float = 0.01
    n_modes: int = 3

    def __post_init__(self):
        validate.positive("T", self.T)
        validate.positive("dt", self.dt)
        for name in ("c", "w", "lam"):
            validate.nonnegative(name, getattr(self, name))
        validate.positive("temperature", self.temperature)
        validate.integer("n_modes", self.n_modes, 1, 10)

    @property
    def steps(self) -> int:
        return int(round(self.T / self.dt))


def lqr_metric(weights, cfg: LQRTuneConfig = LQRTuneConfig(), beam=None):
    """Closed-loop metric J (see :class:`LQRTuneConfig`) of LQR(a, p).

    Args:
      weights: dict with ``a`` (s^2) and ``p`` (1/(N m)^2 scale), scalars > 0.
      beam: :class:`ModalBeamParams` (default: the modal beam, docs/physics.md).

    Differentiable in a, p (implicit CARE VJP) and in the beam params.
    """
    from flexjax.control.lqr import lqr, output_weights
    from flexjax.plants.modal import ModalBeamParams, linear_system

    beam = ModalBeamParams() if beam is None else beam
    A, B, C, G, _ = linear_system(beam, cfg.n_modes)
    K, _, _ = lqr(A, B, output_weights(C, G, weights["a"]), jnp.reshape(weights["p"], (1, 1)), eigs=False)
    Ad = jax.scipy.linalg.expm((A - B @ K) * cfg.dt)
    x0 = jnp.zeros(A.shape[0]).at[2].set(cfg.q1_0)
    _, xs = jax.lax.scan(lambda x, _: (Ad @ x, x), x0, None, length=cfg.steps)
    y, yd, u = xs @ C[0], xs @ G[0], -(xs @ K.T)
    ys = dict(y=y, yd=yd)
    integral = cfg.dt * jnp.sum(y**2 + cfg.c * yd**2) + cfg.w * costs.effort(ys, u, cfg.dt)
    return integral + cfg.lam * costs.peak_torque(ys, u, cfg.dt, cfg.temperature) ** 2


LQR_REFERENCE = dict(a=0.01, p=0.1)  # modal-beam reference weights


def tune_lqr(cfg: LQRTuneConfig = LQRTuneConfig(), init=None, steps: int = 60, progress=print):
    """Tune (a, p) by L-BFGS in log space on :func:`lqr_metric`. Returns :class:`TuneResult`."""
    init = dict(LQR_REFERENCE) if init is None else dict(init)
    init = {k: jnp.asarray(v, float) for k, v in init.items()}
    # reverse: the metric goes through the Riccati solver's custom_vjp, which forward mode cannot
    return tune(lambda w: lqr_metric(w, cfg), init, "lbfgs", steps, True, progress, tol_grad=1e-10,
                compiler_options=FUSION_ON, ad_mode="reverse")


def nelder_mead_lqr(cfg: LQRTuneConfig = LQRTuneConfig(), init=None, xatol: float = 1e-4):
    """Derivative-free check: scipy Nelder-Mead on the same metric in (log a, log p).

    Returns dict(a, p, cost, nfev).
    """
    import scipy.optimize

    init = dict(LQR_REFERENCE) if init is None else init
    f = jax.jit(lambda z: lqr_metric(dict(a=jnp.exp(z[0]), p=jnp.exp(z[1])), cfg))
    res = scipy.optimize.minimize(
        lambda z: float(f(jnp.asarray(z))), np.log([init["a"], init["p"]]), method="Nelder-Mead",
        options=dict(xatol=xatol, fatol=1e-12, maxiter=2000),
    )
    return dict(a=float(np.exp(res.x[0])), p=float(np.exp(res.x[1])), cost=float(res.fun), nfev=int(res.nfev))


def grid_lqr(cfg: LQRTuneConfig = LQRTuneConfig(), a_range=(1e-4, 1.0), p_range=(1e-4, 10.0), n: int = 21):
    """Log-spaced grid search on the same metric. Returns dict(a, p, cost, step) where
    ``step`` is the grid's log-spacing (its resolution) in (ln a, ln p)."""
    la = np.linspace(np.log(a_range[0]), np.log(a_range[1]), n)
    lp = np.linspace(np.log(p_range[0]), np.log(p_range[1]), n)
    f = jax.jit(jax.vmap(lambda x, y: lqr_metric(dict(a=jnp.exp(x), p=jnp.exp(y)), cfg)))
    A_, P_ = np.meshgrid(la, lp, indexing="ij")
    J = np.asarray(f(jnp.asarray(A_.ravel()), jnp.asarray(P_.ravel()))).reshape(n, n)
    i, j = np.unravel_index(np.nanargmin(J), J.shape)
    return dict(a=float(np.exp(la[i])), p=float(np.exp(lp[j])), cost=float(J[i, j]),
                step=(float(la[1] - la[0]), float(lp[1] - lp[0])), grid=J)
