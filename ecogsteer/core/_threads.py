"""BLAS thread counts chosen by the entry points of ecogsteer (:func:`blas_limit`, :func:`one_blas_thread`).

Used by the propagation engine (:mod:`ecogsteer.core._engine`), the stability tests, steering,
reachability and the estimators.
"""

from __future__ import annotations


_CONTROLLER = []


def blas_limit(limits: int = 1):
    """Context manager: at most ``limits`` BLAS threads inside, the previous counts restored after.

    The entry points of estimation and steering choose their own thread counts
    with it (``propagate``, :func:`one_blas_thread`): their products are
    small or batched, and extra BLAS threads only add hand-offs (on the 2-core
    benchmark machine one 128-channel window fit ran several times slower
    with OpenBLAS's default of two threads).  threadpoolctl's
    ``ThreadpoolController`` (scanning the loaded libraries costs ~1.5 ms)
    is reused while no module has been imported since it was made (a new
    module may have loaded another BLAS, e.g. SciPy's own OpenBLAS): a limit
    then costs ~20 µs.
    """
    import sys

    if not _CONTROLLER or _CONTROLLER[0][0] != len(sys.modules):
        from threadpoolctl import ThreadpoolController

        ctl = ThreadpoolController()
        _CONTROLLER[:] = [(len(sys.modules), ctl)]  # counted after the imports it made
    return _CONTROLLER[0][1].limit(limits=limits, user_api="blas")


def one_blas_thread(fn):
    """Decorator: run ``fn`` under :func:`blas_limit` ``(1)`` (same signature and docstring)."""
    import functools

    @functools.wraps(fn)
    def wrapper(*args, **kwargs):
        with blas_limit(1):
            return fn(*args, **kwargs)

    return wrapper
