"""The presets' MJCF files in ``assets/``, each at its stable physics step.

    python -m flexjax.model.assets assets/
"""

from __future__ import annotations

import pathlib

from flexjax._util.io import write_text
from flexjax.model.mjcf import build_xml
from flexjax.model.params import PRESETS
from flexjax.model.timestep import choose_timestep


def preset_xml(name: str) -> str:
    """MJCF text of preset ``name`` at the physics step :func:`choose_timestep` picks for it."""
    spec, params = PRESETS[name]()
    return build_xml(spec, params, choose_timestep(spec, params).physics_dt)


def write_preset_assets(folder) -> list:
    """Write ``<preset>.xml`` for every preset into ``folder`` (used to refresh assets/)."""
    return [write_text(pathlib.Path(folder) / f"{name}.xml", preset_xml(name)) for name in PRESETS]


if __name__ == "__main__":
    import sys

    for p in write_preset_assets(sys.argv[1] if len(sys.argv) > 1 else "assets"):
        print(p)
