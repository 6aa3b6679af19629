"""cli: the ``flexjax`` command (:mod:`flexjax.cli.main`) and its subcommands."""
