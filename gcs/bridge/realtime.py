"""Keep the ground station's loop timing steady.

* BLAS threads: numpy/scipy's OpenBLAS wakes worker threads even for 4x4 products; on a small
  machine their spin-up shows as 5-20 ms stalls of the loop. :func:`single_thread_blas` sets every
  loaded OpenBLAS to one thread (found through /proc/self/maps, called through ctypes); setting
  ``OPENBLAS_NUM_THREADS=1`` before starting Python does the same.
* The garbage collector: :func:`freeze_heap` moves long-lived objects (sympy formulas, tables) to
  the permanent generation so that a full collection never walks them during the flight.
* Scheduling (``tvgf fly --realtime``, opt-in): :func:`realtime_priority` asks the kernel for
  SCHED_RR so that other processes on a busy machine cannot delay a tick. Measured with 100
  vehicles at 50 Hz and another process keeping one of the 2 cores busy: loop p99 25.9 ms at
  normal priority, 21.8 ms with it. It needs root, CAP_SYS_NICE or an RLIMIT_RTPRIO limit; when
  refused the run goes on at normal priority and says so. The kernel's RT throttling
  (sched_rt_runtime_us) still leaves other tasks 5 % of each CPU.
"""
from __future__ import annotations

import ctypes
import gc
import os

_SYMBOLS = ("scipy_openblas_set_num_threads64_", "scipy_openblas_set_num_threads_64_",
            "scipy_openblas_set_num_threads", "openblas_set_num_threads64_", "openblas_set_num_threads")


def single_thread_blas() -> int:
    """Set every loaded OpenBLAS library to 1 thread; returns how many were set."""
    try:
        with open("/proc/self/maps") as fh:
            paths = {ln.split()[-1] for ln in fh if "openblas" in ln.lower() and ln.strip().endswith(".so")
                     or ("openblas" in ln.lower() and ".so" in ln)}
    except OSError:
        return 0
    done = 0
    for p in paths:
        if not p.startswith("/"):
            continue
        try:
            lib = ctypes.CDLL(p)
        except OSError:
            continue
        for sym in _SYMBOLS:
            fn = getattr(lib, sym, None)
            if fn is not None:
                try:
                    fn(ctypes.c_int(1))
                    done += 1
                except Exception:
                    pass
                break
    return done


def freeze_heap() -> None:
    gc.collect()
    gc.freeze()


def realtime_priority(priority: int = 10) -> str:
    """Put this process under SCHED_RR at ``priority``; returns what it got, in words."""
    try:
        os.sched_setscheduler(0, os.SCHED_RR, os.sched_param(priority))
    except (AttributeError, PermissionError, OSError) as exc:
        why = "not permitted" if isinstance(exc, PermissionError) else type(exc).__name__
        return f"normal priority (SCHED_RR refused: {why})"
    return f"SCHED_RR priority {priority}"
