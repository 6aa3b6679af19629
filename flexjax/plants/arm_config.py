"""The two-link arm's settings in one config type, composed by the env, training, benchmark and
simulation configs; the CLI derives its arm flags from these fields (:mod:`flexjax.cli.config_args`).

Importing this module needs no JAX: configs validate at the command line before anything compiles.
"""

from __future__ import annotations

import dataclasses
from typing import Any, Mapping

from flexjax._util import validate
from flexjax.model.spec import JOINT_TYPES
from flexjax.model.spring_layout import SPRING_LAYOUTS, spring_layout
from flexjax.model.stability import DEFAULT_MARGIN, MAX_FORCED_FRACTION
from flexjax.plants import DYNAMICS, SMALL_SUMS, dynamics_for


def _field(default, help: str, **meta):
    return dataclasses.field(default=default, metadata=dict(help=help, **meta))


@dataclasses.dataclass(frozen=True)
class ArmConfig:
    """The ``sasaki_two_link`` arm as a plant: its segment model and how it is stepped."""

    segments: int = _field(4, "rigid segments per link (fitted springs: 1-8)", low=1, high=64)
    spring_layout: str = _field("fitted", "where the elastic joints sit (fitted: three bending modes within "
                                "0.7%% from 4 segments; uniform: equal pieces, 11 segments for 1%%)",
                                choices=SPRING_LAYOUTS)
    joint_type: str = _field("hinge2", "elastic joint between segments", choices=JOINT_TYPES)
    calibrated: bool = _field(False, "drive springs and dampers identified against the published (upright) "
                              "modes instead of the source's 23 N m/rad")
    dynamics: str = _field("auto", "how the arm is stepped: auto (the chain step wherever it models the arm, "
                           "else mjx.step), mjx, or chain (flexjax's articulated-body step; same physics)",
                           choices=DYNAMICS)
    chain_sums: str = _field("reduce", "how the chain step writes its 3- and 6-term sums (unrolled: all "
                             "elementwise, for GPU fusion)", choices=SMALL_SUMS)
    margin: float = _field(DEFAULT_MARGIN, f"physics-step margin, omega_max dt <= 2 margin, in (0, "
                           f"{MAX_FORCED_FRACTION}] (larger: fewer substeps)", low=0.0, high=MAX_FORCED_FRACTION,
                           low_open=True)

    def __post_init__(self):
        validate.integer("segments", self.segments, 1, 64)
        spring_layout(self.spring_layout, self.segments)  # ValueError naming the field and range
        validate.choice("joint_type", self.joint_type, JOINT_TYPES)
        validate.boolean("calibrated", self.calibrated)
        validate.choice("dynamics", self.dynamics, DYNAMICS)
        validate.choice("chain_sums", self.chain_sums, SMALL_SUMS)
        validate.in_range("margin", self.margin, 0.0, MAX_FORCED_FRACTION, lo_open=True)

    def spec_params(self):
        """``(ArmSpec, ArmParams)`` of the preset with these settings."""
        from flexjax.model.params import sasaki_two_link

        return sasaki_two_link(segments=self.segments, joint_type=self.joint_type, calibrated=self.calibrated,
                               spring_layout=self.spring_layout)

    def plant(self, action_mode: str = "target", spec_params=None):
        """The :class:`~flexjax.plants.mjx_arm.ArmPlant` (``spec_params``: another spec and params
        to build it from, e.g. a modified preset)."""
        from flexjax.plants.mjx_arm import ArmPlant

        spec, params = self.spec_params() if spec_params is None else spec_params
        return ArmPlant(spec, params, action_mode=action_mode, margin=self.margin, dynamics=self.dynamics,
                        chain_sums=self.chain_sums)

    @property
    def runs_mjx(self) -> bool:
        """Whether the arm steps through MJX (then XLA:CPU's fusion must stay off); decided from
        the settings alone, without starting a JAX backend."""
        return dynamics_for(self.dynamics, self.joint_type) == "mjx"

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> "ArmConfig":
        """From a dict of field names (``-`` accepted for ``_``); an unknown key is an error naming it."""
        known = {f.name for f in dataclasses.fields(cls)}
        kw = {}
        for k, v in d.items():
            name = k.replace("-", "_")
            if name not in known:
                raise ValueError(f"arm.{k}: unknown setting (known: {', '.join(sorted(known))})")
            kw[name] = v
        return cls(**kw)


__all__ = ["ArmConfig"]
