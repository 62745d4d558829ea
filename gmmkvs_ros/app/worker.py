"""A persistent worker process for CPU-heavy jobs (training), at lower priority.

The learner node trains here so that a fit neither holds its process's GIL nor competes
at equal priority with the recorder for the CPU: the worker is started with ``spawn``
(no fork of a process running DDS threads), lowers its own priority (``os.nice``) and
limits BLAS/OpenMP pools (threadpoolctl). It is started once and kept, so the imports
(scikit-learn, pinocchio, matplotlib) are paid once, not per job.

Hand-written on ``multiprocessing`` rather than ``concurrent.futures.ProcessPoolExecutor``:
the executor cannot stop a job that is running, and a training that exceeds its timeout
must be stopped (the process is terminated and a fresh one started on the next call).
"""
from __future__ import annotations

import contextlib
import multiprocessing as mp
import os
import threading
from typing import Any, Callable, Iterator

from gmmkvs_ros.errors import AppError

__all__ = ["Worker", "WorkerCrashed", "WorkerTimeout"]


class WorkerTimeout(AppError, TimeoutError):
    """A job ran longer than its timeout; the worker was stopped (restarted on the next call)."""


class WorkerCrashed(AppError, RuntimeError):
    """The worker process died during a job (killed, out of memory, crash in native code)."""


_LIMITS: Any = None


def _serve(conn: Any, nice: int, blas_threads: int | None) -> None:
    """Worker main loop: run ``(fn, args)`` jobs from ``conn`` and send ``(ok, value)`` back."""
    import signal

    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C is the parent's to handle
    if nice:
        try:
            os.nice(nice)
        except OSError:  # not permitted: run at the inherited priority
            pass
    if blas_threads:
        from threadpoolctl import threadpool_limits

        global _LIMITS
        _LIMITS = threadpool_limits(blas_threads)  # kept for the process's lifetime
    while True:
        try:
            fn, args = conn.recv()
        except (EOFError, OSError):  # the parent closed the pipe or died
            return
        try:
            reply = (True, fn(*args))
        except BaseException as err:  # everything goes back to the caller, named
            reply = (False, err)
        try:
            conn.send(reply)
        except Exception as err:  # an unpicklable result or exception: send its text
            conn.send((False, RuntimeError(f"{type(reply[1]).__name__}: {reply[1]} "
                                           f"(not transferable: {err})")))


_BLAS_VARS = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS",
              "BLIS_NUM_THREADS", "VECLIB_MAXIMUM_THREADS", "NUMEXPR_NUM_THREADS")
_ENV_LOCK = threading.Lock()


@contextlib.contextmanager
def _blas_env(threads: int | None) -> Iterator[None]:
    """The BLAS/OpenMP thread variables set while a child is spawned (it inherits them).

    threadpoolctl in the worker limits the pools loaded when it starts; the variables
    also cover libraries the first job loads later (each reads them when it loads).
    """
    if not threads:
        yield
        return
    with _ENV_LOCK:
        saved = {k: os.environ.get(k) for k in _BLAS_VARS}
        os.environ.update({k: str(int(threads)) for k in _BLAS_VARS})
        try:
            yield
        finally:
            for k, v in saved.items():
                if v is None:
                    os.environ.pop(k, None)
                else:
                    os.environ[k] = v


def _noop() -> None:
    return None


class Worker:
    """One worker process that runs one job at a time.

    Parameters
    ----------
    nice : int
        Added to the worker's niceness (0: the caller's priority).
    blas_threads : int or None
        Threads of the BLAS/OpenMP pools in the worker (None: the libraries' default).
    """

    def __init__(self, nice: int = 10, blas_threads: int | None = 1) -> None:
        self.nice = int(nice)
        self.blas_threads = blas_threads
        self._ctx = mp.get_context("spawn")
        self._proc: Any = None
        self._conn: Any = None
        self._lock = threading.Lock()  # one job at a time

    @property
    def pid(self) -> int | None:
        return self._proc.pid if self._proc is not None and self._proc.is_alive() else None

    def _ensure_started(self) -> None:
        if self._proc is not None and self._proc.is_alive():
            return
        self._stop_process()
        parent, child = self._ctx.Pipe()
        proc = self._ctx.Process(target=_serve, args=(child, self.nice, self.blas_threads),
                                 name="gmmkvs-worker", daemon=True)
        with _blas_env(self.blas_threads):
            proc.start()
        child.close()
        self._proc, self._conn = proc, parent

    def call(self, fn: Callable[..., Any], *args: Any, timeout: float | None = None) -> Any:
        """Run ``fn(*args)`` in the worker and return its result.

        ``fn`` and ``args`` must be picklable (a module-level function and plain data).

        Raises
        ------
        WorkerTimeout
            ``fn`` did not finish within ``timeout`` seconds; the worker was stopped.
        WorkerCrashed
            The worker process died during the job.
        Exception
            Whatever ``fn`` raised, re-raised here.
        """
        with self._lock:
            self._ensure_started()
            conn = self._conn  # close() from another thread must not swap it mid-job
            try:
                conn.send((fn, args))  # a job that does not pickle raises here, sent nothing
                done = conn.poll(timeout)
                reply = conn.recv() if done else None
            except (EOFError, OSError) as err:  # the pipe broke: the worker died
                raise self._crashed(err) from None
            if not done:
                self._stop_process()
                raise WorkerTimeout(f"the job did not finish within {timeout:g} s and was "
                                    "stopped")
        ok, value = reply
        if ok:
            return value
        raise value

    def _crashed(self, err: BaseException) -> WorkerCrashed:
        proc = self._proc
        if proc is not None:
            proc.join(1.0)  # reap it, for its exit code
        code = proc.exitcode if proc is not None else None
        self._stop_process()
        return WorkerCrashed(f"the worker process died during the job (exit code {code}): "
                             f"{type(err).__name__}")

    def warm_up(self, fn: Callable[[], Any] = _noop, timeout: float | None = None) -> None:
        """Start the worker and run ``fn`` there (e.g. imports), so the first job is fast."""
        self.call(fn, timeout=timeout)

    def _stop_process(self) -> None:
        proc, conn = self._proc, self._conn
        self._proc = self._conn = None
        if conn is not None:
            conn.close()
        if proc is not None:
            if proc.is_alive():
                proc.terminate()
                proc.join(5.0)
                if proc.is_alive():
                    proc.kill()
            proc.join(1.0)

    def close(self) -> None:
        """Stop the worker process (a running job is abandoned)."""
        self._stop_process()
