"""flexjax.viz."""
