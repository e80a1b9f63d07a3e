"""One executor seam for sweeps: serial, a local process pool, or a Dask cluster.

Everything here is on the standard :class:`concurrent.futures.Executor`
interface; the pool or Dask does the scheduling, this module only submits
tasks and collects their results (:func:`run_tasks`), appending each finished
one to a JSON-lines checkpoint so an interrupted sweep resumes where it
stopped. Tasks are small picklable deterministic records with a stable key (a
seed in the record when they draw random numbers); compiled CasADi functions
are built once per worker with :func:`worker_cache`, never shipped.
"""

from __future__ import annotations

import collections
import concurrent.futures as cf
import json
import math
import multiprocessing
import os
import sys
import time as _time
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass
from pathlib import Path

from .errors import InputError, one_line

__all__ = ["SerialExecutor", "make_executor", "run_tasks", "task_key", "worker_cache",
           "read_checkpoint", "encode_line", "decode_line", "TaskFailure", "TaskError",
           "SCHEDULER_ENV"]

#: Environment variable naming a Dask scheduler (``tcp://HOST:PORT``) when none is given.
SCHEDULER_ENV = "SMA_CASADI_SCHEDULER"

_CACHE: dict = {}


def worker_cache(key, build: Callable[[], object]):
    """A per-process cache: ``build()`` runs once per worker process and key.

    Use it for compiled CasADi functions (closed-loop steps, NMPC solvers): a
    task carries only the settings that define the function, the worker builds
    it on first use and reuses it for every later task.

    Parameters
    ----------
    key : hashable
        What the built object depends on (e.g. ``("cascade", sample_time, substeps)``).
    build : callable
        ``build() -> object``, called when the key is not cached yet.

    Returns
    -------
    object
        The cached object.
    """
    try:
        return _CACHE[key]
    except KeyError:
        value = _CACHE[key] = build()
        return value


class SerialExecutor(cf.Executor):
    """An executor that runs each task inline at ``submit`` (``--jobs 1``).

    Same interface and error behaviour as a pool: the returned future holds the
    result or the exception.
    """

    def submit(self, fn, /, *args, **kwargs) -> cf.Future:
        """Run ``fn(*args, **kwargs)`` now.

        Parameters
        ----------
        fn : callable
        *args, **kwargs
            Its arguments.

        Returns
        -------
        concurrent.futures.Future
            Already done.
        """
        future = cf.Future()
        try:
            future.set_result(fn(*args, **kwargs))
        except BaseException as err:  # a future carries any failure
            future.set_exception(err)
        return future


class _DaskExecutor(cf.Executor):
    """``Client.get_executor()`` that also closes its client on shutdown."""

    def __init__(self, client):
        self.client = client
        self._executor = client.get_executor()

    def submit(self, fn, /, *args, **kwargs):
        return self._executor.submit(fn, *args, **kwargs)

    def shutdown(self, wait=True, *, cancel_futures=False):
        self._executor.shutdown(wait=wait)
        self.client.close()


def _start_method() -> str:
    # fork would copy CasADi's and the JIT compiler's state (threads, open
    # libraries) into the children; forkserver starts them from a clean process.
    return "forkserver" if "forkserver" in multiprocessing.get_all_start_methods() else "spawn"


