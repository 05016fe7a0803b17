"""Messages: the route table from a message type to its decoder, converter and source key."""

from biomech_ekf.msgs.routes import Route, route

__all__ = ["Route", "route"]
