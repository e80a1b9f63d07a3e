"""One output transaction for every command: all outputs appear, or none changes.

A command registers each output up front (:meth:`Outputs.file`,
:meth:`Outputs.directory`), which checks it (not an input, not another output,
not a device node or other non-regular file) and returns a *staging* path next
to the target; the library writes there. :meth:`Outputs.commit` then checks
the staged files (no NaN or infinity in JSON, no ``inf``/``nan`` cell in CSV),
moves every old output aside, renames every staged file onto its target and
only then deletes the old ones; on any failure, exception or signal before
that point everything is undone and the old outputs are left as they were.

Staging names are short (``.STEM.XXXXXXXX.tmp.SUFFIX``, the stem cut to 24
characters), so a target with a legal 255-character name can still be staged.
"""

from __future__ import annotations

import contextlib
import json
import os
import re
import secrets
import shutil
import stat
from dataclasses import dataclass
from pathlib import Path

from ..data import non_finite_key, write_error
from ..errors import InputError
from . import signals

__all__ = ["Outputs", "OutputError", "staging_name", "check_finite_json"]


class OutputError(InputError):
    """An output that cannot or must not be written (alias, device node, non-finite value)."""


def staging_name(target: Path, kind: str = "tmp") -> str:
    """A short hidden sibling name for ``target`` keeping its suffix (the format).

    Parameters
    ----------
    target : Path
        The output.
    kind : str
        ``tmp`` (staged new content) or ``old`` (the previous content, moved aside).

    Returns
    -------
    str
    """
    suffix = target.suffix if 0 < len(target.suffix) <= 12 else ""
    stem = target.name[:len(target.name) - len(suffix)] if suffix else target.name
    return f".{stem[:24]}.{secrets.token_hex(4)}.{kind}{suffix}"


def _identity(path: Path):
    try:
        st = os.stat(path)
    except OSError:
        return None
    return st.st_dev, st.st_ino


_NON_FINITE_CELL = re.compile(r"(?:^|,)\s*[-+]?(?:inf|infinity|nan)\s*(?=,|$)", re.I | re.M)


def check_finite_json(value, where: str) -> None:
    """Raise :class:`OutputError` if a JSON document holds NaN or ±infinity.

    Parameters
    ----------
    value : object
        Parsed JSON (dicts, lists, numbers, ...).
    where : str
        The file, for the message.

    Raises
    ------
    OutputError
        One line naming the file and the key path of the first non-finite number.
    """
    key = non_finite_key(value)
    if key is not None:
        raise OutputError(f"{where}: refusing to write a non-finite value at {key}")


def _check_staged(staged: Path, target: Path) -> None:
    suffix = target.suffix.lower()
    if suffix not in (".json", ".csv"):
        return
    try:
        text = staged.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError):
        return
    if suffix == ".json":
        try:
            check_finite_json(json.loads(text), str(target))
        except json.JSONDecodeError:
            return
    elif _NON_FINITE_CELL.search("\n".join(line for line in text.splitlines()
                                          if not line.startswith("#"))):
        raise OutputError(f"{target}: refusing to write a non-finite (inf/nan) value")


@dataclass
class _Output:
    target: Path
    option: str
    staged: Path
    is_directory: bool