def make_executor(jobs: int | None = None, scheduler: str | None = None,
                  timeout: float = 10.0) -> cf.Executor:
    """The executor a user chose: serial, local processes or a Dask cluster.

    Parameters
    ----------
    jobs : int, optional
        Local worker processes (``--jobs``); default the number of cores; 1 runs
        inline (:class:`SerialExecutor`). Ignored when a scheduler is given.
    scheduler : str, optional
        A Dask scheduler address ``tcp://HOST:PORT`` (``--scheduler``); default
        the environment variable :data:`SCHEDULER_ENV` when set.
    timeout : float
        Seconds to wait for the scheduler before giving up.

    Returns
    -------
    concurrent.futures.Executor
        Use it as a context manager (``with make_executor(...) as ex:``) so the
        pool or the Dask client is closed afterwards. A local process pool comes
        wrapped so that its ``submit`` holds signals back while it starts a worker
        (:func:`sma_casadi.cli.signals.guarded_pool`; ``signals.unguarded`` gives
        the pool itself). Importing that module sets the command line's BLAS
        defaults (``OPENBLAS_NUM_THREADS`` etc. to 1 unless set, :mod:`sma_casadi.cli`),
        so the pool's workers run BLAS on one thread each, as a pool of one process
        per core should.

    Raises
    ------
    InputError
        ``jobs`` < 1 or not an integer; Dask asked for but not installed; the
        scheduler unreachable within ``timeout``.
    """
    if scheduler is not None and not scheduler.strip():
        raise InputError("--scheduler: empty; expected a Dask scheduler address "
                         "tcp://HOST:PORT")
    scheduler = scheduler or os.environ.get(SCHEDULER_ENV) or None
    if scheduler:
        return _dask_executor(scheduler, timeout)
    if jobs is None:
        jobs = os.cpu_count() or 1
    if isinstance(jobs, bool) or not isinstance(jobs, int) or jobs < 1:
        raise InputError(f"--jobs {jobs!r}: expected a whole number of processes ≥ 1")
    if jobs == 1:
        return SerialExecutor()
    # its submit holds Ctrl-C back while it starts a worker (an interrupt then would
    # orphan the worker): sma_casadi.cli.signals owns the process's signal state
    from .cli.signals import guarded_pool

    return guarded_pool(cf.ProcessPoolExecutor(
        max_workers=jobs, mp_context=multiprocessing.get_context(_start_method())))


def _dask_executor(scheduler: str, timeout: float) -> cf.Executor:
    try:
        from dask.distributed import Client
    except ImportError:
        raise InputError(f"--scheduler {scheduler}: Dask is not installed; "
                         "pip install sma-casadi[distributed]") from None
    try:
        client = Client(scheduler, timeout=timeout)
    except (OSError, TimeoutError, ValueError) as err:
        reason = " ".join(str(err).split()) or type(err).__name__
        # a timeout says how long it waited; an address Dask cannot parse fails at once
        waited = f" within {timeout:g} s" if isinstance(err, TimeoutError) else ""
        raise InputError(f"--scheduler {scheduler}: cannot reach the Dask scheduler{waited} "
                         f"({reason[:160]})") from None
    return _DaskExecutor(client)


def task_key(task) -> str:
    """A task's stable key: its ``key`` attribute or ``"key"`` entry, as a string.

    Parameters
    ----------
    task : object
        A dataclass or named tuple with ``key``, or a mapping with ``"key"``.

    Returns
    -------
    str

    Raises
    ------
    InputError
        When the task has no key.
    """
    if isinstance(task, Mapping):
        if "key" in task:
            return str(task["key"])
    elif hasattr(task, "key"):
        return str(task.key)
    raise InputError(f"task {task!r} has no key (give it a 'key' field or pass key=)")


@dataclass(frozen=True)
class TaskFailure:
    """A task that raised on both attempts.

    Attributes
    ----------
    key : str
    error : str
        ``ExceptionType: message`` on one line (the last attempt's).
    exception : BaseException or None
        The exception itself (None when only its text came back).
    """

    key: str
    error: str
    exception: BaseException | None = None


class TaskError(RuntimeError):
    """Some tasks failed after their retry; the others' results are in :attr:`results`.

    Parameters
    ----------
    failures : list of TaskFailure
        The failed tasks (the message names the first five keys and the first error).
    results : list
        Results in task order, a :class:`TaskFailure` in place of each failed one.

    Attributes
    ----------
    failures : list of TaskFailure
    results : list
        Results in task order, a :class:`TaskFailure` in place of each failed one.
    """

    def __init__(self, failures: list[TaskFailure], results: list):
        self.failures = failures
        self.results = results
        keys = ", ".join(f.key for f in failures[:5]) + (" ..." if len(failures) > 5 else "")
        super().__init__(f"{len(failures)} task(s) failed after a retry ({keys}): "
                         f"{failures[0].error}")


