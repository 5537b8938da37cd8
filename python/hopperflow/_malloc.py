"""One glibc malloc arena for the process, set when hopperflow is imported.

The engine's worker threads allocate and free lists of several MB at every neighbor build.
With glibc's default of one arena per thread, each worker's arena keeps what it freed, and
the peak resident memory of a 2-thread run of the shared 40000-grain hopper measured
80-100 MB against 70 MB with one arena, at the same speed (the step itself allocates
nothing big: its scratch is per thread for the thread's life). The setting is glibc's
``M_ARENA_MAX``, as the environment variable ``MALLOC_ARENA_MAX`` would set it; that variable,
if set, wins, and ``HOPPERFLOW_MALLOC_ARENA_MAX=0`` leaves glibc's default. Elsewhere than
glibc nothing is done.
"""

from __future__ import annotations

import ctypes
import os

_M_ARENA_MAX = -8  # glibc's malloc.h


def limit_arenas() -> bool:
    """Set ``M_ARENA_MAX`` (1, or ``HOPPERFLOW_MALLOC_ARENA_MAX``); True if it was set."""
    if "MALLOC_ARENA_MAX" in os.environ:
        return False
    try:
        n = int(os.environ.get("HOPPERFLOW_MALLOC_ARENA_MAX", "1"))
    except ValueError:
        n = 1
    if n <= 0:
        return False
    try:
        libc = ctypes.CDLL(None)
        mallopt = libc.mallopt
        # gnu_get_libc_version exists only in glibc (musl and others have no M_ARENA_MAX).
        libc.gnu_get_libc_version  # noqa: B018
    except (OSError, AttributeError):
        return False
    mallopt.argtypes = [ctypes.c_int, ctypes.c_int]
    mallopt.restype = ctypes.c_int
    return bool(mallopt(_M_ARENA_MAX, n))
