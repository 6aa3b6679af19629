"""Direct strain feedback (DSFB) with fixed or adaptive gain (docs/control.md).

Joint torque term u_j = -k_j(t) ε_j, where ε_j is the root strain of the link
joint j drives (a static selection from the strain channels, with a sign).
Gain laws (per joint):

  * "fixed":    k = k_fixed (the paper's hand-tuned 0.45);
  * "integral": dk/dt = α ε²             (pure integral: drifts without bound
                under any persistent strain offset);
  * "leaky":    dk/dt = α ε² - β k       (the law used in practice).

Discretisation. ε is sampled once per control period dt and held (ZOH), so
both laws are integrated *exactly* over the period:

    integral: k_{n+1} = k_n + α ε_n² dt
    leaky:    k_{n+1} = k_n e^{-β dt} + α ε_n² (1 - e^{-β dt}) / β

(the leaky form is exact for any β dt, unconditionally stable, and tends to
the integral form as β -> 0). The torque at step n uses k_n (the gain before
the update). With α >= 0 and k(0) > 0 both laws keep k >= 0; k is also clamped
at 0 so that a user-supplied negative α cannot make the feedback destabilising.
All of α, β, k0, k_fixed are differentiable cparams.

Optional dynamic strain (``DSFBConfig.highpass_hz``, default off). Fed back
directly, the *static* strain of a loaded link (gravity, payload) is a constant
torque bias that the joint servo must fight, and under the adaptive law it
pumps k up for ever (α ε̄² never vanishes). With ``highpass_hz = f_c`` the
strain used in both the torque and the gain law is the first-order high-passed
strain ε_hp = ε - ε_lp, where ε_lp is a low-pass estimate of the static strain,
updated exactly for a held sample (ω_c = 2π f_c):

    ε_lp,{n+1} = ε_lp,n + (1 - e^{-ω_c dt}) (ε_n - ε_lp,n),   ε_lp,0 = ε_0

(primed with the first sample, so a strain already present at start-up is not
treated as a step). The published law -k ε is the ``highpass_hz=None`` case; with
the filter the law is -k ε_hp and dk/dt = α ε_hp² - β k. The cstate is then a
:class:`DSFBState` (gain, low-pass, primed flag) instead of the bare gain.
"""

from __future__ import annotations

import dataclasses
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from flexjax._util.validate import is_concrete
from flexjax.control.base import Controller

__all__ = ["DSFBConfig", "DSFBParams", "DSFBState", "dsfb_params", "dsfb", "leaky_gain_step"]

LAWS = ("fixed", "integral", "leaky")


@dataclasses.dataclass(frozen=True)
class DSFBConfig:
    """Static DSFB configuration.

    Attributes:
      dt: control period [s] (> 0).
      law: "fixed", "integral" or "leaky".
      strain_index: for each driven joint, the strain channel of y[strain_key]
        fed back (-1: no strain feedback on that joint). Its length is the
        number of joints (the action size).
      strain_sign: per joint +1/-1 (or any scale), default all +1.
      strain_key: observation key of the strain vector.
      highpass_hz: None (default: feed back the raw strain, the published law) or
        the corner frequency f_c [Hz] (> 0) of a first-order high-pass that
        removes the static strain before feedback (see module docstring).
    """

    dt: float = 0.002
    law: str = "leaky"
    strain_index: tuple[int, ...] = (0,)
    strain_sign: tuple[float, ...] | None = None
    strain_key: str = "strain"
    highpass_hz: float | None = None

    def __post_init__(self):
        from flexjax._util.validate import choice, integer, positive

        positive("dt", self.dt)
        choice("law", self.law, LAWS)
        if len(self.strain_index) == 0:
            raise ValueError("strain_index: need at least one joint, got ()")
        for i in self.strain_index:
            integer("strain_index entry", i, -1)
        if self.strain_sign is not None and len(self.strain_sign) != len(self.strain_index):
            raise ValueError(
                f"strain_sign: expected {len(self.strain_index)} entries, got {self.strain_sign!r}"
            )
        if self.highpass_hz is not None:
            positive("highpass_hz", self.highpass_hz)

    @property
    def n_joints(self) -> int:
        return len(self.strain_index)


@struct.dataclass
class DSFBParams:
    """DSFB parameters, each [nj] or scalar.

    Attributes:
      k_fixed: fixed gain [N·m per unit strain] (law "fixed").
      alpha: adaptation rate α [N·m/(strain²·s)] (>= 0).
      beta: leak rate β [1/s] (>= 0; law "leaky").
      k0: initial adaptive gain k(0) [N·m per unit strain] (> 0).
    """

    k_fixed: jax.Array
    alpha: jax.Array
    beta: jax.Array
    k0: jax.Array


