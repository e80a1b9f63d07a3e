"""The exception every user-input problem raises (the CLI prints it as one line, exit 2),
and the warning of input that is read only in part."""

import difflib

__all__ = ["InputError", "ColumnWarning", "one_line", "did_you_mean"]


class InputError(ValueError):
    """Bad user input (file, option or parameter); ``str(err)`` is one line."""


class ColumnWarning(UserWarning):
    """A log has columns outside the data contract (often a typo), which are not read."""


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


def did_you_mean(name: str, choices) -> str:
    """`` (did you mean X?)`` for the choice closest to a misspelled name, else ``""``.

    Parameters
    ----------
    name : str
        The unknown name (``postion_mm``).
    choices : sequence of str
        The names it should have been one of.

    Returns
    -------
    str
        To append to the name in a message.

    Examples
    --------
    >>> did_you_mean("postion_mm", ["time_s", "position_mm"])
    ' (did you mean position_mm?)'
    """
    close = difflib.get_close_matches(str(name), list(choices), n=1, cutoff=0.75)
    return f" (did you mean {close[0]}?)" if close else ""
