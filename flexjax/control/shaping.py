"""Input shapers: impulse sequences that cancel the residual vibration of a mode.

A shaper is a ``Shaper(amplitudes [k], times [k])`` pair; convolving a command
with it (``sum_i A_i u(t - t_i)``) moves the plant with little vibration of
the mode it was designed for.  Designs follow Singer & Seering (1990, ZV and
ZVD) and Singhose, Seering & Singer (EI), for a mode of undamped natural
frequency ``omega_n`` (rad/s) and damping ratio ``zeta``, using the damped
period ``T_d = 2 pi / (omega_n sqrt(1 - zeta^2))``.

Everything is pure JAX: designs are differentiable in ``omega_n`` and
``zeta``, and shaping a sampled signal uses linear interpolation for the
fractional delays, so the shaped signal is differentiable in the impulse
times too.  Residual vibration ``V`` is returned as a fraction of the
unshaped vibration (1.0 = 100 %).
"""

from __future__ import annotations

import functools
from typing import Any, Callable, Mapping, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from flexjax._util import validate
from flexjax._util.validate import check_if_concrete, is_concrete

__all__ = [
    "Shaper",
    "zv",
    "zvd",
    "ei",
    "convolve",
    "apply_shaper",
    "shape_sampled",
    "residual_vibration",
    "robustness_curve",
    "insensitivity",
    "plot_robustness",
]


class Shaper(NamedTuple):
    """Impulse sequence: ``amplitudes`` [k] (sum 1) at ``times`` [k] (s, ascending, first 0)."""

    amplitudes: jax.Array
    times: jax.Array


def _f(x: Any) -> jax.Array:
    return jnp.asarray(x, dtype=jnp.result_type(float))


def _as_shaper(shaper: Any) -> Shaper:
    """Accept a ``Shaper`` or any ``(amplitudes, times)`` pair of equal 1-D shape."""
    amps, times = (_f(x) for x in shaper)
    if amps.ndim != 1 or amps.shape != times.shape:
        raise ValueError(
            f"shaper: expected amplitudes and times of one shape [k], got {amps.shape} and {times.shape}"
        )
    return Shaper(amps, times)


def _check_mode(omega_n: Any, zeta: Any, zeta_max: float = 1.0) -> None:
    check_if_concrete(validate.positive, "omega_n", omega_n)
    if is_concrete(zeta):
        validate.in_range("zeta", zeta, 0.0, zeta_max, hi_open=zeta_max >= 1.0)


def _period_k(omega_n: jax.Array, zeta: jax.Array) -> tuple[jax.Array, jax.Array]:
    """Damped period T_d and the per-half-period decay K = exp(-zeta pi / sqrt(1 - zeta^2))."""
    root = jnp.sqrt(1.0 - zeta**2)
    return 2.0 * jnp.pi / (omega_n * root), jnp.exp(-zeta * jnp.pi / root)


# Designs and evaluations are jitted internally (checks stay outside, on
# concrete inputs): eager dispatch of their dozen tiny ops costs more than
# the arithmetic.
@jax.jit
def _zv(omega_n: jax.Array, zeta: jax.Array) -> Shaper:
    t_d, k = _period_k(omega_n, zeta)
    amps = jnp.stack([jnp.ones_like(k), k]) / (1.0 + k)
    return Shaper(amps, jnp.stack([jnp.zeros_like(t_d), 0.5 * t_d]))


@jax.jit
def _zvd(omega_n: jax.Array, zeta: jax.Array) -> Shaper:
    t_d, k = _period_k(omega_n, zeta)
    amps = jnp.stack([jnp.ones_like(k), 2.0 * k, k**2]) / (1.0 + k) ** 2
    return Shaper(amps, jnp.stack([jnp.zeros_like(t_d), 0.5 * t_d, t_d]))


