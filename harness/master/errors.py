"""Errors a user can act on: the message names what was wrong and where."""


class UserError(Exception):
    """Bad input (file, component, connector, parameter or time named in the message)."""
