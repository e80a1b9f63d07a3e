"""Interruption: Ctrl-C and SIGTERM become exceptions at any moment, even during a compile.

:func:`handling` installs handlers for SIGINT (raises :class:`KeyboardInterrupt`)
and SIGTERM/SIGHUP (raise :class:`Terminated`), so that the output transaction
rolls back and the CLI exits 130 / 143 / 129. :func:`deferred` holds both back while the
transaction commits (the commit is then undone before the exception is raised).

CasADi compiles generated C through ``system()``, which ignores SIGINT in the
caller while the compiler runs: a Ctrl-C then kills only the compiler, Python
never sees it, and a caller that falls back to an uncompiled function on any
compile error carries on. :func:`handling` therefore also keeps a *canary*, a
``cat`` child in the same process group waiting on a pipe: a group signal
(Ctrl-C at a terminal, ``timeout -s INT``) kills it too, and a watcher thread
re-delivers the signal to the main thread as soon as it runs Python code again.
"""

from __future__ import annotations

import _thread
import contextlib
import shutil
import signal
import subprocess
import threading

__all__ = ["Terminated", "HANDLED", "handling", "deferred", "check"]


class Terminated(KeyboardInterrupt):
    """SIGTERM or SIGHUP received (the CLI exits 128 + signal, after rolling back).

    Parameters
    ----------
    signum : int
        The signal.
    """

    def __init__(self, signum: int = signal.SIGTERM):
        super().__init__(signum)
        self.signum = int(signum)


#: Signals turned into exceptions: SIGINT → KeyboardInterrupt, the others → Terminated.
HANDLED = (signal.SIGINT, signal.SIGTERM, signal.SIGHUP)


class _State:
    depth = 0            # > 0: inside deferred()
    pending = None       # signal number held back by deferred()
    raised = False       # one exception per run: later signals are ignored


def _exception(signum):
    return KeyboardInterrupt() if signum == signal.SIGINT else Terminated(signum)


def _handler(signum, frame):
    if _State.raised:
        return
    if _State.depth:
        _State.pending = _State.pending or signum
        return
    _State.raised = True
    raise _exception(signum)


def check() -> None:
    """Raise the signal :func:`deferred` held back, if any (and forget it).

    Raises
    ------
    KeyboardInterrupt or Terminated
    """
    signum, _State.pending = _State.pending, None
    if signum is not None and not _State.raised:
        _State.raised = True
        raise _exception(signum)


@contextlib.contextmanager
def deferred():
    """Hold SIGINT/SIGTERM back inside the block; :func:`check` raises them afterwards."""
    _State.depth += 1
    try:
        yield
    finally:
        _State.depth -= 1


def _watch(canary: subprocess.Popen, stopping: threading.Event) -> None:
    status = canary.wait()
    if not stopping.is_set() and -status in HANDLED:
        _thread.interrupt_main(-status)


def _start_canary():
    cat = shutil.which("cat")
    if cat is None:
        return None
    try:
        return subprocess.Popen([cat], stdin=subprocess.PIPE, stdout=subprocess.DEVNULL,
                                stderr=subprocess.DEVNULL)
    except OSError:
        return None


@contextlib.contextmanager
def handling():
    """Install the SIGINT/SIGTERM handlers and the canary for the block (main thread only)."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    _State.depth, _State.pending, _State.raised = 0, None, False
    previous = {s: signal.signal(s, _handler) for s in HANDLED}
    canary, stopping = _start_canary(), threading.Event()
    if canary is not None:
        threading.Thread(target=_watch, args=(canary, stopping), daemon=True).start()
    try:
        yield
    finally:
        stopping.set()
        if canary is not None:
            with contextlib.suppress(OSError):
                canary.stdin.close()
            with contextlib.suppress(subprocess.TimeoutExpired):
                canary.wait(timeout=1.0)
        for signum, handler in previous.items():
            signal.signal(signum, handler)
