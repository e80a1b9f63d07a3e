"""Thin CLI subcommands of the core package (each: ``configure(parser)``, ``run(args)``)."""
