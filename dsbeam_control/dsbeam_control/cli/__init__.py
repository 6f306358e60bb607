"""The ``dsbeam`` command line."""
