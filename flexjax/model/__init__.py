"""flexjax.model."""
