"""Static description of a flexible arm: what is hashed, never traced.

An :class:`ArmSpec` fixes the *structure* of the model (how many links, how
each rod is cut into rigid segments, which joints sit at each link root,
whether the drives are compliant). Everything numeric that a user may vary per
env or differentiate lives in :class:`flexjax.model.params.ArmParams`.

Discretisation (see DESIGN.md, "how the rod is cut"): a link of length L with
``n`` segments has ``n`` elastic joints at the midpoints of ``n`` equal pieces
of length l = L/n, i.e. at x = (k + 1/2) l. Between them sit ``n - 1`` rigid
bodies of length l, plus a half-length rigid stub at the root (which carries the
link's drive joints) and one at the tip. Each elastic joint gets the bending
stiffness E·I/l. This lumped-spring layout converges to second order in 1/n.
``spring_layout="fitted"`` moves the springs and scales their stiffness by a
fitted table (:mod:`flexjax.model.spring_layout`): same bodies and joints, so the
same cost per step, but 4 segments match three bending modes within 0.7 %; the
presets use it with 4 segments per link (``ArmSpec``'s own defaults stay uniform).
"""

from __future__ import annotations

import dataclasses

from flexjax._util import validate
from flexjax.model.spring_layout import spring_layout

JOINT_TYPES = ("hinge2", "hinge3", "ball")
AXES = ("x", "y", "z")
SECTIONS = ("round", "rect")


@dataclasses.dataclass(frozen=True)
class ArmSpec:
    """Structure of a serial flexible arm.

    Attributes:
      name: label used in file names and plots.
      segments: number of segments per link, one int per link (>= 1).
      joint_axes: for each link, the axes (``'x'|'y'|'z'`` in the link's root
        frame) of the actuated joints at its root, applied in order. The links
        are built along +z. Sasaki's arm: ``(('z', 'x'), ('x',))`` = yaw and
        pitch at the shoulder, pitch at the elbow.
      joint_type: elastic joint between segments: ``'hinge2'`` (two bending
        hinges), ``'hinge3'`` (+ torsion) or ``'ball'`` (one isotropic spring).
      drive_compliance: model each drive as motor-side hinge (rotor inertia,
        damping, actuator) in series with a torsion spring to the link side.
      control_dt: control / sampling period in s (the paper: 0.002).
      physics_dt: physics step in s; ``None`` chooses it from the model's
        highest modal frequency (see :mod:`flexjax.model.timestep`).
      clamped: build one link rigidly clamped at its root (no actuated
        joints); used to validate the segment model against beam theory.
      spring_layout: where the elastic joints sit and how stiff each is:
        ``'uniform'`` (midpoints of equal pieces, E I / l) or ``'fitted'``
        (positions and stiffness factors fitted to three bending modes;
        1-8 segments per link). See :mod:`flexjax.model.spring_layout`.
      sections: cross-section shape per link, ``'round'`` (size = diameter)
        or ``'rect'`` (size = [width along x, width along y]).
    """

    name: str = "arm"
    segments: tuple[int, ...] = (5, 5)
    joint_axes: tuple[tuple[str, ...], ...] = (("z", "x"), ("x",))
    joint_type: str = "hinge2"
    drive_compliance: bool = True
    control_dt: float = 0.002
    physics_dt: float | None = None
    clamped: bool = False
    sections: tuple[str, ...] | None = None
    spring_layout: str = "uniform"

    def __post_init__(self):
        if self.sections is None:
            object.__setattr__(self, "sections", ("round",) * len(self.segments))
        if not isinstance(self.segments, tuple) or not self.segments:
            raise ValueError(f"segments: expected a non-empty tuple of ints, got {self.segments!r}")
        for i, n in enumerate(self.segments):
            validate.integer(f"segments[{i}]", n, 1, 64)
        validate.choice("joint_type", self.joint_type, JOINT_TYPES)
        for n in self.segments:
            spring_layout(self.spring_layout, n)  # raises a ValueError naming the field and range
        if len(self.sections) != len(self.segments):
            raise ValueError(f"sections: need one per link ({len(self.segments)}), got {self.sections!r}")
        for i, s in enumerate(self.sections):
            validate.choice(f"sections[{i}]", s, SECTIONS)
        if self.clamped:
            if len(self.segments) != 1:
                raise ValueError(f"clamped: only a single link can be clamped, got {len(self.segments)} links")
        elif len(self.joint_axes) != len(self.segments):
            raise ValueError(
                f"joint_axes: need one tuple of axes per link ({len(self.segments)}), got {self.joint_axes!r}"
            )
        for i, axes in enumerate(self.joint_axes if not self.clamped else ()):
            if not axes:
                raise ValueError(f"joint_axes[{i}]: each link root needs at least one joint")
            for a in axes:
                validate.choice(f"joint_axes[{i}]", a, AXES)
        validate.in_range("control_dt", self.control_dt, 1e-5, 0.1)
        if self.physics_dt is not None:
            validate.in_range("physics_dt", self.physics_dt, 1e-7, self.control_dt)

    @property
    def n_links(self) -> int:
        return len(self.segments)

    @property
    def n_joints(self) -> int:
        """Number of actuated joints."""
        return 0 if self.clamped else sum(len(a) for a in self.joint_axes)

    @property
    def n_strain(self) -> int:
        """Strain channels: two bending directions per link."""
        return 2 * self.n_links

    def joint_link(self) -> tuple[int, ...]:
        """Index of the link whose root carries each actuated joint."""
        return tuple(i for i, axes in enumerate(self.joint_axes) for _ in axes) if not self.clamped else ()

    def replace(self, **changes) -> "ArmSpec":
        return dataclasses.replace(self, **changes)