class DSFBState(NamedTuple):
    """DSFB cstate when ``highpass_hz`` is set.

    Attributes:
      k: gain [nj]. lowpass: static-strain estimate [nj] (signed, selected
        strain units). primed: 0 before the first sample, 1 after [].
    """

    k: jax.Array
    lowpass: jax.Array
    primed: jax.Array


def dsfb_params(k_fixed=0.45, alpha=0.0, beta=0.0, k0=0.45) -> DSFBParams:
    """Build :class:`DSFBParams`, checking concrete values (k0 > 0, others >= 0)."""
    from flexjax._util.validate import nonnegative, positive

    vals = [jnp.asarray(v) for v in (k_fixed, alpha, beta, k0)]
    dtype = jnp.result_type(*vals, float)
    vals = [v.astype(dtype) for v in vals]
    if is_concrete(*vals):
        nonnegative("k_fixed", vals[0])
        nonnegative("alpha", vals[1])
        nonnegative("beta", vals[2])
        positive("k0", vals[3])
    return DSFBParams(*vals)


def leaky_gain_step(k, eps, alpha, beta, dt):
    """Exact step of dk/dt = α ε² - β k over dt with ε held constant.

    k_{n+1} = k e^{-β dt} + α ε² (1 - e^{-β dt}) / β, and k + α ε² dt at β = 0.
    """
    bdt = beta * dt
    decay = jnp.exp(-bdt)
    small = jnp.abs(bdt) < 1e-8
    safe_beta = jnp.where(small, 1.0, beta)
    # -expm1 keeps (1 - e^{-x}) accurate for small x; the series covers x -> 0.
    phi = jnp.where(small, dt * (1.0 - 0.5 * bdt), -jnp.expm1(-bdt) / safe_beta)
    return k * decay + alpha * eps**2 * phi


def dsfb(config: DSFBConfig) -> Controller:
    """Direct strain feedback u = -k ε as a :class:`Controller`.

    cparams: :class:`DSFBParams`; cstate: the current gain k [nj], or a
    :class:`DSFBState` when ``config.highpass_hz`` is set.
    ``ref`` is ignored. Output: torque [nj] (N·m) (compose with a servo via
    :func:`flexjax.control.base.compose`).
    """
    cfg = config
    idx = np.asarray(cfg.strain_index, dtype=int)
    mask = jnp.asarray(idx >= 0, dtype=float)
    sign = jnp.asarray(cfg.strain_sign if cfg.strain_sign is not None else np.ones(len(idx)))
    safe_idx = jnp.asarray(np.maximum(idx, 0))
    nj = len(idx)
    hp = cfg.highpass_hz is not None
    lp_gain = float(-np.expm1(-2.0 * np.pi * cfg.highpass_hz * cfg.dt)) if hp else 0.0

    def init(cparams):
        k = cparams.k_fixed if cfg.law == "fixed" else cparams.k0
        dtype = jnp.result_type(cparams.k_fixed, cparams.alpha, cparams.beta, cparams.k0, float)
        k = jnp.broadcast_to(jnp.asarray(k, dtype), (nj,))
        if hp:
            return DSFBState(k=k, lowpass=jnp.zeros((nj,), dtype), primed=jnp.zeros((), dtype))
        return k

    def apply(cparams, cstate, y, ref):
        strain = jnp.atleast_1d(jnp.asarray(y[cfg.strain_key]))
        eps = strain[safe_idx] * sign * mask
        if hp:
            k = cstate.k
            lp = jnp.where(cstate.primed > 0, cstate.lowpass, eps)
            lp_next = lp + lp_gain * (eps - lp)
            eps = eps - lp
        else:
            k = cstate
        p = cparams
        if cfg.law == "fixed":
            k = jnp.broadcast_to(p.k_fixed, (nj,)).astype(k.dtype)
            k_next = k
        elif cfg.law == "integral":
            k_next = k + p.alpha * eps**2 * cfg.dt
        else:
            k_next = leaky_gain_step(k, eps, p.alpha, p.beta, cfg.dt)
        u = -k * eps
        # keep the carry dtype fixed (lax.scan), whatever the observation dtype
        k_next = jnp.maximum(k_next, 0.0).astype(k.dtype)
        if hp:
            return u, DSFBState(k=k_next, lowpass=lp_next.astype(k.dtype), primed=jnp.ones((), k.dtype))
        return u, k_next

    return Controller(init, apply)
