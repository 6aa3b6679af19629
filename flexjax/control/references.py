"""Reference trajectories for joints and tips, as pure JAX functions of time.

Every generator takes a time ``t`` (scalar or array ``[T]``, s) and parameters
that are scalars or arrays of one common broadcast shape ``P`` (for example
``[J]``, one value per joint).  The result has shape ``t.shape + P``: time
first, then the parameter axes, so ``trapezoid(t[T], amplitude=[J], ...)`` is a
``[T, J]`` joint reference.  Units follow the amplitude (rad for joint angles,
m for tip positions); all times are seconds.

The generators are differentiable (``jax.grad``/``jax.jacfwd``) in their
amplitude and timing parameters.  Ramps are exactly piecewise linear in ``t``;
their values are smooth functions of the timing parameters everywhere except
where a sample time sits exactly on a corner, a set of measure zero, so
gradients exist almost everywhere and agree with central finite differences
when no corner lies within the difference step (this is what the tests check).
A step's switching time ``t0`` has a zero gradient almost everywhere: use a
ramp or ``min_jerk`` when the timing itself is to be tuned.

``Reference`` bundles a generator name with its parameters (and, optionally,
an input shaper) into one pytree, so a reference can be passed through
``jit``/``vmap``/``grad`` as an argument of controllers and RL environments.
"""

from __future__ import annotations

import functools
import math
from typing import Any, Callable

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from flexjax._util import validate
from flexjax._util.validate import check_if_concrete, is_concrete

__all__ = [
    "step",
    "trapezoid",
    "min_jerk",
    "min_jerk_derivs",
    "r1",
    "r1_derivs",
    "sample",
    "Reference",
    "KINDS",
]


def _prep(t: Any, *params: Any) -> tuple[jax.Array, list[jax.Array], tuple[int, ...]]:
    """Broadcast params to one shape P and give ``t`` trailing unit axes for P."""
    ps = [jnp.asarray(p, dtype=jnp.result_type(float)) for p in params]
    pshape = jnp.broadcast_shapes(*[p.shape for p in ps]) if ps else ()
    t = jnp.asarray(t, dtype=jnp.result_type(float))
    tb = jnp.reshape(t, t.shape + (1,) * len(pshape))
    return tb, ps, t.shape + tuple(pshape)


def step(t: Any, amplitude: Any, t0: Any = 0.0) -> jax.Array:
    """Step of height ``amplitude`` switched on at ``t0`` (value ``amplitude`` at ``t == t0``).

    Args:
      t: time, scalar or ``[T]``, s.
      amplitude: step height, broadcastable to ``P``.
      t0: switching time, s, broadcastable to ``P``.

    Returns:
      ``t.shape + P``.  Differentiable in ``amplitude``; the gradient in ``t0``
      is zero almost everywhere (a step has no smooth dependence on it).
    """
    return _step(t, amplitude, t0)


@jax.jit
def _step(t: Any, amplitude: Any, t0: Any) -> jax.Array:
    tb, (a, t0), out_shape = _prep(t, amplitude, t0)
    return jnp.broadcast_to(jnp.where(tb >= t0, a, 0.0), out_shape)


def trapezoid(
    t: Any,
    amplitude: Any,
    rise: Any,
    width: Any,
    fall: Any,
    period: Any = math.inf,
    offset: Any = 0.0,
    delay: Any = 0.0,
) -> jax.Array:
    """Trapezoidal pulse (the source model's pulse source), optionally periodic.

    Starting at ``delay`` the output ramps linearly from ``offset`` to
    ``offset + amplitude`` over ``rise``, holds for ``width``, ramps back over
    ``fall`` and stays at ``offset`` until the next period starts.  Before
    ``delay`` it is ``offset``.  With ``period = inf`` (default) there is one
    pulse.

    Args:
      t: time, scalar or ``[T]``, s.
      amplitude: pulse height above ``offset``.
      rise, fall: ramp durations, s, > 0.
      width: hold duration at the top, s, >= 0.
      period: repetition period, s, >= rise + width + fall, or ``inf``.
      offset: base level.
      delay: start time of the first pulse, s.
      (All broadcastable to one shape ``P``.)

    Returns:
      ``t.shape + P``.  Exactly piecewise linear in ``t``; differentiable in
      every parameter except at the corners (see the module docstring).
    """
    check_if_concrete(validate.positive, "rise", rise)
    check_if_concrete(validate.nonnegative, "width", width)
    check_if_concrete(validate.positive, "fall", fall)
    periodic = not (isinstance(period, (int, float)) and math.isinf(period))
    if periodic and is_concrete((period, rise, width, fall)):
        p = np.asarray(period, dtype=float)
        if np.any(np.isnan(p)) or np.any(p <= 0):
            raise ValueError(f"period: must be > 0 or inf, got {period!r}")
        span = np.asarray(rise, float) + np.asarray(width, float) + np.asarray(fall, float)
        if np.any(p < span):
            raise ValueError(
                f"period: must be >= rise + width + fall = {span!r}, got {period!r}"
            )
    return _trapezoid(t, amplitude, rise, width, fall, period, offset, delay, periodic)