def _plain(value):
    if hasattr(value, "tolist"):  # numpy scalars and arrays
        return value.tolist()
    raise TypeError(f"a {type(value).__name__} is not JSON-serialisable")


def _normalise(value):
    # A result read back from the checkpoint and one just computed must be the
    # same object, so both go through JSON (floats round-trip exactly, NaN and
    # ±inf too: :func:`encode_line` notes them, :func:`decode_line` puts them back).
    return json.loads(json.dumps(value, default=_plain))


_NON_FINITE = {"NaN": math.nan, "Infinity": math.inf, "-Infinity": -math.inf}


def _kind(value) -> str | None:
    """``"NaN"``, ``"Infinity"`` or ``"-Infinity"`` for a non-finite float, else None."""
    if not isinstance(value, float) or math.isfinite(value):
        return None
    return "NaN" if value != value else ("Infinity" if value > 0 else "-Infinity")


def _pointer(parent: str, token) -> str:
    return f"{parent}/{str(token).replace('~', '~0').replace('/', '~1')}"


def _strict(value, pointer: str, notes: list):
    """``value`` with its non-finite floats as None, their places appended to ``notes``."""
    kind = _kind(value)
    if kind is not None:
        notes.append({"pointer": pointer, "value": kind})
        return None
    if isinstance(value, dict):
        return {k: _strict(v, _pointer(pointer, k), notes) for k, v in value.items()}
    if isinstance(value, list):
        kinds = {_kind(v) for v in value} - {None}
        if len(kinds) == 1 and not any(v is None for v in value):
            # One note for the whole list (a signal that is NaN throughout): its nulls.
            notes.append({"pointer": pointer, "value": kinds.pop()})
            return [None if _kind(v) else _strict(v, _pointer(pointer, i), notes)
                    for i, v in enumerate(value)]
        return [_strict(v, _pointer(pointer, i), notes) for i, v in enumerate(value)]
    return value


def encode_line(record: dict) -> str:
    """One checkpoint line, strict JSON: non-finite numbers of ``result`` written as null.

    Where they were is noted in the line's ``nonfinite`` list, so that
    :func:`decode_line` gives the same values back: ``{"pointer": P, "value": V}``
    with ``P`` a JSON Pointer (RFC 6901) into ``result`` and ``V`` one of ``"NaN"``,
    ``"Infinity"``, ``"-Infinity"``; a pointer to a list stands for every null of
    that list, a pointer to a null for that null.

    Parameters
    ----------
    record : dict
        ``{"key": ..., "result": ...}`` or ``{"key": ..., "error": ...}``; the result
        as JSON gives it back (dicts with string keys, lists, numbers, strings, None).

    Returns
    -------
    str
        The line, without its newline.
    """
    if "result" in record:
        notes: list = []
        record = dict(record, result=_strict(record["result"], "", notes))
        if notes:
            record["nonfinite"] = notes
    return json.dumps(record, allow_nan=False)


def _resolve(document, pointer: str):
    """(parent, token) of a JSON Pointer into ``document``; (None, None) for the root."""
    if pointer == "":
        return None, None
    tokens = [t.replace("~1", "/").replace("~0", "~") for t in pointer.split("/")[1:]]
    parent = document
    for token in tokens[:-1]:
        parent = parent[int(token)] if isinstance(parent, list) else parent[token]
    last = tokens[-1]
    return parent, (int(last) if isinstance(parent, list) else last)


def _restore(result, notes):
    for note in notes:
        value = _NON_FINITE[note["value"]]
        parent, token = _resolve(result, note["pointer"])
        target = result if parent is None else parent[token]
        if isinstance(target, list):
            target[:] = [value if v is None else v for v in target]
        elif target is None:
            if parent is None:
                result = value
            else:
                parent[token] = value
        else:
            raise ValueError(f"nonfinite {note['pointer']!r} is neither null nor a list")
    return result


