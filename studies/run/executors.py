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
import time
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from typing import Callable, Iterable, Iterator

from ..experiment.settings import EXECUTOR_KINDS, MAX_WORKERS

__all__ = ["make_executor", "Executor", "SerialExecutor", "LocalExecutor", "DaskExecutor", "ExecutorError", "WorkersLost"]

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


#: Chunks in flight per worker thread on Dask: enough that no thread waits while a result travels
#: back, few enough that a 10^5-run study never puts its chunks on the scheduler at once.
DASK_PREFETCH = 2
#: Seconds a Dask study waits with no usable worker (all died or left, or none joined) before it stops.
DEFAULT_WORKER_TIMEOUT = 120.0
#: Seconds between looks at the scheduler's workers while chunks run.
_POLL = 0.5


class WorkersLost(ExecutorError):
    """No usable Dask worker for the worker timeout: the study stops; what is stored is kept for resume."""


def _first_line(exc: BaseException) -> str:
    text = str(exc).strip()
    return f"{type(exc).__name__}: {text.splitlines()[0][:200]}" if text else type(exc).__name__


def _connect_error(address: str, exc: BaseException, tls: bool) -> ExecutorError:
    """One line for a failed connection to the scheduler at ``address``: what failed and the likely fix."""
    text = str(exc)
    if isinstance(exc, TypeError) and "ssl_context" in text:
        why = "it speaks TLS (tls://) but no TLS files were given: pass --tls-ca-file and --tls-cert"
    elif isinstance(exc, RuntimeError) and "encryption required" in text:
        why = "TLS files were given but the address is tcp://: use the scheduler's tls:// address"
    elif "certificate does not match" in text or "CERTIFICATE_VERIFY_FAILED" in text or "UNKNOWN_CA" in text:
        why = ("its TLS certificate is not signed by --tls-ca-file (wrong CA), or it refused our certificate: "
               "use the CA and client certificate of this cluster")
    elif tls and "EOF occurred" in text:
        why = "it refused our TLS certificate (not signed by its CA): use the client certificate of this cluster"
    elif address.startswith("tcp://") and ("reset by peer" in text or "EOF" in text):
        why = ("it closed the connection: a scheduler that requires TLS does so to tcp:// clients; use its "
               "tls:// address with --tls-ca-file and --tls-cert")
    else:
        why = f"cannot connect ({_first_line(exc) if text else 'no answer'})"
    return ExecutorError(f"Dask scheduler {address}: {why}")


