"""System identification: fit model params to data by gradient descent.

* Time-series fit (:func:`identify_timeseries`): minimise the normalised MSE
  between simulated and measured channels (strain, angles, tip) through the
  rollout, in log space, by L-BFGS (default) or Adam (:func:`flexjax.fit.optimize.tune`).
  :func:`modal_timeseries_problem` and :func:`mjx_timeseries_problem` build
  synthetic problems (data from known params, fit from other params).
* Modal targets (:func:`identify_modal`): natural frequencies and damping
  ratios of the modal beam, differentiable through
  :func:`flexjax.plants.modal.modal_analysis`.
* Linearised segment arm: natural frequencies, modal damping ratios and mode
  shapes of the MJX arm linearised about the reference posture
  (:func:`flexjax.model.modes.arm_modes`, the JAX entry of the one modal
  analysis), differentiable in every params field that enters the stiffness
  and damping (drive stiffness/damping, E, structural damping). The mass matrix
  comes from C MuJoCo (``mj_fullM``) at the nominal params and is held fixed
  (so masses are not identified this way). :func:`select_modes` picks the
  pitch and yaw modes; :func:`calibrate_sasaki` fits the two-link arm's drive
  stiffnesses and damping to its measured 3 / 10 / 20 Hz peaks and ~10 s decay.
"""

from __future__ import annotations

from typing import Any, Callable

import jax.numpy as jnp
import numpy as np

from flexjax._util import validate
from flexjax.fit.optimize import TuneResult, to_plain, tune
from flexjax._util.xla_flags import FUSION_ON
from flexjax.model.modes import arm_modes, linearise


# =============================================================================
# generic time-series fit
# =============================================================================


def timeseries_loss(simulate: Callable[[Any], dict], target: dict, keys: tuple[str, ...]):
    """Normalised MSE ``sum_k mean((sim_k - target_k)^2) / var(target_k)``.

    Args:
      simulate: ``fields -> ys`` dict of arrays ``[T, ...]``.
      target: measured dict with at least ``keys``.
      keys: channels compared (each normalised by its own variance, so strain
        ~1e-4 and angles ~1 weigh alike).
    """
    scales = {}
    for k in keys:
        if k not in target:
            raise ValueError(f"keys: target has no channel {k!r}; available: {sorted(target)}")
        v = float(np.var(np.asarray(target[k])))
        scales[k] = v if v > 0 else 1.0

    def loss(fields):
        ys = simulate(fields)
        return sum(jnp.mean((jnp.asarray(ys[k]) - jnp.asarray(target[k])) ** 2) / scales[k] for k in keys)

    return loss


def identify_timeseries(simulate, target, init_fields: dict, keys, steps: int = 50, optimizer="lbfgs", progress=print,
                        ad_mode: str = "auto") -> TuneResult:
    """Fit positive params (dict ``name -> value``) to ``target`` time series.

    ``simulate(fields) -> ys``; see :func:`timeseries_loss`. Log space, L-BFGS
    by default (smooth small problems converge to ~1e-8 relative). ``ad_mode``
    ``"forward"`` differentiates the rollout in forward mode (a few fields over
    a long series: nothing stored; :mod:`flexjax.fit.autodiff`); ``"auto"`` does so
    on a GPU, reverse mode on a CPU (:func:`flexjax.fit.autodiff.resolve_mode`).
    """
    loss = timeseries_loss(simulate, target, tuple(keys))
    init = {k: jnp.asarray(v, float) for k, v in init_fields.items()}
    return tune(loss, init, optimizer, steps, True, progress, tol_grad=1e-12, ad_mode=ad_mode, desc="identify")


# --- modal plant synthetic problem ---------------------------------------------


def pulse_torque(T: int, dt: float, amplitude: float, width: float = 0.1):
    """Bang-bang torque [T, 1]: +amplitude for ``width`` s, -amplitude for the
    next ``width`` s, then zero (excites the modes, leaves the hub near rest)."""
    t = dt * np.arange(T)
    u = np.where(t < width, amplitude, np.where(t < 2 * width, -amplitude, 0.0))
    return jnp.asarray(u[:, None])


