"""flexjax.cli."""
