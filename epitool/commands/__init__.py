"""Subcommands of the ``epitool`` CLI, one module each (see :mod:`epitool.cli`)."""
