"""flexjax.bench.bench."""