@functools.partial(jax.jit, static_argnames="periodic")
def _trapezoid(t, amplitude, rise, width, fall, period, offset, delay, periodic: bool) -> jax.Array:
    tb, (a, rise, width, fall, period, offset, delay), out_shape = _prep(
        t, amplitude, rise, width, fall, period, offset, delay
    )
    tau = tb - delay
    if periodic:
        finite = jnp.isfinite(period)
        # Double `where`: an infinite period must not reach `mod`, whose
        # gradient there is NaN even when the branch is discarded.
        safe_period = jnp.where(finite, period, 1.0)
        wrapped = jnp.where(tau >= 0.0, jnp.mod(tau, safe_period), tau)
        tau = jnp.where(finite, wrapped, tau)
    # Up-ramp minus down-ramp: each clip is 0 before its ramp and 1 after it,
    # so one expression covers all five pieces, including tau < 0.
    up = jnp.clip(tau / rise, 0.0, 1.0)
    down = jnp.clip((tau - rise - width) / fall, 0.0, 1.0)
    return jnp.broadcast_to(offset + a * (up - down), out_shape)


def min_jerk_derivs(
    t: Any, start: Any, goal: Any, t0: Any, duration: Any
) -> tuple[jax.Array, jax.Array, jax.Array]:
    """Minimum-jerk (quintic) move from ``start`` to ``goal``: position, velocity, acceleration.

    With s = (t - t0) / duration clipped to [0, 1], the position is
    ``start + (goal - start)(10 s^3 - 15 s^4 + 6 s^5)``: zero velocity and
    acceleration at both ends, constant ``start`` before ``t0`` and ``goal``
    after ``t0 + duration``.

    Args:
      t: time, scalar or ``[T]``, s.
      start, goal: end positions (rad or m), broadcastable to ``P``.
      t0: start time, s.  duration: move time, s, > 0.

    Returns:
      ``(pos, vel, acc)``, each ``t.shape + P``, in units of the positions
      per s^0, s^1, s^2.
    """
    check_if_concrete(validate.positive, "duration", duration)
    return _min_jerk_derivs(t, start, goal, t0, duration)


@jax.jit
def _min_jerk_derivs(t, start, goal, t0, duration) -> tuple[jax.Array, jax.Array, jax.Array]:
    tb, (p0, p1, t0, dur), out_shape = _prep(t, start, goal, t0, duration)
    s = jnp.clip((tb - t0) / dur, 0.0, 1.0)
    d = p1 - p0
    # Clipping s also zeroes vel/acc outside the move, because both
    # polynomials below vanish at s = 0 and s = 1.
    pos = p0 + d * s**3 * (10.0 - 15.0 * s + 6.0 * s**2)
    vel = d / dur * 30.0 * s**2 * (1.0 - s) ** 2
    acc = d / dur**2 * 60.0 * s * (1.0 - s) * (1.0 - 2.0 * s)
    return tuple(jnp.broadcast_to(x, out_shape) for x in (pos, vel, acc))


def min_jerk(t: Any, start: Any, goal: Any, t0: Any, duration: Any) -> jax.Array:
    """Position of the minimum-jerk move; see ``min_jerk_derivs``.  Returns ``t.shape + P``."""
    return min_jerk_derivs(t, start, goal, t0, duration)[0]


def r1_derivs(
    t: Any, amplitude: Any = 0.4, duration: Any = 1.0
) -> tuple[jax.Array, jax.Array, jax.Array]:
    """The modal-beam tracking path r1 with its velocity and acceleration.

    Constant acceleration for the first half of ``duration``, constant
    deceleration for the second half, rest afterwards.  With the defaults
    (``amplitude = 0.4`` m, ``duration = 1`` s) this is exactly

        r1(t) = 0.8 t^2              for 0 <= t < 0.5
              = 0.4 - 0.8 (1 - t)^2  for 0.5 <= t < 1
              = 0.4                  for t >= 1,

    and r1(t) = 0 for t < 0 (at rest before the move).  Position and velocity
    are continuous; the acceleration jumps (±1.6 m/s^2 for the defaults).

    Returns:
      ``(pos, vel, acc)``, each ``t.shape + P``.
    """
    check_if_concrete(validate.positive, "duration", duration)
    return _r1_derivs(t, amplitude, duration)


