"""Access to the generated dsbeam_msgs modules by interface kind."""

import importlib


def module(kind):
    """Return ``dsbeam_msgs.<kind>`` for ``kind`` in msg, srv, action."""
    return importlib.import_module('dsbeam_msgs.' + kind)
