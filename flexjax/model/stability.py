"""The physics step's stability margin: its default and the largest a user may force (jax-free,
so configs validate it without importing the model)."""

# omega_max dt <= 2 margin chooses the step (flexjax.model.timestep.choose_timestep)
DEFAULT_MARGIN = 0.5
# a step is refused above omega_max dt = 2 MAX_FORCED_FRACTION
MAX_FORCED_FRACTION = 0.9
