"""The ``lapjax`` subcommands (one module each), called by :mod:`lapjax.cli`."""
