"""Worker processes for the multistart and the robustness replays: one setup, one stop.

Both run CPU-bound work (IPOPT, replays) in a ``ProcessPoolExecutor`` over the cores. The
rules that make a stopped command leave nothing behind live here, once:

- a worker uses one BLAS thread (the pool already fills the cores);
- it ignores SIGINT: a Ctrl-C on the terminal reaches the whole process group, and the
  parent, not every worker with a traceback, decides what happens;
- SIGTERM and SIGHUP end it at once, even inside C code (IPOPT): the parent's Python
  handlers, inherited through fork, would only run when the worker's solve returned;
- Linux sends it SIGTERM when its parent dies, even by SIGKILL, so none is orphaned;
- :func:`terminate` stops a pool now: pending work cancelled, running workers ended.
"""

from __future__ import annotations

import signal


def init_worker() -> None:
    """Call first in every pool worker (the pool's ``initializer``)."""
    from . import limit_blas_threads

    limit_blas_threads(1)
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_DFL)
    signal.signal(signal.SIGHUP, signal.SIG_DFL)
    try:
        import ctypes

        ctypes.CDLL("libc.so.6", use_errno=True).prctl(1, signal.SIGTERM)  # PR_SET_PDEATHSIG
    except (OSError, AttributeError):
        pass  # not Linux: terminate() on the way out still applies


def terminate(pool) -> None:
    """Stop a ``ProcessPoolExecutor`` now (concurrent.futures has no public way before
    Python 3.14 to end workers in the middle of a task)."""
    procs = list((getattr(pool, "_processes", None) or {}).values())
    pool.shutdown(wait=False, cancel_futures=True)
    for proc in procs:
        if proc.is_alive():
            proc.terminate()
    for proc in procs:
        proc.join(timeout=2.0)
