"""CLI subcommands (one module each); see :mod:`neckjax.cli.main`."""
