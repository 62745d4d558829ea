"""Subcommands of the ``gmmkvs`` CLI, one module each (see :mod:`gmmkvs_ros.cli`)."""