def modal_timeseries_problem(fields=("youngs_modulus", "tip_mass"), T: int = 500, dt: float = 0.002, amplitude: float = 0.05, base=None):
    """``simulate(fields_dict) -> ys`` for the modal beam under :func:`pulse_torque`.

    Unlisted params stay at ``base`` (default: the modal beam, docs/physics.md). Observed: tip [m],
    strain [-], hub_angle [rad].
    """
    from flexjax.plants.modal import ModalBeamParams
    from flexjax.plants.rollout import rollout
    from flexjax.plants.modal_prepared import PreparedModalPlant

    base = ModalBeamParams() if base is None else base
    for f in fields:
        if not hasattr(base, f):
            raise ValueError(f"fields: ModalBeamParams has no field {f!r}")
    plant = PreparedModalPlant(3, dt)
    u = pulse_torque(T, dt, amplitude)

    def simulate(fv):
        mats = plant.prepare(base.replace(**fv))
        _, ys = rollout(plant, mats, plant.init(mats), u)
        return dict(tip=ys["tip"], strain=ys["strain"][:, 0], hub_angle=ys["hub_angle"])

    return simulate


# --- MJX arm synthetic problem ---------------------------------------------------


def mjx_timeseries_problem(spec, params, fields=("tip_mass",), T: int = 5, amplitude: float = 0.2, plant=None):
    """``simulate(fields_dict) -> ys`` for an MJX arm in torque mode under a
    constant torque ``amplitude`` [N m] on every joint for T control steps.

    Observed: strain [T, 2 nl] (root torque-sensor strain), q [T, nj].
    """
    from flexjax.plants.mjx_arm import ArmPlant
    from flexjax.plants.rollout import rollout

    plant = ArmPlant(spec, params, action_mode="torque") if plant is None else plant
    u = jnp.full((T, spec.n_joints), amplitude)
    # Start one step in, so the first sample already carries strain.
    state0 = plant.init(params)

    def simulate(fv):
        p = params.replace(**{k: jnp.asarray(v) for k, v in fv.items()})
        _, ys = rollout(plant, p, plant.step(p, state0, u[0]), u)
        return dict(strain=ys["strain"].reshape(T, -1), q=ys["q"])

    return simulate


# =============================================================================
# modal targets of the modal beam
# =============================================================================


def identify_modal(target_freqs_hz, init_fields: dict, target_zeta=None, base=None, n_modes: int | None = None,
                   steps: int = 60, progress=print) -> TuneResult:
    """Fit ModalBeamParams fields to measured natural frequencies (Hz) and
    optionally damping ratios, least squares in log space (relative errors).
    """
    from flexjax.plants.modal import ModalBeamParams, modal_analysis

    base = ModalBeamParams() if base is None else base
    f_t = jnp.asarray(target_freqs_hz, float)
    n = int(f_t.shape[0]) if n_modes is None else n_modes
    validate.positive("target_freqs_hz", f_t)

    def loss(fv):
        p = base.replace(**fv)
        m = modal_analysis(p, n)
        r = jnp.sum((jnp.log(m.omega[: f_t.shape[0]] / (2 * jnp.pi)) - jnp.log(f_t)) ** 2)
        if target_zeta is not None:
            r = r + jnp.sum((jnp.log(jnp.broadcast_to(p.zeta, np.shape(np.asarray(target_zeta)))) - jnp.log(jnp.asarray(target_zeta))) ** 2)
        return r

    init = {k: jnp.asarray(v, float) for k, v in init_fields.items()}
    # reverse: a small eigenproblem, no horizon for forward mode to save on
    return tune(loss, init, "lbfgs", steps, True, progress, tol_grad=1e-12, compiler_options=FUSION_ON, desc="identify",
                ad_mode="reverse")


# =============================================================================
# linearised MJX arm
# =============================================================================


def select_modes(modes: dict):
    """Indices of (first pitch mode, second pitch mode, first yaw/torsion mode).

    Pitch: modes with > 50 % of their energy in x-axis dofs (joints 2, 3 and
    pitch-plane link bending); yaw: the mode with the largest z-axis share.
    Traceable (argmin/argmax over masked frequencies).
    """
    f = modes["freq_hz"]
    pitch = modes["share"].get("x", jnp.zeros_like(f)) > 0.5
    fp = jnp.where(pitch, f, jnp.inf)
    i1 = jnp.argmin(fp)
    i2 = jnp.argmin(fp.at[i1].set(jnp.inf))
    iz = jnp.argmax(modes["share"].get("z", jnp.zeros_like(f)))
    return jnp.stack([i1, i2, iz])