def decode_line(line: str) -> dict:
    """A checkpoint line back as written: the non-finite numbers of its ``nonfinite`` notes
    restored (:func:`encode_line`); ``nonfinite`` itself is removed.

    Lines of earlier checkpoints, which hold the tokens ``NaN`` and ``Infinity``
    instead, are read as they are.

    Parameters
    ----------
    line : str

    Returns
    -------
    dict or object
        The record (whatever JSON value the line holds when it is not a record).

    Raises
    ------
    ValueError
        The line is not JSON (:class:`json.JSONDecodeError`), or its ``nonfinite``
        notes do not fit its result.
    """
    record = json.loads(line)
    if isinstance(record, dict) and "nonfinite" in record:
        notes = record.pop("nonfinite")
        try:
            record["result"] = _restore(record["result"], notes)
        except (KeyError, IndexError, TypeError, ValueError) as err:
            raise ValueError(f"bad nonfinite notes: {err}") from None
    return record


def read_checkpoint(path) -> dict[str, object]:
    """Finished results in a checkpoint, by key.

    Parameters
    ----------
    path : str or Path
        A JSON-lines file written by :func:`run_tasks`.

    Returns
    -------
    dict of str to object
        ``{key: result}`` for every line with a result (:func:`decode_line`: NaN and
        ±inf where they were; the last line of a key wins); a truncated last line
        (a crash while writing) is ignored, failure lines are skipped.

    Raises
    ------
    InputError
        A line other than the last one is not valid JSON, the file is not text, or the
        path is a directory.
    """
    path = Path(path)
    if not path.exists():
        return {}
    lines = _checkpoint_lines(path)
    done = {}
    for number, line in enumerate(lines, 1):
        if not line.strip():
            continue
        try:
            record = decode_line(line)
        except json.JSONDecodeError:
            if number == len(lines):
                break
            raise InputError(f"{path}:{number}: not a JSON line; is this a checkpoint "
                             "of run_tasks?") from None
        except ValueError as err:
            raise InputError(f"{path}:{number}: {err}") from None
        if isinstance(record, dict) and "key" in record and "result" in record:
            done[str(record["key"])] = record["result"]
    return done


def _checkpoint_lines(path: Path) -> list[str]:
    """The lines of a checkpoint file; one-line errors for a directory or a file that
    is not text."""
    if path.is_dir():
        raise InputError(f"{path}: is a directory, not a checkpoint file")
    try:
        return path.read_text(encoding="utf-8").splitlines()
    except UnicodeDecodeError:
        raise _not_text(path) from None


def _not_text(path: Path) -> InputError:
    return InputError(f"{path}: not a text file (UTF-8); is this a checkpoint of run_tasks?")


def _refuse_foreign(path: Path) -> None:
    """Refuse to overwrite a file that is not a checkpoint (a BENCH.json, a log) when a
    run starts afresh: its first line must be a checkpoint record."""
    if not path.exists():
        return
    try:   # its first non-empty line only: a long checkpoint is not read whole
        with open(path, encoding="utf-8") as stream:
            first = next((line for line in stream if line.strip()), None)
    except UnicodeDecodeError:
        raise _not_text(path) from None
    if first is None:
        return
    try:
        record = decode_line(first)
    except ValueError:
        record = None
    if not (isinstance(record, dict) and "key" in record):
        raise InputError(f"{path}: exists and is not a checkpoint of run_tasks: not "
                         "overwritten (remove it or choose another checkpoint file)")