@jax.jit
def _ei(omega_n: jax.Array, z: jax.Array, v: jax.Array) -> Shaper:
    t_d, _ = _period_k(omega_n, z)
    a1 = 0.24968 + 0.24961 * v + (0.80008 + 1.23328 * v) * z + (0.49599 + 3.17316 * v) * z**2
    a3 = 0.25149 + 0.21474 * v + (-0.83249 + 1.41498 * v) * z + (0.85181 - 4.90094 * v) * z**2
    a2 = 1.0 - a1 - a3
    t2 = (
        0.49990
        + (0.46159 * v + 8.57843 * v**2) * z
        + (4.26169 * v - 108.644 * v**2) * z**2
        + (1.75601 * v + 336.989 * v**2) * z**3
    ) * t_d
    return Shaper(jnp.stack([a1, a2, a3]), jnp.stack([jnp.zeros_like(t_d), t2, t_d]))


def zv(omega_n: Any, zeta: Any = 0.0) -> Shaper:
    """Zero-vibration shaper: 2 impulses, zero residual vibration at ``omega_n``.

    Args:
      omega_n: undamped natural frequency of the mode, rad/s, > 0 (scalar).
      zeta: damping ratio in [0, 1).

    Returns:
      ``Shaper`` with amplitudes ``[1, K] / (1 + K)`` at times ``[0, T_d / 2]``.
    """
    _check_mode(omega_n, zeta)
    return _zv(_f(omega_n), _f(zeta))


def zvd(omega_n: Any, zeta: Any = 0.0) -> Shaper:
    """Zero-vibration-and-derivative shaper: 3 impulses, flat zero of V at ``omega_n``.

    Returns:
      ``Shaper`` with amplitudes ``[1, 2K, K^2] / (1 + K)^2`` at ``[0, T_d/2, T_d]``.
    """
    _check_mode(omega_n, zeta)
    return _zvd(_f(omega_n), _f(zeta))


def ei(omega_n: Any, zeta: Any = 0.0, V: Any = 0.05) -> Shaper:
    """Extra-insensitive shaper: 3 impulses, residual vibration <= ``V`` over a wide band.

    Instead of a zero at ``omega_n`` the EI shaper lets the vibration reach the
    tolerance ``V`` there (a hump) and places two zeros on either side, which
    widens the band where vibration stays below ``V``.  Undamped it is exactly
    ``[(1+V)/4, (1-V)/2, (1+V)/4]`` at ``[0, T/2, T]``, with ``V(omega_n) = V``.
    With damping there is no closed form; this uses Singhose's published
    curve fits (valid for 0 <= zeta <= 0.3, 0 <= V <= 0.15).  The fits are
    approximate even at zeta = 0 (amplitudes off the exact values by up to
    ~6e-4 for V = 0.05), so ``V(omega_n)`` equals ``V`` only to within
    about 0.0025 absolute for V = 0.05 (0.0084 at worst over the valid range)
    and the two zeros are near-zeros (V < ~1.5e-3).

    Args:
      omega_n: rad/s, > 0.  zeta: in [0, 0.3].  V: vibration tolerance in [0, 0.15].

    Returns:
      ``Shaper`` with 3 impulses at ``[0, t2, T_d]``.
    """
    if is_concrete(V):
        validate.in_range("V", V, 0.0, 0.15)
    _check_mode(omega_n, zeta, zeta_max=0.3)
    return _ei(_f(omega_n), _f(zeta), _f(V))


def convolve(a: Shaper, b: Shaper) -> Shaper:
    """Shaper for two modes: every impulse of ``a`` convolved with every impulse of ``b``.

    The result has ``k_a * k_b`` impulses sorted by time; its residual
    vibration is the product of the two shapers' at each frequency, so it
    cancels the modes of both.  Coincident impulses are kept separate.
    """
    a, b = _as_shaper(a), _as_shaper(b)
    amps = (a.amplitudes[:, None] * b.amplitudes[None, :]).reshape(-1)
    times = (a.times[:, None] + b.times[None, :]).reshape(-1)
    order = jnp.argsort(times)
    return Shaper(amps[order], times[order])


