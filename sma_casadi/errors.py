"""The exception every user-input problem raises: the CLI prints it as one line, exit 2."""

__all__ = ["InputError"]


class InputError(ValueError):
    """Bad user input (file, option or parameter); ``str(err)`` is one line."""
