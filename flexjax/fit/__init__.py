"""flexjax.fit."""
