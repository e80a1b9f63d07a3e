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
import time

__all__ = ["Terminated", "HANDLED", "handling", "deferred", "check", "interrupt_received",
           "interruption", "guarded_pool", "unguarded"]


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
    canary = None        # the canary process (see handling)
    canary_signal = None  # the signal that killed it
    received = None      # the first handled signal delivered to this process


def interruption(signum: int) -> KeyboardInterrupt:
    """The exception a signal becomes: KeyboardInterrupt for SIGINT, else Terminated.

    Parameters
    ----------
    signum : int

    Returns
    -------
    KeyboardInterrupt
    """
    return KeyboardInterrupt() if signum == signal.SIGINT else Terminated(signum)


_exception = interruption


def _handler(signum, frame):
    _State.received = _State.received or signum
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


class _SpawnGuarded:
    """A process pool whose ``submit`` holds signals back (:func:`deferred`).

    ``submit`` starts the pool's workers; a Ctrl-C landing while a worker is being
    started would leave a worker this process does not know of, which then finds
    the pool's semaphore gone and prints a traceback after the command has exited.
    Held back, the interrupt is raised right after the ``submit``, when every
    started worker can be stopped.
    """

    def __init__(self, executor):
        self.executor = executor

    def submit(self, fn, /, *args, **kwargs):
        with deferred():
            future = self.executor.submit(fn, *args, **kwargs)
        check()
        return future

    def __getattr__(self, name):
        return getattr(self.executor, name)

    def __enter__(self):
        self.executor.__enter__()
        return self

    def __exit__(self, *exc):
        return self.executor.__exit__(*exc)


def guarded_pool(executor):
    """``executor`` with its ``submit`` under :func:`deferred` if it is a process pool.

    Parameters
    ----------
    executor : concurrent.futures.Executor

    Returns
    -------
    concurrent.futures.Executor or _SpawnGuarded
        A process pool wrapped (use :func:`unguarded` for the pool itself); any other
        executor unchanged.
    """
    import concurrent.futures

    if isinstance(executor, concurrent.futures.ProcessPoolExecutor):
        return _SpawnGuarded(executor)
    return executor


def unguarded(executor):
    """The executor :func:`guarded_pool` wrapped (``executor`` itself otherwise).

    Parameters
    ----------
    executor : concurrent.futures.Executor or _SpawnGuarded

    Returns
    -------
    concurrent.futures.Executor
    """
    return executor.executor if isinstance(executor, _SpawnGuarded) else executor


def _watch(canary: subprocess.Popen, stopping: threading.Event) -> None:
    status = canary.wait()
    if not stopping.is_set() and -status in HANDLED:
        _State.canary_signal = -status
        _thread.interrupt_main(-status)


def _pending_signal(pid: int):
    """A handled signal pending on (or killing) process ``pid``, read from /proc (Linux)."""
    try:
        with open(f"/proc/{pid}/status") as handle:
            fields = dict(line.split(":", 1) for line in handle if ":" in line)
    except OSError:
        return None
    pending = 0
    for key in ("SigPnd", "ShdPnd"):
        with contextlib.suppress(KeyError, ValueError):
            pending |= int(fields[key].strip(), 16)
    for signum in HANDLED:
        if pending & (1 << (signum - 1)):
            return signum
    return None


def interrupt_received():
    """The signal that hit the process group during the run, if any (else None).

    An error raised by a C library whose child was killed by Ctrl-C (a failed
    compile) reaches the caller before the re-delivered interrupt, and CasADi's
    bindings turn a :class:`KeyboardInterrupt` raised while they convert arguments
    into ``NotImplementedError("Wrong number or type of arguments")``: the CLI asks
    this on every error, so that it reports the interruption, not the error.

    Returns
    -------
    int or None
        The signal number.
    """
    if _State.received is not None:   # its exception may have been lost in a C extension
        return _State.received
    if _State.canary_signal is not None:
        return _State.canary_signal
    canary = _State.canary
    if canary is None:
        return None
    signum = _pending_signal(canary.pid)
    if signum is not None:
        return signum
    if canary.returncode is None:
        with contextlib.suppress(OSError):
            with open(f"/proc/{canary.pid}/stat") as handle:
                if handle.read().rsplit(")", 1)[-1].split()[0] not in "ZX":
                    return None   # alive, nothing pending: no signal
    for _ in range(100):          # exiting: the watcher records how, within milliseconds
        if _State.canary_signal is not None or canary.returncode is not None:
            break
        time.sleep(0.005)
    return _State.canary_signal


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
    _State.canary, _State.canary_signal, _State.received = None, None, None
    previous = {s: signal.signal(s, _handler) for s in HANDLED}
    canary, stopping = _start_canary(), threading.Event()
    _State.canary = canary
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
        _State.canary = None
