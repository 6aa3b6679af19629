"""Plants: every plant implements the same pure ``init / step / observe`` API.

See :mod:`flexjax.plants.base` for the protocol.
"""

# how :class:`flexjax.plants.mjx_arm.ArmPlant` may step the arm; here, not in mjx_arm, so that the
# CLI's parsers offer the same choices without importing the plant (and flax) at start-up
DYNAMICS = ("auto", "mjx", "chain", "fused")
