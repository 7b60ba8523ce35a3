"""Errors that are the user's to fix: shown as one clear line, never a traceback."""


class InputError(ValueError):
    """Bad input (a path, a file, an argument): the message says what and where."""