class DaskExecutor(Executor):
    """``dask.distributed``: a scheduler at ``address``, or a new ``LocalCluster``.

    Before any chunk runs, every worker is asked for its :func:`studies.run.versions.code_versions`
    and a worker that differs from this process is refused (:class:`ExecutorError`, one line
    naming the worker and the difference); a worker that joins later is checked when it is
    first seen, and one that differs is left out (one line on stderr) and never given a chunk
    (every chunk is restricted to the checked workers). Chunks are submitted in bounded
    batches: at most ``prefetch`` per thread of the checked workers are on the scheduler.
    When no checked worker is left for ``worker_timeout`` seconds, :meth:`map_unordered`
    stops with :class:`WorkersLost` (the chunks already yielded are stored by the caller).

    Parameters
    ----------
    address : str, optional
        Scheduler address (``"tls://host:8786"``); without it a ``LocalCluster`` is started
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
    worker_timeout : float
        Seconds without a usable worker before the study stops, > 0
        (default :data:`DEFAULT_WORKER_TIMEOUT`).
    prefetch : int
        Chunks in flight per worker thread, >= 1 (default :data:`DASK_PREFETCH`).
    connect_timeout : float
        Seconds to wait for the scheduler to answer.

    Raises
    ------
    ExecutorError
        The scheduler cannot be reached or refuses the TLS settings, or a worker runs other
        code (one line each).
    """

    kind = "dask"

    def __init__(self, address: str | None = None, *, workers: int | None = None, processes: bool = True,
                 client=None, security=None, worker_timeout: float = DEFAULT_WORKER_TIMEOUT,
                 prefetch: int = DASK_PREFETCH, connect_timeout: float = _CONNECT_TIMEOUT):
        try:
            from distributed import Client, LocalCluster, Security
        except ImportError as exc:  # pragma: no cover - optional dependency
            raise ValueError("executor 'dask' needs dask.distributed: pip install 'ocp-crane[dist]'") from exc
        if isinstance(worker_timeout, bool) or not isinstance(worker_timeout, (int, float)) \
                or not 0 < worker_timeout < float("inf"):
            raise ValueError(f"worker_timeout = {worker_timeout!r} is not allowed: must be a finite number > 0 [s]")
        if isinstance(prefetch, bool) or not isinstance(prefetch, int) or prefetch < 1:
            raise ValueError(f"prefetch = {prefetch!r} is not allowed: must be an integer >= 1")
        self.worker_timeout, self.prefetch = float(worker_timeout), prefetch
        self._own = client is None
        self._cluster = self._client = None
        self.security = None
        if client is not None:
            self._client = client
        elif address:
            if isinstance(security, dict):
                security = Security(tls_ca_file=security.get("tls_ca_file"),
                                    tls_client_cert=security.get("tls_cert"),
                                    tls_client_key=security.get("tls_key"), require_encryption=True)
            try:
                self._client = Client(address, security=security, timeout=connect_timeout)
            except (OSError, TimeoutError, ValueError, TypeError, RuntimeError) as exc:
                # OSError covers ssl.SSLError and Dask's CommClosedError; TypeError and RuntimeError are
                # how Dask reports a tls:// address without TLS settings and TLS settings on tcp://
                raise _connect_error(address, exc, tls=security is not None) from None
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
        from .versions import code_versions

        self.address = address or self._client.scheduler.address
        self.code_versions = code_versions()
        self._checked: dict[str, int] = {}  # worker address -> threads, same code as this process
        self._refused: set[str] = set()
        self._last_check = -float("inf")
        try:
            self._check_workers(first=True)
        except BaseException:
            self.close()
            raise
        self.workers = max(1, len(self._checked))

    @property
    def client(self):
        """The ``distributed.Client`` in use."""
        return self._client

    def _check_workers(self, *, first: bool = False) -> None:
        """Ask workers not seen yet for their code versions; keep those equal to this process's.

        A differing worker raises :class:`ExecutorError` on the first look (before any chunk)
        and is left out, with one line on stderr, when it joins later.
        """
        from .versions import code_versions, version_differences

        self._last_check = time.monotonic()
        present = self._client.scheduler_info(n_workers=-1).get("workers", {})
        for gone in set(self._checked) - set(present):
            del self._checked[gone]
        new = [w for w in present if w not in self._checked and w not in self._refused]
        if not new:
            return
        replies = self._client.run(code_versions, workers=new, on_error="return")
        for worker in new:
            if worker not in replies:  # left while asked: looked at again if it comes back
                continue
            reply = replies[worker]
            if isinstance(reply, BaseException):
                diffs = [f"cannot tell its code version ({_first_line(reply)})"]
            else:
                diffs = version_differences(self.code_versions, reply)
            if not diffs:
                self._checked[worker] = int(present[worker].get("nthreads", 1) or 1)
                continue
            self._refused.add(worker)
            line = (f"Dask worker {worker} runs other code than this client: {'; '.join(diffs)}: start the workers "
                    "from the same source tree and libraries (docs/cluster.md#matching-versions)")
            if first:
                raise ExecutorError(line)
            print(f"warning: {line}; it gets no chunk", file=sys.stderr, flush=True)

    def map_unordered(self, fn, items):
        """Apply ``fn`` to every item on the checked workers, at most ``prefetch`` per thread in flight.

        Raises
        ------
        WorkersLost
            No checked worker for ``worker_timeout`` seconds.
        ExecutorError
            A chunk's workers kept dying (Dask's ``KilledWorker``), or the scheduler was lost.
        """
        from distributed import wait as dask_wait
        from distributed.client import FutureCancelledError

        try:
            from distributed.scheduler import KilledWorker
        except ImportError:  # pragma: no cover - older distributed
            KilledWorker = RuntimeError  # noqa: N806
        items = iter(enumerate(items))
        pending: dict = {}  # future -> (position, item, the workers it may run on)
        exhausted = False
        seen_worker = time.monotonic()
        try:
            while True:
                if time.monotonic() - self._last_check >= _POLL or not pending:
                    try:
                        self._check_workers()
                    except OSError as exc:  # the scheduler is gone or unreachable
                        raise ExecutorError(f"Dask scheduler {self.address}: lost ({_first_line(exc)})") from None
                checked = sorted(self._checked)
                if checked:
                    seen_worker = time.monotonic()
                elif time.monotonic() - seen_worker > self.worker_timeout:
                    raise WorkersLost(f"no Dask worker with this code at {self.address} for {self.worker_timeout:g} s "
                                      f"(all died or left, or none joined; {len(pending)} chunk(s) were in flight)")
                for fut, (pos, item, allowed) in list(pending.items()):  # their workers all left: run elsewhere
                    if checked and not allowed & self._checked.keys() and not fut.done():
                        fut.cancel()
                        del pending[fut]
                        pending[self._client.submit(fn, item, pure=False, workers=checked)] = (pos, item, set(checked))
                limit = self.prefetch * sum(self._checked.values())
                while not exhausted and len(pending) < limit:
                    nxt = next(items, None)
                    if nxt is None:
                        exhausted = True
                        break
                    fut = self._client.submit(fn, nxt[1], pure=False, workers=checked)
                    pending[fut] = (nxt[0], nxt[1], set(checked))
                if not pending:
                    if exhausted:
                        return
                    time.sleep(_POLL)  # no worker yet: wait for one (or the timeout)
                    continue
                try:
                    done, _ = dask_wait(list(pending), timeout=_POLL, return_when="FIRST_COMPLETED")
                except TimeoutError:
                    continue
                done = sorted(done, key=lambda f: pending[f][0])
                finished = [f for f in done if f.status == "finished"]
                fetched = dict(zip(finished, self._client.gather(finished))) if finished else {}  # one round trip
                for fut in done:
                    pos = pending.pop(fut)[0]
                    if fut in fetched:
                        yield pos, fetched.pop(fut)
                        continue
                    try:
                        result = fut.result()  # an error (raised here) or a cancellation
                    except KilledWorker as exc:
                        raise ExecutorError(f"a chunk's Dask workers died while running it, again and again "
                                            f"({_first_line(exc)}): it may need more memory than a worker has") from None
                    except FutureCancelledError:
                        raise ExecutorError(f"Dask scheduler {self.address}: a chunk was cancelled (the scheduler "
                                            "restarted or was lost)") from None
                    yield pos, result
        finally:
            if pending and self._client is not None:
                with contextlib.suppress(Exception):  # closing down: the scheduler may be gone
                    self._client.cancel(list(pending))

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