class _Checkpoint:
    def __init__(self, path, resume: bool):
        self.path = Path(path) if path is not None else None
        self.done = {}
        if self.path is None:
            return
        if self.path.is_dir():
            raise InputError(f"{self.path}: is a directory, not a checkpoint file")
        self.path.parent.mkdir(parents=True, exist_ok=True)
        if resume:
            self.done = read_checkpoint(self.path)
        else:
            _refuse_foreign(self.path)
        # Rewrite the finished records only (drops a truncated tail), then append.
        temporary = self.path.with_name(self.path.name + ".tmp")
        with open(temporary, "w", encoding="utf-8") as stream:
            for key, result in self.done.items():
                stream.write(encode_line({"key": key, "result": result}) + "\n")
            stream.flush()
            os.fsync(stream.fileno())
        os.replace(temporary, self.path)
        self._stream = open(self.path, "a", encoding="utf-8")

    def write(self, record: dict):
        if self.path is None:
            return
        self._stream.write(encode_line(record) + "\n")
        self._stream.flush()
        os.fsync(self._stream.fileno())

    def close(self):
        if self.path is not None:
            self._stream.close()


class _Progress:
    """tqdm bar on a terminal when installed, else one line per finished task."""

    def __init__(self, total: int, initial: int, desc: str, enabled: bool, stream):
        self.total, self.count, self.desc = total, initial, desc
        self.enabled, self.stream = enabled, stream
        self.start = _time.monotonic()
        self.bar = None
        if enabled and getattr(stream, "isatty", lambda: False)():
            try:
                from tqdm import tqdm
            except ImportError:
                tqdm = None
            if tqdm is not None:
                self.bar = tqdm(total=total, initial=initial, desc=desc, file=stream,
                                unit="task", dynamic_ncols=True)

    def update(self, key: str, status: str = "done"):
        self.count += 1
        if not self.enabled:
            return
        if self.bar is not None:
            self.bar.update(1)
            if status != "done":
                self.bar.write(f"{self.desc}: {key} {status}", file=self.stream)
            return
        elapsed = _time.monotonic() - self.start
        print(f"{self.desc}: {self.count}/{self.total} {key} {status} "
              f"({elapsed:.1f} s elapsed)", file=self.stream, flush=True)

    def resumed(self, path) -> None:
        """Say how many tasks a resume took from the checkpoint (none: nothing said)."""
        if self.enabled and self.count:
            message = (f"{self.desc}: {self.count} of {self.total} task(s) taken from "
                       f"the checkpoint {path}")
            if self.bar is not None:
                self.bar.write(message, file=self.stream)
            else:
                print(message, file=self.stream, flush=True)

    def close(self):
        if self.bar is not None:
            self.bar.close()


