"""Where a campaign's chunks run: in this process, a local process pool, or Dask.

An executor maps a pure, picklable, module-level function over work items and yields
``(index, result)`` pairs *as they complete*, so the caller can store each result at once.
The work items of a campaign are chunks (a batch of runs each, :mod:`studies.experiment.campaign`);
a chunk is the unit of scheduling, of storage and of resume, and its content does not
depend on the executor, so every executor gives the same bits.

=============  ===========================================================================
kind           what runs the chunks
=============  ===========================================================================
``serial``     this process, in order (debugging, profiling, tiny studies)
``local``      a :class:`concurrent.futures.ProcessPoolExecutor` over this machine's cores
``dask``       ``dask.distributed``: a scheduler at ``address``, or a ``LocalCluster``
=============  ===========================================================================

A Dask scheduler is trusted code: the results it sends back are unpickled in this process,
so connecting to a scheduler run by someone else lets them run anything as you. Only the
person running a command chooses an address (``--address``, or a file's address with
``--trust-address``: :mod:`studies.cli.trust`), never a file alone; use TLS (``security``)
on real clusters. The reverse holds too: a scheduler runs whatever its clients send, so the
``LocalCluster`` that ``dask`` starts without an address speaks only TLS with throwaway
credentials (a self-signed certificate and key made in memory for this cluster,
``distributed.Security.temporary``, required of every client, worker and nanny): another
user of the machine who finds its port on 127.0.0.1 cannot connect to it.

Examples
--------
>>> with make_executor("serial") as ex:
...     sorted(ex.map_unordered(abs, [-2, 3]))
[(0, 2), (1, 3)]
"""

from __future__ import annotations

import contextlib
import ctypes
import multiprocessing
import os
import signal
import sys
import threading
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from typing import Callable, Iterable, Iterator

from ..experiment.settings import EXECUTOR_KINDS, MAX_WORKERS

__all__ = ["make_executor", "Executor", "SerialExecutor", "LocalExecutor", "DaskExecutor", "ExecutorError"]

#: Seconds to wait for a Dask scheduler to answer.
_CONNECT_TIMEOUT = 10


class ExecutorError(RuntimeError):
    """The executor cannot be started (unreachable scheduler, ...); one line."""


