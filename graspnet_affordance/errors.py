"""Errors that are the user's to fix: the CLI prints their one-line message, no traceback."""


class UserError(Exception):
    """Bad input or configuration; the message says what and where."""
