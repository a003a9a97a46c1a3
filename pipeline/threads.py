"""How many numba threads the analysis kernels of this (Python) thread use.

Public API
----------
- :func:`resolve_threads` : an explicit thread count validated, or this thread's current numba
  setting.
- :func:`numba_threads` : context manager that runs a block with that many numba threads and
  restores the previous setting.
- :func:`serial_twin`, :func:`threaded` : a ``parallel=True`` kernel compiled without it, and
  the one of the two this thread should call.

Why
---
numba sizes its thread pool once per process from ``NUMBA_NUM_THREADS`` (default: every core),
and every ``parallel=True`` kernel then forks that many threads. A Dask worker started with
``--nthreads 1`` on each of the machine's cores therefore ran ``cores x cores`` threads
(issue 13). numba's :func:`numba.set_num_threads` is *local to the calling Python thread*, so a
worker's task thread can limit itself without touching other tasks:

- set ``NUMBA_NUM_THREADS=1`` in each worker's environment (one worker per core), or
- pass ``n_threads`` to the public entry points (:func:`pipeline.analysis.analyse_session`,
  :func:`pipeline.align.align_features`, :func:`pipeline.hmm.forward_viterbi`), or wrap the call
  in :func:`numba_threads`.

``n_threads=None`` keeps whatever this thread already has (``NUMBA_NUM_THREADS`` unless changed).
Every kernel is compiled with ``nogil=True``, so a worker's event loop (or another task thread)
runs while a kernel computes. The thread count never changes a result: every parallel kernel
splits work by rows or column blocks whose arithmetic does not depend on the split.

A ``parallel=True`` kernel costs several times a plain one to compile, and numba compiles every
kernel a kernel calls, taken branch or not; a night's worker runs one thread. Each parallel
kernel, and each kernel that calls one, has a :func:`serial_twin` (``prange`` runs as ``range``,
the calls go to the callees' twins: the same arithmetic in the same order), which
:func:`threaded` picks where this thread has one thread or the caller does not thread its steps.
"""

from __future__ import annotations

import types
from contextlib import contextmanager

import numba

from pipeline.errors import ParameterError

__all__ = ["resolve_threads", "numba_threads", "serial_twin", "threaded"]


def resolve_threads(n_threads: int | None = None) -> int:
    """The numba thread count to use.

    Parameters
    ----------
    n_threads : int >= 1 or None
        Explicit count; capped at ``numba.config.NUMBA_NUM_THREADS`` (the pool numba started
        with cannot grow). ``None``: this Python thread's current setting
        (:func:`numba.get_num_threads`, ``NUMBA_NUM_THREADS`` unless changed).

    Returns
    -------
    int
    """
    if n_threads is None:
        return int(numba.get_num_threads())
    if isinstance(n_threads, bool) or not isinstance(n_threads, int) or n_threads < 1:
        raise ParameterError(f"n_threads={n_threads!r}, must be an int >= 1 or None")
    return min(int(n_threads), int(numba.config.NUMBA_NUM_THREADS))


@contextmanager
def numba_threads(n_threads: int | None = None):
    """Run the block with ``n_threads`` numba threads in this Python thread (None: unchanged).

    Yields the count in use; the previous setting is restored on exit, also on error.
    """
    n = resolve_threads(n_threads)
    before = int(numba.get_num_threads())
    if n != before:
        numba.set_num_threads(n)
    try:
        yield n
    finally:
        if n != before:
            numba.set_num_threads(before)


#: kernel -> its serial twin (filled by :func:`serial_twin`, read by :func:`threaded`)
_TWINS: dict = {}


def serial_twin(kernel, calls: dict | None = None, **options):
    """``kernel`` (a numba dispatcher) compiled without ``parallel``, cached under its own name
    (``<name>_serial``: numba names a cache by the function's qualified name and line), calling
    ``calls`` (name -> dispatcher: the serial twins of the kernels it calls, so that none of
    them is compiled with ``parallel=True`` either) in place of the module's. With ``calls`` its
    globals are the module's as they are now: make such twins at the end of the module.
    ``options``: its other flags (``cache=True, nogil=True`` always). :func:`threaded` finds it."""
    f = kernel.py_func
    env = {**f.__globals__, **calls} if calls else f.__globals__
    twin = types.FunctionType(f.__code__, env, f"{f.__name__}_serial", f.__defaults__, f.__closure__)
    twin.__qualname__ = f"{f.__qualname__}_serial"
    twin.__module__ = f.__module__
    twin.__doc__ = f.__doc__
    _TWINS[kernel] = numba.njit(cache=True, nogil=True, **options)(twin)
    return _TWINS[kernel]


def threaded(kernel, parallel: bool | None = None):
    """``kernel``'s :func:`serial_twin` where this Python thread runs numba on one thread (or,
    given, where ``parallel`` is false: the kernel's threaded branch is not taken), else
    ``kernel``."""
    if parallel is None:
        parallel = numba.get_num_threads() > 1
    return kernel if parallel else _TWINS[kernel]