def default_workers() -> int:
    """The cores this process may use (``os.sched_getaffinity`` where available)."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # pragma: no cover - macOS, Windows
        return max(1, os.cpu_count() or 1)


def _check_workers(workers):
    if workers is None:
        return default_workers()
    if isinstance(workers, bool) or not isinstance(workers, int) or not 1 <= workers <= MAX_WORKERS:
        raise ValueError(f"workers = {workers!r} is not allowed: must be an integer in [1, {MAX_WORKERS}]")
    return workers


#: Thread-pool variables set to 1 in the environment of spawned workers (unless already set):
#: ``workers`` processes each running a multi-threaded BLAS oversubscribe the cores.
_THREAD_VARIABLES = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS")


@contextlib.contextmanager
def _single_threaded_children():
    """Set :data:`_THREAD_VARIABLES` to 1 while worker processes are spawned, then restore them."""
    added = [v for v in _THREAD_VARIABLES if v not in os.environ]
    for v in added:
        os.environ[v] = "1"
    try:
        yield
    finally:
        for v in added:
            os.environ.pop(v, None)


_PR_SET_PDEATHSIG = 1


def _die_with_parent(parent: int) -> None:
    """Make this worker process exit when the process ``parent`` dies, even by ``SIGKILL``.

    Linux: the kernel sends ``SIGKILL`` at the parent's death (``prctl(PR_SET_PDEATHSIG)``).
    Elsewhere a daemon thread polls the parent's pid once a second.
    """
    armed = False
    if sys.platform.startswith("linux"):
        try:
            libc = ctypes.CDLL(None, use_errno=True)
            armed = libc.prctl(_PR_SET_PDEATHSIG, signal.SIGKILL, 0, 0, 0) == 0
        except (OSError, AttributeError):  # pragma: no cover - no prctl
            armed = False
    if os.getppid() != parent:  # the parent died before the signal was armed
        os._exit(1)
    if not armed:  # pragma: no cover - macOS, Windows
        def watch():
            import time

            while os.getppid() == parent:
                time.sleep(1.0)
            os._exit(1)

        threading.Thread(target=watch, name="parent-watchdog", daemon=True).start()


def _worker_init(parent: int, initializer, initargs) -> None:
    _die_with_parent(parent)
    if initializer is not None:
        initializer(*initargs)


class Executor:
    """Base class: a context manager with :meth:`map_unordered`."""

    kind = "base"
    workers = 1

    def map_unordered(self, fn: Callable, items: Iterable) -> Iterator[tuple[int, object]]:
        """Apply ``fn`` to every item; yield ``(position, fn(item))`` as each completes.

        Parameters
        ----------
        fn : callable
            A module-level (picklable) function of one argument.
        items : iterable
            Picklable work items.

        Yields
        ------
        (int, object)
            Position of the item in ``items`` and its result. An exception raised by ``fn``
            propagates (after the results already yielded).
        """
        raise NotImplementedError

    def close(self) -> None:
        """Release workers (idempotent)."""

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
        return False

    def __repr__(self):
        return f"{type(self).__name__}(workers={self.workers})"


class SerialExecutor(Executor):
    """Run every item in this process, in order."""

    kind = "serial"

    def map_unordered(self, fn, items):
        for i, item in enumerate(items):
            yield i, fn(item)


class LocalExecutor(Executor):
    """A process pool over this machine's cores.

    At most ``workers * prefetch`` items are in flight, so a long campaign never queues all
    its chunks at once (a Ctrl-C leaves little to cancel) and results stream back. Workers
    are spawned with ``OMP_NUM_THREADS = OPENBLAS_NUM_THREADS = MKL_NUM_THREADS = 1`` (unless
    set): one process per core is the parallelism, and nested BLAS threads on the same
    cores slow the small matrix work of a run down (measured: 1.5-2x). Workers exit when this
    process dies, ``SIGKILL`` included, and are stopped at once when the ``with`` block is
    left by an exception (Ctrl-C, ``SIGTERM`` in ``crane study``).

    Parameters
    ----------
    workers : int, optional
        Processes (default: the usable cores).
    start_method : {"spawn", "forkserver", "fork"}
        Multiprocessing start method. ``"spawn"`` (default) is safe with threads (CasADi,
        BLAS) in the parent; each worker imports the package once.
    prefetch : int
        Items queued per worker, >= 1.
    initializer : callable, optional
        Called once in each worker process (e.g. to warm caches).
    """

    kind = "local"
    _pool = None

    def __init__(self, workers: int | None = None, *, start_method: str = "spawn", prefetch: int = 2,
                 initializer: Callable | None = None, initargs: tuple = ()):
        self.workers = _check_workers(workers)
        if start_method not in multiprocessing.get_all_start_methods():
            raise ValueError(f"start_method = {start_method!r} is not allowed: must be one of "
                             f"{multiprocessing.get_all_start_methods()}")
        if isinstance(prefetch, bool) or not isinstance(prefetch, int) or prefetch < 1:
            raise ValueError(f"prefetch = {prefetch!r} is not allowed: must be an integer >= 1")
        self.prefetch = prefetch
        # workers die with this process (no orphans after a SIGKILL of the parent)
        self._pool = ProcessPoolExecutor(max_workers=self.workers,
                                         mp_context=multiprocessing.get_context(start_method),
                                         initializer=_worker_init,
                                         initargs=(os.getpid(), initializer, tuple(initargs)))

    def map_unordered(self, fn, items):
        items = iter(enumerate(items))
        pending = {}
        limit = self.workers * self.prefetch
        try:
            while True:
                while len(pending) < limit:
                    nxt = next(items, None)
                    if nxt is None:
                        break
                    with _single_threaded_children():  # workers are spawned inside submit
                        pending[self._pool.submit(fn, nxt[1])] = nxt[0]
                if not pending:
                    return
                done, _ = wait(pending, return_when=FIRST_COMPLETED)
                for fut in sorted(done, key=pending.get):
                    yield pending.pop(fut), fut.result()
        finally:
            for fut in pending:
                fut.cancel()

    def close(self):
        if self._pool is not None:
            self._pool.shutdown(wait=True, cancel_futures=True)
            self._pool = None

    def terminate(self) -> None:
        """Stop the workers now, abandoning the chunks they run (interrupt, error)."""
        if self._pool is not None:
            for proc in list((getattr(self._pool, "_processes", None) or {}).values()):
                if proc.is_alive():
                    proc.terminate()
            self._pool.shutdown(wait=True, cancel_futures=True)
            self._pool = None

    def __exit__(self, exc_type, *exc):
        if exc_type is not None:  # interrupted or failed: do not wait for running chunks
            self.terminate()
        self.close()
        return False


class DaskExecutor(Executor):
    """``dask.distributed``: a scheduler at ``address``, or a new ``LocalCluster``.

    Parameters
    ----------
    address : str, optional
        Scheduler address (``"tcp://host:8786"``); without it a ``LocalCluster`` is started
        (and closed by :meth:`close`), listening on 127.0.0.1 with TLS only, every connection
        authenticated by a certificate made for it in memory (:attr:`security`): no other
        process can join or use it.
    workers : int, optional
        Workers of the local cluster (default: the usable cores), one thread each.
    processes : bool
        Local cluster workers as processes (``True``, spawned with single-threaded BLAS like
        :class:`LocalExecutor`) or threads of this process.
    client : distributed.Client, optional
        An existing client to use (not closed by :meth:`close`).
    security : distributed.Security or dict, optional
        TLS settings for ``address``: a ``Security`` or its file arguments ``tls_ca_file``,
        ``tls_cert`` (client certificate), ``tls_key`` (client key); encryption is then
        required. Without it, Dask's configuration (``distributed.comm.tls``) applies.
    """

    kind = "dask"

    def __init__(self, address: str | None = None, *, workers: int | None = None, processes: bool = True,
                 client=None, security=None):
        try:
            from distributed import Client, LocalCluster, Security
        except ImportError as exc:  # pragma: no cover - optional dependency
            raise ValueError("executor 'dask' needs dask.distributed: pip install 'ocp-crane[dist]'") from exc
        self._own = client is None
        self._cluster = None
        self.security = None
        if client is not None:
            self._client = client
        elif address:
            if isinstance(security, dict):
                security = Security(tls_ca_file=security.get("tls_ca_file"),
                                    tls_client_cert=security.get("tls_cert"),
                                    tls_client_key=security.get("tls_key"), require_encryption=True)
            try:
                self._client = Client(address, security=security, timeout=_CONNECT_TIMEOUT)
            except (OSError, TimeoutError, ValueError) as exc:
                raise ExecutorError(f"Dask scheduler {address}: cannot connect ({type(exc).__name__}: "
                                    f"{str(exc).splitlines()[0] if str(exc) else 'no answer'})") from None
        else:
            extra = {"env": {v: os.environ.get(v, "1") for v in _THREAD_VARIABLES}} if processes else {}
            try:  # the cluster's own credentials: only holders (this process, its workers) get in
                self.security = Security.temporary()
            except ImportError:  # pragma: no cover - the [dist] extra installs it
                raise ValueError("executor 'dask' needs cryptography for its local cluster's TLS credentials: "
                                 "pip install 'ocp-crane[dist]'") from None
            self._cluster = LocalCluster(n_workers=_check_workers(workers), threads_per_worker=1,
                                         processes=processes, dashboard_address=None, host="127.0.0.1",
                                         protocol="tls://", security=self.security, **extra)
            self._client = Client(self._cluster, security=self.security)
        self.workers = max(1, len(self._client.scheduler_info().get("workers", {})))

    @property
    def client(self):
        """The ``distributed.Client`` in use."""
        return self._client

    def map_unordered(self, fn, items):
        from distributed import as_completed

        items = list(items)
        futures = self._client.map(fn, items, pure=False)
        index = {f.key: i for i, f in enumerate(futures)}
        try:
            for fut in as_completed(futures):
                yield index[fut.key], fut.result()
        finally:
            self._client.cancel([f for f in futures if not f.done()])

    def close(self):
        if self._own and self._client is not None:
            self._client.close()
            if self._cluster is not None:
                self._cluster.close()
        self._client = self._cluster = None


def make_executor(kind: str = "local", *, workers: int | None = None, address: str | None = None,
                  **options) -> Executor:
    """Build an executor by name.

    Parameters
    ----------
    kind : {"serial", "local", "dask"}
    workers : int, optional
        Processes or Dask workers (default: the usable cores).
    address : str, optional
        Dask scheduler address (``kind="dask"`` only; implies Dask when given with ``"local"``).
    **options
        Passed to the executor class.

    Raises
    ------
    ValueError
        For an unknown kind, naming the allowed ones.
    """
    if address and kind == "local":
        kind = "dask"
    if kind == "serial":
        return SerialExecutor()
    if kind == "local":
        return LocalExecutor(workers, **options)
    if kind == "dask":
        return DaskExecutor(address, workers=workers, **options)
    raise ValueError(f"executor = {kind!r} is not allowed: must be one of {EXECUTOR_KINDS}")