def apply_shaper(
    shaper: Shaper, ref_fn: Callable[[jax.Array], jax.Array]
) -> Callable[[jax.Array], jax.Array]:
    """Shape a continuous-time reference: returns ``t -> sum_i A_i ref_fn(t - t_i)``.

    ``ref_fn`` maps a time (scalar or ``[T]``, s) to ``t.shape + P``; so does the
    result.  Differentiable in the shaper (through ``ref_fn``'s own
    dependence on time) and in whatever ``ref_fn`` closes over.
    """

    shaper = _as_shaper(shaper)

    def shaped(t: Any) -> jax.Array:
        t = _f(t)
        vals = jax.vmap(lambda ti: ref_fn(t - ti))(shaper.times)
        return jnp.tensordot(shaper.amplitudes, vals, axes=1)

    return shaped


def shape_sampled(shaper: Shaper, signal: Any, dt: float, pad: str = "zero") -> jax.Array:
    """Shape a sampled signal: ``y[n] = sum_i A_i x(n dt - t_i)``.

    ``x`` between samples is the linear interpolation of ``signal``, so ``y`` is
    differentiable in the impulse times (piecewise linear between sample
    crossings).  Before the first sample ``x`` is 0 (``pad="zero"``, causal
    filtering from rest, as for a step starting at ``t = 0``) or the first
    sample (``pad="hold"``, for a signal already at a non-zero level).

    Args:
      shaper: ``Shaper`` with times >= 0, s.
      signal: ``[T, ...]`` samples at ``n dt``.
      dt: sample period, s, > 0.
      pad: ``"zero"`` or ``"hold"``.

    Returns:
      ``[T, ...]``, delayed by the shaper's duration relative to ``signal``.
    """
    check_if_concrete(validate.positive, "dt", dt)
    validate.choice("pad", pad, ("zero", "hold"))
    x = _f(signal)
    if x.ndim < 1:
        raise ValueError(f"signal: expected shape [T, ...], got {x.shape}")
    return _shape_sampled(_as_shaper(shaper), x, _f(dt), pad)


@functools.partial(jax.jit, static_argnames="pad")
def _shape_sampled(shaper: Shaper, x: jax.Array, dt: jax.Array, pad: str) -> jax.Array:
    n_samples = x.shape[0]
    # Position of t_n - t_i in samples: [k, T].
    pos = jnp.arange(n_samples)[None, :] - shaper.times[:, None] / dt
    base = jnp.floor(pos)
    frac = pos - jax.lax.stop_gradient(base)
    idx = base.astype(jnp.int32)
    before = x[0] if pad == "hold" else jnp.zeros_like(x[0])

    def at(j: jax.Array) -> jax.Array:
        vals = x[jnp.clip(j, 0, n_samples - 1)]
        mask = (j < 0).reshape(j.shape + (1,) * (x.ndim - 1))
        return jnp.where(mask, before, vals)

    lo, hi = at(idx), at(idx + 1)
    fr = frac.reshape(frac.shape + (1,) * (x.ndim - 1))
    delayed = lo + fr * (hi - lo)  # [k, T, ...]
    return jnp.tensordot(shaper.amplitudes, delayed, axes=1)


def residual_vibration(shaper: Shaper, omega: Any, zeta: Any) -> jax.Array:
    """Residual vibration of a mode after the last impulse, as a fraction of unshaped.

        V = exp(-zeta omega t_n) sqrt(C^2 + S^2),
        C = sum_i A_i exp(zeta omega t_i) cos(omega_d t_i),
        S = sum_i A_i exp(zeta omega t_i) sin(omega_d t_i),

    with ``omega_d = omega sqrt(1 - zeta^2)`` and ``t_n`` the last impulse time.
    This is the standard (Singer & Seering) normalisation: the shaped
    vibration divided by that of an unshaped unit impulse (or step) given at
    ``t_n``; relative to an unshaped command given at t = 0 the ratio is
    ``V * exp(zeta omega t_n)``.  A single unit impulse gives V = 1 (multiply
    by 100 for percent).

    Args:
      shaper: ``Shaper`` with ``[k]`` arrays.
      omega: actual undamped frequency of the mode, rad/s, any shape.
      zeta: its damping ratio in [0, 1), broadcastable with ``omega``.

    Returns:
      ``V`` of the broadcast shape of ``omega`` and ``zeta``.  Differentiable;
      where V = 0 exactly the (non-existent) gradient of the square root is
      returned as 0.
    """
    return _residual_vibration(_as_shaper(shaper), _f(omega), _f(zeta))


