"""One BLAS thread inside the package's numerical kernels.

A threaded BLAS splits a product among threads at block boundaries that depend on the
thread count, so a result's last bits would depend on how many threads the machine offers;
on small matrices the threads also only add overhead (measured 70x on a loaded machine).
The plant's matrix exponentials and every OCP solve run with one thread
(:func:`one_thread`), whatever ``OPENBLAS_NUM_THREADS`` says.
"""

from __future__ import annotations

import contextlib
import functools
import threading

__all__ = ["one_thread", "limited"]

_CONTROLLER = []
_DEPTH = threading.local()


def _controller():
    # threadpool_limits() rescans the loaded libraries on every call (~0.5 ms); one
    # controller, scanned once, makes a limit cost microseconds
    if not _CONTROLLER:
        from threadpoolctl import ThreadpoolController

        _CONTROLLER.append(ThreadpoolController())
    return _CONTROLLER[0]


@contextlib.contextmanager
def one_thread():
    """BLAS limited to one thread inside the block (restored after); nested blocks cost nothing."""
    depth = getattr(_DEPTH, "n", 0)
    if depth:
        _DEPTH.n = depth + 1
        try:
            yield
        finally:
            _DEPTH.n = depth
        return
    with _controller().limit(limits=1, user_api="blas"):
        _DEPTH.n = 1
        try:
            yield
        finally:
            _DEPTH.n = 0


def limited(method):
    """Decorate ``method`` to run under :func:`one_thread`."""
    @functools.wraps(method)
    def wrapper(*args, **kwargs):
        with one_thread():
            return method(*args, **kwargs)
    return wrapper
