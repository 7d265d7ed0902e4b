"""Worker processes never outlive their parent.

``die_with_parent`` is the initializer of every process pool a stage starts (simulate's
``ProcessPoolExecutor``, the label search's and the evaluation's ``multiprocessing.Pool``). When the parent
dies, even by ``SIGKILL`` (which runs no cleanup), each worker is ended within about a second:

- on Linux by the kernel: ``prctl(PR_SET_PDEATHSIG, SIGKILL)``, set through ``ctypes`` from libc;
- elsewhere (and on Linux as a second line) by a daemon thread that watches ``os.getppid()`` once a second.

The parent may already be gone when the worker runs its initializer (a race the prctl cannot see): the
initializer compares ``os.getppid()`` with the parent's pid passed in and exits at once if they differ.
"""
from __future__ import annotations

import ctypes
import ctypes.util
import os
import signal
import sys
import threading

PR_SET_PDEATHSIG = 1
WATCH_PERIOD_S = 1.0


def _prctl_pdeathsig(sig: int) -> bool:
    if not sys.platform.startswith("linux"):
        return False
    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6", use_errno=True)
        return libc.prctl(PR_SET_PDEATHSIG, int(sig), 0, 0, 0) == 0
    except (OSError, AttributeError):
        return False


def _watch(parent_pid: int, period_s: float) -> None:
    ev = threading.Event()
    while not ev.wait(period_s):
        if os.getppid() != parent_pid:
            os._exit(1)


def die_with_parent(parent_pid: int, period_s: float = WATCH_PERIOD_S) -> None:
    """Pool initializer: make this worker exit when the process ``parent_pid`` dies."""
    _prctl_pdeathsig(signal.SIGKILL)
    if os.getppid() != parent_pid:        # parent died before the prctl took effect
        os._exit(1)
    threading.Thread(target=_watch, args=(parent_pid, period_s), daemon=True,
                     name="die-with-parent").start()


def pool_initargs() -> tuple[int]:
    """``initargs`` for :func:`die_with_parent`, evaluated in the parent."""
    return (os.getpid(),)
