"""flexjax.rl."""