class Outputs:
    """The outputs of one command, staged and committed together.

    Use as a context manager: leaving the block by an exception (including
    KeyboardInterrupt) rolls back; :meth:`commit` must be called explicitly at
    the end of the block.

    Parameters
    ----------
    inputs : dict of str to path-like, optional
        Files the command reads, by option (``{"--input": "log.csv"}``; a value may
        be a list or None); an output aliasing one of them is refused. More with
        :meth:`add_input`.

    Attributes
    ----------
    committed : bool
        True once :meth:`commit` succeeded.
    """

    def __init__(self, inputs: dict | None = None):
        self.committed = False
        self._outputs: list[_Output] = []
        self._created_dirs: list[Path] = []
        self._input_ids: list = []
        for option, paths in (inputs or {}).items():
            self.add_input(option, paths)

    def add_input(self, option: str, paths) -> None:
        """Declare input file(s) no output may alias.

        Parameters
        ----------
        option : str
            The option naming them (for the message).
        paths : path-like, or a list of them, or None
        """
        if paths is None:
            return
        for path in [paths] if isinstance(paths, (str, os.PathLike)) else paths:
            self._input_ids.append((option, Path(path), Path(os.path.realpath(path)),
                                    _identity(Path(path))))

    # ------------------------------------------------------------------ registration

    def check_not_input(self, target, option: str) -> Path:
        """Refuse a path that is one of the inputs (same resolved path or same inode).

        Used for every registered output, and by a command for a file it writes outside
        the transaction (``bench``'s checkpoint).

        Parameters
        ----------
        target : path-like
            The path the command will write.
        option : str
            The option naming it (for the message).

        Returns
        -------
        Path
            The resolved path.

        Raises
        ------
        OutputError
            One line naming both options.
        """
        resolved = Path(os.path.realpath(target))
        identity = _identity(resolved)
        for in_option, given, in_resolved, in_identity in self._input_ids:
            if resolved == in_resolved or (identity is not None and identity == in_identity):
                # A positional input (LOG.csv) is named as a file, not as an option.
                label = (f"{in_option} {given}" if in_option.startswith("-")
                         else f"the input file {given}")
                raise OutputError(f"{option} {target}: is also an input ({label});"
                                  " choose another output path")
        return resolved

    def _check_target(self, target: Path, option: str, directory: bool) -> Path:
        resolved = self.check_not_input(target, option)
        identity = _identity(resolved)
        for other in self._outputs:
            same = (resolved == other.target
                    or (identity is not None and identity == _identity(other.target)))
            if same and not (directory and other.is_directory):
                raise OutputError(f"{option} {target}: also given as {other.option}; "
                                  "each output needs its own path")
        if os.path.lexists(resolved):
            mode = os.stat(resolved).st_mode if os.path.exists(resolved) else 0
            if directory and not stat.S_ISDIR(mode):
                raise OutputError(f"{option} {target}: exists and is not a directory")
            if not directory and not stat.S_ISREG(mode):
                raise OutputError(f"{option} {target}: exists and is not a regular file "
                                  "(refusing to replace it)")
        return resolved

    def _parent(self, resolved: Path, option: str) -> None:
        missing = []
        parent = resolved.parent
        while not parent.exists():
            missing.append(parent)
            parent = parent.parent
        if not parent.is_dir():
            raise OutputError(f"cannot write {resolved}: {parent} is not a directory")
        for directory in reversed(missing):
            try:
                directory.mkdir()
            except OSError as err:
                raise write_error(err) from None
            self._created_dirs.append(directory)

    def file(self, target, option: str = "--out") -> Path:
        """Register an output file; returns where to write it (commit moves it to ``target``).

        Parameters
        ----------
        target : path-like
        option : str
            The option naming it (for messages).

        Returns
        -------
        Path
            The staging path (same directory and suffix as ``target``).
        """
        target = Path(target)
        resolved = self._check_target(target, option, directory=False)
        self._parent(resolved, option)
        staged = resolved.parent / staging_name(resolved)
        self._outputs.append(_Output(resolved, option, staged, False))
        return staged

    def figure(self, target, option: str = "--plot") -> Path:
        """Register a figure file: :meth:`file` once its suffix is a figure format.

        Parameters
        ----------
        target : path-like
        option : str
            The option naming it (for messages).

        Returns
        -------
        Path
            The staging path (same suffix, so the format follows it).

        Raises
        ------
        InputError
            A suffix that is not one of :data:`~sma_casadi.graphics.FIGURE_FORMATS`.
        """
        from ..graphics import figure_format

        staged = self.file(target, option)     # its own errors first (an input, --out, ...)
        figure_format(target, option)
        return staged

    def directory(self, target, option: str) -> Path:
        """Register an output directory; returns an empty staging directory to write into.

        At commit, each file written there replaces the file of the same name in
        ``target`` (created if needed); the other files of ``target`` are kept.
        The same directory registered twice is staged once.

        Parameters
        ----------
        target : path-like
        option : str

        Returns
        -------
        Path

        Raises
        ------
        OutputError
            If ``target`` is also another option's output, exists and is not a
            directory, or its parent is not a directory.
        InputError
            If the staging directory cannot be created
            (:func:`~sma_casadi.data.write_error`).
        """
        target = Path(target)
        resolved = self._check_target(target, option, directory=True)
        for other in self._outputs:
            if other.is_directory and other.target == resolved:
                return other.staged
        self._parent(resolved, option)
        staged = resolved.parent / staging_name(resolved)
        try:
            staged.mkdir()
        except OSError as err:
            raise write_error(err) from None
        self._outputs.append(_Output(resolved, option, staged, True))
        return staged

    def target(self, staged) -> Path:
        """The target of a staging path (or of a file inside a staged directory).

        Parameters
        ----------
        staged : path-like

        Returns
        -------
        Path
        """
        staged = Path(staged)
        for out in self._outputs:
            if staged == out.staged:
                return out.target
            if out.is_directory and staged.parent == out.staged:
                return out.target / staged.name
        return staged

    # ------------------------------------------------------------------ commit / rollback

    def _pairs(self):
        pairs = []
        for out in self._outputs:
            if not out.is_directory:
                if not out.staged.exists():
                    raise OutputError(f"{out.option} {out.target}: was not written")
                pairs.append((out.staged, out.target))
                continue
            for entry in sorted(out.staged.iterdir()):
                if entry.is_dir():
                    raise OutputError(f"{out.option} {out.target}: nested directory "
                                      f"{entry.name} not supported")
                pairs.append((entry, out.target / entry.name))
        return pairs

    def commit(self, only=None) -> None:
        """Check every staged file, then move all of them onto their targets at once.

        Parameters
        ----------
        only : iterable of path-like, optional
            Commit only these staging paths (from :meth:`file`/:meth:`directory`);
            the other outputs are discarded and their targets left as they were.

        Raises
        ------
        OutputError
            A staged file holds a non-finite number, or was not written.
        InputError
            The file system refused a rename (nothing changed).
        KeyboardInterrupt
            A signal arrived before or during the commit (nothing changed), also
            one whose exception was lost on the way
            (:func:`~sma_casadi.cli.signals.interrupt_received`).
        """
        signum = signals.interrupt_received()
        if signum is not None:   # a signal whose exception a C extension swallowed
            raise signals.interruption(signum)
        if only is not None:
            keep = {Path(p) for p in only}
            dropped = [o for o in self._outputs if o.staged not in keep]
            self._outputs = [o for o in self._outputs if o.staged in keep]
            for out in dropped:
                if out.is_directory:
                    shutil.rmtree(out.staged, ignore_errors=True)
                else:
                    with contextlib.suppress(OSError):
                        os.unlink(out.staged)
        pairs = self._pairs()
        for staged, target in pairs:
            _check_staged(staged, target)
        done, moved_aside, made = [], [], []
        with signals.deferred():
            try:
                for out in self._outputs:
                    if out.is_directory and not out.target.is_dir():
                        out.target.mkdir()
                        made.append(out.target)
                for staged, target in pairs:
                    try:
                        if os.path.lexists(target):
                            if not target.is_file():
                                raise OutputError(f"{target}: exists and is not a regular file")
                            old = target.parent / staging_name(target, "old")
                            os.rename(target, old)
                            moved_aside.append((old, target))
                        os.rename(staged, target)
                    except OSError as err:   # name the output, not its staging file
                        raise OSError(err.errno, err.strerror, str(target)) from None
                    done.append(target)
                signals.check()   # an interrupt during the commit undoes it
            except BaseException as err:
                for target in reversed(done):
                    with contextlib.suppress(OSError):
                        os.unlink(target)
                for old, target in reversed(moved_aside):
                    with contextlib.suppress(OSError):
                        os.rename(old, target)
                for directory in reversed(made):
                    with contextlib.suppress(OSError):
                        directory.rmdir()
                if isinstance(err, OSError):
                    raise write_error(err) from None
                raise
        for old, _ in moved_aside:
            with contextlib.suppress(OSError):
                os.unlink(old)
        for out in self._outputs:
            if out.is_directory:
                shutil.rmtree(out.staged, ignore_errors=True)
        self.committed = True

    def rollback(self) -> None:
        """Delete everything staged and the directories created for it (targets untouched)."""
        with signals.deferred():
            for out in self._outputs:
                if out.is_directory:
                    shutil.rmtree(out.staged, ignore_errors=True)
                else:
                    with contextlib.suppress(OSError):
                        os.unlink(out.staged)
            for directory in reversed(self._created_dirs):
                with contextlib.suppress(OSError):
                    directory.rmdir()

    def __enter__(self) -> Outputs:
        return self

    def __exit__(self, exc_type, exc, tb) -> bool:
        if not self.committed:
            self.rollback()
        if isinstance(exc, OSError) and exc.filename is not None:
            target = self._target_of_temporary(Path(exc.filename))
            if target is not None:
                raise write_error(OSError(exc.errno, exc.strerror, str(target))) from None
        return False

    def _target_of_temporary(self, path: Path):
        """The target whose staging (or a writer's own temporary next to it) is ``path``."""
        for out in self._outputs:
            if out.is_directory and (path == out.staged or out.staged in path.parents):
                return out.target
            if path.parent == out.staged.parent and out.staged.name in path.name:
                return out.target
            if path == out.target or path in out.target.parents:
                return out.target
        return None
