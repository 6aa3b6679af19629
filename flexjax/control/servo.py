"""PI / PID joint servo with velocity feedback, anti-windup and torque limits.

Per joint j (all vectors [nj]), with e = r - q:

    v   = Kp e + z - Kd qd           (derivative on measurement: no kick on steps)
    u   = clip(v, -u_max, u_max)     (torque limit, N·m)
    z+  = z + dt (Ki e + aw)         (integral action z, N·m; forward Euler)

Anti-windup term ``aw``:
  * "none":     aw = 0;
  * "clamp":    conditional integration — the integrator is frozen
                (aw = -Ki e) while the output saturates and Ki e pushes further
                into saturation;
  * "backcalc": back-calculation aw = Kaw (u - v), Kaw [1/s] (tracking gain;
                1/Kaw is the tracking time constant, typically ~sqrt(Ti Td)).

The control period ``dt`` is static config; gains are differentiable cparams.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
from flax import struct

from flexjax._util.validate import is_concrete
from flexjax.control.base import Controller, select

__all__ = ["ServoConfig", "ServoParams", "servo_params", "pid_servo"]

ANTIWINDUP = ("none", "clamp", "backcalc")


@dataclasses.dataclass(frozen=True)
class ServoConfig:
    """Static servo configuration.

    Attributes:
      dt: control period [s] (> 0).
      n_joints: number of servoed joints (>= 1).
      antiwindup: "none", "clamp" or "backcalc".
      q_key, qd_key: observation keys of joint angles [rad] and rates [rad/s].
      joint_index: entries of y[q_key]/y[qd_key] to servo (None: all, which
        must then have length n_joints).
    """

    dt: float = 0.002
    n_joints: int = 1
    antiwindup: str = "backcalc"
    q_key: str = "q"
    qd_key: str = "qd"
    joint_index: tuple[int, ...] | None = None

    def __post_init__(self):
        from flexjax._util.validate import choice, integer, positive

        positive("dt", self.dt)
        integer("n_joints", self.n_joints, 1)
        choice("antiwindup", self.antiwindup, ANTIWINDUP)
        if self.joint_index is not None:
            if len(self.joint_index) != self.n_joints:
                raise ValueError(
                    f"joint_index: expected {self.n_joints} entries, got {self.joint_index!r}"
                )
            for i in self.joint_index:
                integer("joint_index entry", i, 0)


@struct.dataclass
class ServoParams:
    """Servo gains, each [nj] (or scalar, broadcast).

    Attributes:
      kp: proportional gain [N·m/rad]. ki: integral gain [N·m/(rad·s)].
      kd: rate (velocity feedback) gain [N·m·s/rad]. u_max: torque limit [N·m]
      (inf: none). kaw: back-calculation gain [1/s] (used by "backcalc" only).
    """

    kp: jax.Array
    ki: jax.Array
    kd: jax.Array
    u_max: jax.Array
    kaw: jax.Array


def servo_params(kp, ki=0.0, kd=0.0, u_max=None, kaw=None) -> ServoParams:
    """Build :class:`ServoParams`, checking concrete values.

    u_max None means no limit (inf). kaw None defaults to ki / kp = 1/Ti
    (tracking time constant equal to the integral time, the usual PI choice;
    0 where kp = 0).
    """
    from flexjax._util.validate import nonnegative, positive

    kp, ki, kd = (jnp.asarray(v) for v in (kp, ki, kd))
    dtype = jnp.result_type(kp, ki, kd, float)
    kp, ki, kd = (v.astype(dtype) for v in (kp, ki, kd))
    if is_concrete(kp, ki, kd):
        nonnegative("kp", kp)
        nonnegative("ki", ki)
        nonnegative("kd", kd)
    if u_max is None:
        u_max = jnp.full(jnp.shape(kp), jnp.inf, kp.dtype)
    else:
        u_max = jnp.asarray(u_max, dtype=kp.dtype)
        if is_concrete(u_max):
            positive("u_max", u_max)
    if kaw is None:
        kaw = jnp.where(kp > 0, ki / jnp.where(kp > 0, kp, 1.0), 0.0)
    else:
        kaw = jnp.asarray(kaw, dtype=kp.dtype)
        if is_concrete(kaw):
            nonnegative("kaw", kaw)
    return ServoParams(kp=kp, ki=ki, kd=kd, u_max=u_max, kaw=kaw)


def pid_servo(config: ServoConfig) -> Controller:
    """PI/PID joint angle servo with velocity feedback as a :class:`Controller`.

    cparams: :class:`ServoParams`; cstate: integral action z [nj] (N·m).
    ``ref``: joint angle targets r [nj] (rad), or None for 0.
    Output: joint torques u [nj] (N·m), |u| <= u_max.
    """
    cfg = config
    nj = cfg.n_joints

    def init(cparams):
        dtype = jnp.result_type(cparams.kp, cparams.ki, cparams.kd, cparams.u_max, cparams.kaw, float)
        return jnp.zeros((nj,), dtype)

    def apply(cparams, z, y, ref):
        q = select(y, cfg.q_key, cfg.joint_index)
        qd = select(y, cfg.qd_key, cfg.joint_index)
        r = jnp.zeros_like(q) if ref is None else jnp.broadcast_to(jnp.asarray(ref), q.shape)
        p = cparams
        e = r - q
        v = p.kp * e + z - p.kd * qd
        u = jnp.clip(v, -p.u_max, p.u_max)
        drive = p.ki * e
        if cfg.antiwindup == "none":
            dz = drive
        elif cfg.antiwindup == "clamp":
            saturated = jnp.abs(v) > p.u_max
            winding = saturated & (jnp.sign(drive) == jnp.sign(v))
            dz = jnp.where(winding, 0.0, drive)
        else:
            dz = drive + p.kaw * (u - v)
        # keep the carry dtype fixed (lax.scan), whatever the observation dtype
        return u, (z + cfg.dt * dz).astype(z.dtype)

    return Controller(init, apply)