@jax.jit
def _r1_derivs(t, amplitude, duration) -> tuple[jax.Array, jax.Array, jax.Array]:
    tb, (a, dur), out_shape = _prep(t, amplitude, duration)
    s = jnp.clip(tb / dur, 0.0, 1.0)
    first = s < 0.5
    inside = (tb >= 0.0) & (tb < dur)
    pos = jnp.where(first, 2.0 * a * s**2, a - 2.0 * a * (1.0 - s) ** 2)
    vel = jnp.where(first, 4.0 * a * s, 4.0 * a * (1.0 - s)) / dur
    acc = jnp.where(inside, jnp.where(first, 4.0 * a, -4.0 * a) / dur**2, 0.0)
    return tuple(jnp.broadcast_to(x, out_shape) for x in (pos, vel, acc))


def r1(t: Any, amplitude: Any = 0.4, duration: Any = 1.0) -> jax.Array:
    """Modal-beam tip tracking path (m); see ``r1_derivs``.  Returns ``t.shape + P``."""
    return r1_derivs(t, amplitude, duration)[0]


def sample(ref_fn: Callable[[jax.Array], jax.Array], dt: float, T: int, t0: float = 0.0) -> jax.Array:
    """Sample a reference onto the control grid ``t_n = t0 + n dt``, n = 0..T-1.

    Args:
      ref_fn: function of time ``[T] -> [T, ...]`` (any generator here with its
        parameters bound, a ``Reference``, or a shaped reference).
      dt: control period, s, > 0.  T: number of samples, >= 1.
      t0: time of the first sample, s.

    Returns:
      ``[T, ...]``.
    """
    check_if_concrete(validate.positive, "dt", dt)
    validate.integer("T", T, 1)
    return ref_fn(t0 + dt * jnp.arange(T, dtype=jnp.result_type(float)))


KINDS: dict[str, Callable[..., jax.Array]] = {
    "step": step,
    "trapezoid": trapezoid,
    "min_jerk": min_jerk,
    "r1": r1,
}


@struct.dataclass
class Reference:
    """A reference generator with bound parameters, as one pytree.

    ``kind`` (static, hashed) names a generator in ``KINDS``; ``params`` is a
    dict of its keyword arguments (arrays: vmap over them for a batch of
    references, differentiate through them for tuning).  ``shaper`` is an
    optional ``(amplitudes [k], times [k])`` pair (e.g. from
    ``flexjax.control.shaping``); when set, the reference is ``sum_i A_i f(t - t_i)``.

    Example::

        ref = Reference.make("trapezoid", amplitude=jnp.deg2rad(20.0),
                             rise=0.2, width=1.0, fall=0.2)
        r = ref.sample(0.002, 500)          # [500]
    """

    kind: str = struct.field(pytree_node=False)
    params: dict
    shaper: Any = None

    @classmethod
    def make(cls, kind: str, shaper: Any = None, **params: Any) -> "Reference":
        """Build a reference of generator ``kind`` (one of ``KINDS``) with ``params``."""
        validate.choice("kind", kind, tuple(KINDS))
        fn = KINDS[kind]
        try:
            fn(0.0, **params)  # fail now on missing/unknown/invalid params
        except TypeError as exc:
            raise ValueError(f"params: {sorted(params)} do not fit reference kind {kind!r}: {exc}") from exc
        params = {k: jnp.asarray(v, dtype=jnp.result_type(float)) for k, v in params.items()}
        return cls(kind=kind, params=params, shaper=shaper)

    def __call__(self, t: Any) -> jax.Array:
        """Evaluate at ``t`` (scalar or ``[T]``, s): ``t.shape + P``."""
        fn = KINDS[self.kind]
        if self.shaper is None:
            return fn(t, **self.params)
        amps, times = self.shaper
        t = jnp.asarray(t, dtype=jnp.result_type(float))
        vals = jax.vmap(lambda ti: fn(t - ti, **self.params))(jnp.asarray(times))
        return jnp.tensordot(jnp.asarray(amps), vals, axes=1)

    def with_shaper(self, shaper: Any) -> "Reference":
        """The same reference passed through an input shaper ``(amplitudes, times)``."""
        return self.replace(shaper=shaper)

    def sample(self, dt: float, T: int, t0: float = 0.0) -> jax.Array:
        """Values on the grid ``t0 + n dt``, n = 0..T-1: ``[T] + P``."""
        return sample(self, dt, T, t0)