@jax.jit
def _residual_vibration(shaper: Shaper, omega: jax.Array, zeta: jax.Array) -> jax.Array:
    omega, zeta = jnp.broadcast_arrays(omega, zeta)
    w = omega[..., None]
    z = zeta[..., None]
    t_i = shaper.times
    t_n = jnp.max(t_i)
    wd = w * jnp.sqrt(1.0 - z**2)
    # exp(-zeta omega (t_n - t_i)) instead of the formula's factored form
    # avoids overflow of exp(zeta omega t_i) for long shapers.
    decay = shaper.amplitudes * jnp.exp(-z * w * (t_n - t_i))
    c = jnp.sum(decay * jnp.cos(wd * t_i), axis=-1)
    s = jnp.sum(decay * jnp.sin(wd * t_i), axis=-1)
    sq = c**2 + s**2
    pos = sq > 0.0
    return jnp.where(pos, jnp.sqrt(jnp.where(pos, sq, 1.0)), 0.0)


def robustness_curve(shaper: Shaper, omega_design: Any, zeta: Any, ratios: Any) -> jax.Array:
    """Residual vibration ``V`` at frequencies ``ratios * omega_design``: ``[R]`` for ``ratios`` [R]."""
    return residual_vibration(shaper, _f(ratios) * _f(omega_design), zeta)


def insensitivity(ratios: Any, v: Any, level: float = 0.05) -> float:
    """Width (in units of the ratio) of the band around ratio 1 where ``v <= level``.

    ``ratios`` [R] ascending, ``v`` [R] a robustness curve.  The band is the
    contiguous run of grid points with ``v <= level`` that contains the grid
    point nearest ratio 1 (0.0 if that point is above ``level``); the width is
    measured between its end grid points, so resolution is the grid spacing.
    """
    r = np.asarray(ratios, dtype=float)
    vv = np.asarray(v, dtype=float)
    ok = vv <= level
    i = int(np.argmin(np.abs(r - 1.0)))
    if not ok[i]:
        return 0.0
    lo = i
    while lo > 0 and ok[lo - 1]:
        lo -= 1
    hi = i
    while hi < len(r) - 1 and ok[hi + 1]:
        hi += 1
    return float(r[hi] - r[lo])


def plot_robustness(
    curves: Mapping[str, tuple[Any, Any]],
    path: str,
    tolerance: float | None = 0.05,
    title: str = "Shaper robustness",
) -> str:
    """Plot robustness curves (e.g. ZV vs ZVD vs EI) to an image file.

    Args:
      curves: name -> ``(ratios [R], V [R])``, ``V`` as a fraction.
      path: output file (format from its suffix, e.g. ``.png``).
      tolerance: draw this vibration level as a dashed line (None: no line).

    Returns:
      ``path``.  Uses the Agg canvas directly, so it neither needs a display
      nor changes the global matplotlib backend.
    """
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    if not curves:
        raise ValueError("curves: expected at least one curve, got an empty mapping")
    fig = Figure(figsize=(6.0, 4.0))
    FigureCanvasAgg(fig)
    ax = fig.add_subplot(1, 1, 1)
    for name, (ratios, v) in curves.items():
        ax.plot(np.asarray(ratios), 100.0 * np.asarray(v), label=str(name))
    if tolerance is not None:
        ax.axhline(100.0 * tolerance, color="k", linestyle="--", linewidth=0.8,
                   label=f"{100.0 * tolerance:g} %")
    ax.set_xlabel("actual / design frequency")
    ax.set_ylabel("residual vibration (%)")
    ax.set_title(title)
    ax.set_ylim(bottom=0.0)
    ax.grid(True, alpha=0.3)
    ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    return path