def run_tasks(tasks: Iterable, fn: Callable, executor: cf.Executor | None = None,
              checkpoint=None, resume: bool = False, progress: bool = True,
              desc: str = "tasks", key: Callable[[object], str] = task_key,
              retries: int = 1, raise_on_failure: bool = True, stream=None,
              reuse: Callable[[object, object], bool] | None = None) -> list:
    """Run ``fn(task)`` for every task on an executor; results in task order.

    Each finished result is appended to the checkpoint as one strict JSON line
    ``{"key": ..., "result": ...}`` (:func:`encode_line`: NaN and ±inf written as
    null and noted in ``nonfinite``; flushed and synced) as soon as it arrives,
    so a crash loses only the tasks still running. A task that raises is
    submitted again ``retries`` times, then reported: its line is
    ``{"key": ..., "error": ...}`` and it is never silently missing.

    Parameters
    ----------
    tasks : iterable
        Small picklable deterministic records with a stable key (see :func:`task_key`).
    fn : callable
        ``fn(task) -> result``, a module-level function (it is pickled by
        reference); the result must be JSON-serialisable (numpy values are
        converted with ``tolist``).
    executor : concurrent.futures.Executor, optional
        From :func:`make_executor`; default :class:`SerialExecutor`.
    checkpoint : str or Path, optional
        The JSON-lines file; None: no checkpoint.
    resume : bool
        Keep the results already in the checkpoint and skip their tasks; False
        starts the file afresh.
    progress : bool
        Show progress: a tqdm bar with ETA when tqdm is installed and the stream
        is a terminal, else one line per finished task; False: nothing (``--quiet``).
    desc : str
        Label of the progress bar and lines.
    key : callable
        ``key(task) -> str``; keys must be unique.
    retries : int
        Extra attempts for a task that raised.
    raise_on_failure : bool
        Raise :class:`TaskError` after all tasks ended when some failed; False
        returns a :class:`TaskFailure` in place of each failed result.
    stream : file, optional
        Where progress goes (default ``sys.stderr``).
    reuse : callable, optional
        ``reuse(task, result) -> bool``: whether a result found in the checkpoint
        under the task's key serves the task (e.g. holds what this run must return);
        a task whose result does not is run again and its new line appended (the
        last line of a key is the one read). Default: every result found is reused.

    Returns
    -------
    list
        ``result`` of every task, in the order of ``tasks``, each as JSON gives
        it back (a resumed run and a single run return equal lists).

    Raises
    ------
    TaskError
        Tasks failed after their retries (``raise_on_failure``); when every
        failure is the same :class:`~sma_casadi.errors.InputError` (bad user
        input reaching each task), that error is raised instead.
    InputError
        Duplicate keys, a malformed checkpoint.
    """
    tasks = list(tasks)
    keys = [key(task) for task in tasks]
    if len(set(keys)) != len(keys):
        duplicate = next(k for k in keys if keys.count(k) > 1)
        raise InputError(f"{desc}: two tasks have the key {duplicate!r}")
    executor = executor or SerialExecutor()
    store = _Checkpoint(checkpoint, resume)
    results = {k: store.done[k] for k, task in zip(keys, tasks, strict=True)
               if k in store.done and (reuse is None or reuse(task, store.done[k]))}
    failures: dict[str, TaskFailure] = {}
    bar = _Progress(len(tasks), len(results), desc, progress, stream or sys.stderr)
    bar.resumed(checkpoint)
    attempts: dict[str, int] = {}
    pending: dict[cf.Future, int] = {}

    def submit(index: int) -> None:
        attempts[keys[index]] = attempts.get(keys[index], 0) + 1
        try:
            future = executor.submit(fn, tasks[index])
        except Exception as err:  # a broken pool cannot take the retry
            fail(index, err)
            return
        pending[future] = index
        if future.done():  # the serial executor: record it before running the next
            collect(future)

    def fail(index: int, err: BaseException) -> None:
        k = keys[index]
        failures[k] = TaskFailure(k, one_line(err), err)
        store.write({"key": k, "error": failures[k].error})
        bar.update(k, f"FAILED ({failures[k].error})")

    def collect(future: cf.Future) -> None:
        index = pending.pop(future)
        k = keys[index]
        try:
            value = future.result()
        except Exception as err:
            if attempts[k] <= retries:
                queue.append(index)
            else:
                fail(index, err)
            return
        try:
            value = _normalise(value)
        except (TypeError, ValueError) as err:  # rerunning would not help
            name = getattr(fn, '__name__', fn)
            fail(index, TypeError(f"the result of {name} is not JSON: {err}"))
            return
        results[k] = value
        store.write({"key": k, "result": value})
        bar.update(k)

    queue = collections.deque(i for i, k in enumerate(keys) if k not in results)
    try:
        while queue or pending:
            while queue:
                submit(queue.popleft())
            if pending:
                finished, _ = cf.wait(list(pending), return_when=cf.FIRST_COMPLETED)
                for future in finished:
                    collect(future)
    finally:
        for future in pending:
            future.cancel()
        bar.close()
        store.close()
    ordered = [results[k] if k in results else failures[k] for k in keys]
    if failures and raise_on_failure:
        errors = list(failures.values())
        first = errors[0].exception
        if isinstance(first, InputError) and all(f.error == errors[0].error for f in errors):
            raise first
        raise TaskError(errors, ordered)
    return ordered
