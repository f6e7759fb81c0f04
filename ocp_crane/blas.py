"""One BLAS thread inside the package's numerical kernels.

A threaded BLAS splits a product among threads at block boundaries that depend on the
thread count, so a result's last bits would depend on how many threads the machine offers;
on small matrices the threads also only add overhead (measured 70x on a loaded machine).
The plant's matrix exponentials and every OCP solve run with one thread
(:func:`one_thread`), whatever ``OPENBLAS_NUM_THREADS`` says.
"""

from __future__ import annotations

import functools
import threading

__all__ = ["one_thread", "limited"]

_LIBS = []
_DEPTH = threading.local()


def _blas_libraries():
    # scanning the loaded libraries costs ~0.5 ms and threadpoolctl's limit() machinery ~50 us
    # per block: the BLAS controllers are found once (every BLAS the package uses is loaded
    # by ``import ocp_crane``: NumPy's and SciPy's OpenBLAS) and driven directly, a few us
    if not _LIBS:
        from threadpoolctl import ThreadpoolController

        _LIBS.append([lib for lib in ThreadpoolController().lib_controllers if lib.user_api == "blas"])
    return _LIBS[0]


class _OneThread:
    """The context manager of :func:`one_thread`."""

    __slots__ = ("_restore",)

    def __enter__(self):
        depth = getattr(_DEPTH, "n", 0)
        _DEPTH.n = depth + 1
        self._restore = []
        if depth == 0:
            for lib in _blas_libraries():
                n = lib.get_num_threads()
                if n != 1:
                    lib.set_num_threads(1)
                    self._restore.append((lib, n))
        return self

    def __exit__(self, *exc):
        for lib, n in self._restore:
            lib.set_num_threads(n)
        _DEPTH.n -= 1
        return False


def one_thread():
    """BLAS limited to one thread inside the block (restored after); nested blocks cost nothing."""
    return _OneThread()


def limited(method):
    """Decorate ``method`` to run under :func:`one_thread`."""
    @functools.wraps(method)
    def wrapper(*args, **kwargs):
        with _OneThread():
            return method(*args, **kwargs)
    return wrapper
