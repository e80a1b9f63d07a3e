"""The exception every user-input problem raises: the CLI prints it as one line, exit 2."""

__all__ = ["InputError", "one_line"]


class InputError(ValueError):
    """Bad user input (file, option or parameter); ``str(err)`` is one line."""


def one_line(err: BaseException) -> str:
    """An exception as one line, ``Type: message`` (whitespace folded; ``Type`` alone when
    the message is empty), for the one-line error of a failing plug-in or task.

    Parameters
    ----------
    err : BaseException
        The exception.

    Returns
    -------
    str

    Examples
    --------
    >>> one_line(ValueError("bad   value"))
    'ValueError: bad value'
    """
    text = " ".join(str(err).split())
    return f"{type(err).__name__}: {text}" if text else type(err).__name__
