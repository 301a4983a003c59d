"""One module per ``safefilter`` subcommand family; each registers itself with :func:`safefilter.cli.register_subcommand`."""