SASAKI_TARGETS = dict(freqs_hz=(3.0, 10.0, 20.0), decay_s=10.0, steady_strain=-2.98e-6)


def calibrate_sasaki(spec=None, params=None, targets: dict | None = None, steps: int = 100, progress=print):
    """Fit the two-link arm's drive stiffnesses (3) and a common drive-damping
    scale to its measured modes: first two pitch modes 3 and 10 Hz, the yaw
    (torsion, joint 1) mode 20 Hz, and a 10 s 5 % decay of the first mode.

    Fitted in log space by L-BFGS on the squared log-errors (relative errors)
    through :func:`flexjax.model.modes.arm_modes` (cheap: no MJX rollout). The steady strain is
    not fitted (reported target only).

    Returns dict with ``params`` (calibrated ArmParams), ``fitted``
    (drive_stiffness [3] N m/rad, drive_damping [3] N m s/rad), ``targets``,
    ``achieved`` (freqs Hz, decay s), ``initial`` (same, before), ``result``
    (:class:`TuneResult`).
    """
    from flexjax.model.params import sasaki_two_link

    if spec is None or params is None:
        spec, params = sasaki_two_link()
    if spec.n_joints != 3 or not spec.drive_compliance:
        raise ValueError("spec: calibrate_sasaki needs the three-joint arm with drive_compliance=True")
    targets = dict(SASAKI_TARGETS, **(targets or {}))
    f_t = jnp.asarray(targets["freqs_hz"], float)
    validate.positive("targets.freqs_hz", f_t)
    validate.positive("targets.decay_s", targets["decay_s"])
    lin = linearise(spec, params)
    d0 = jnp.asarray(params.drive_damping)

    def apply(z):
        return params.replace(drive_stiffness=z["k"], drive_damping=d0 * z["d_scale"])

    def measure(p):
        modes = arm_modes(spec, p, lin)
        idx = select_modes(modes)
        return modes["freq_hz"][idx], modes["decay_s"][idx[0]]

    def loss(z):
        f, decay = measure(apply(z))
        return jnp.sum((jnp.log(f) - jnp.log(f_t)) ** 2) + (jnp.log(decay) - jnp.log(targets["decay_s"])) ** 2

    init = dict(k=jnp.asarray(params.drive_stiffness, float), d_scale=jnp.asarray(1.0))
    f0, dec0 = measure(params)
    res = tune(loss, init, "lbfgs", steps, True, progress, every=10, tol_grad=1e-12, ad_mode="reverse",
               desc="calibrate")  # eigenproblem
    best = apply(res.best_params)
    f1, dec1 = measure(best)
    report = dict(
        targets=dict(freqs_hz=list(map(float, f_t)), decay_s=float(targets["decay_s"]),
                     steady_strain=float(targets["steady_strain"])),
        initial=dict(freqs_hz=np.asarray(f0).tolist(), decay_s=float(dec0)),
        achieved=dict(freqs_hz=np.asarray(f1).tolist(), decay_s=float(dec1)),
        fitted=dict(drive_stiffness=np.asarray(best.drive_stiffness).tolist(),
                    drive_damping=np.asarray(best.drive_damping).tolist()),
        steady_strain="not fitted (gravity-loaded static strain is set by masses, not by the fitted springs)",
        model=dict(segments=list(spec.segments), spring_layout=spec.spring_layout, joint_type=spec.joint_type,
                   motors="locked", gravity_stiffness=True),
        loss=float(res.best_cost),
    )
    return dict(params=best, report=report, result=res)


__all__ = [
    "timeseries_loss", "identify_timeseries", "pulse_torque", "modal_timeseries_problem", "mjx_timeseries_problem",
    "identify_modal", "select_modes", "calibrate_sasaki",
    "SASAKI_TARGETS", "to_plain",
]
