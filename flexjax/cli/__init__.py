"""flexjax.cli.main."""
