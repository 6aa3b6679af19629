"""Subcommands of the ``flexjax`` CLI, one module each (see :mod:`flexjax.cli.main`)."""
