"""Former home of the core subcommands; they now live in :mod:`sma_casadi.cli`."""
