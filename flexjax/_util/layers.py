"""The package's layers, in one place: each subpackage imports only subpackages of a lower layer
(and itself). ``fit`` and ``rl`` are side by side: neither imports the other.
``tests/test_layers.py`` walks every import of the package and holds it to this table."""

LAYERS = {
    "_util": 0,   # io, validation, precision, XLA options, the mjx import, device parallelism
    "model": 1,   # spec, presets and params, layouts, MJCF, modal analysis and the stable step
    "plants": 2,  # init / step / observe plants and the rollout
    "control": 3, # controllers, references, shapers, feed-forward, the closed loop
    "viz": 4,     # plots and rendering (training and tuning write their plots with it)
    "fit": 5,     # gradients, the optimiser loop, tuning and identification problems
    "rl": 5,      # envs, agents, training, evaluation, export
    "bench": 6,   # benchmarks
    "cli": 7,     # the flexjax command
    "experiments": 8,  # the experiments `flexjax experiment` runs (they format tables with cli's registry)
}
