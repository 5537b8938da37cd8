"""glibc malloc settings for the process, made when hopperflow is imported.

The engine's worker threads allocate and free lists of several MB at every neighbor build.

- One arena: with glibc's default of one arena per thread, each worker's arena keeps what
  it freed, and the peak resident memory of a 2-thread run of the shared 40000-grain hopper
  measured 80-100 MB against 70 MB with one arena, at the same speed (the step itself
  allocates nothing big: its scratch is per thread for the thread's life). glibc's
  ``M_ARENA_MAX``, as ``MALLOC_ARENA_MAX`` would set it; that variable, if set, wins, and
  ``HOPPERFLOW_MALLOC_ARENA_MAX=0`` leaves glibc's default.
- Blocks of 2 MiB and more mapped on their own: glibc's default threshold rises with each
  large block freed, after which the lists of each rebuild come from the heap, which then
  keeps what the lists' changing sizes leave free (on the flowing hopper, 1 thread, 5000
  steps: a peak of 1850-2000 B a grain, against 1715 B with the threshold fixed at 2 MiB
  and 1700 B at 1 MiB). The cost is the page faults of the blocks mapped afresh at each
  rebuild: 133000 against 32000 in that run, 0.36 s of system time against 0.23 s in a run
  of 14 s. glibc's ``M_MMAP_THRESHOLD``, as ``MALLOC_MMAP_THRESHOLD_`` would set it; that
  variable, if set, wins, and ``HOPPERFLOW_MALLOC_MMAP_THRESHOLD=0`` leaves glibc's default
  (a value in bytes sets another).

Elsewhere than glibc nothing is done.
"""

from __future__ import annotations

import ctypes
import os

_M_ARENA_MAX = -8  # glibc's malloc.h
_M_MMAP_THRESHOLD = -3
_MMAP_THRESHOLD = 2 << 20


def limit_arenas() -> bool:
    """Set ``M_ARENA_MAX`` (1, or ``HOPPERFLOW_MALLOC_ARENA_MAX``); True if it was set."""
    return _set("MALLOC_ARENA_MAX", "HOPPERFLOW_MALLOC_ARENA_MAX", _M_ARENA_MAX, 1)


def fix_mmap_threshold() -> bool:
    """Set ``M_MMAP_THRESHOLD`` (2 MiB, or ``HOPPERFLOW_MALLOC_MMAP_THRESHOLD``); True if set."""
    return _set("MALLOC_MMAP_THRESHOLD_", "HOPPERFLOW_MALLOC_MMAP_THRESHOLD", _M_MMAP_THRESHOLD,
                _MMAP_THRESHOLD)


def _set(glibc_var: str, our_var: str, param: int, default: int) -> bool:
    """``mallopt(param, value)`` unless glibc's own variable is set; the value is ours from
    the environment (0 or less: leave glibc's default) or ``default``."""
    if glibc_var in os.environ:
        return False
    try:
        n = int(os.environ.get(our_var, str(default)))
    except ValueError:
        n = default
    if n <= 0:
        return False
    try:
        libc = ctypes.CDLL(None)
        mallopt = libc.mallopt
        # gnu_get_libc_version exists only in glibc (musl and others have neither setting).
        libc.gnu_get_libc_version  # noqa: B018
    except (OSError, AttributeError):
        return False
    mallopt.argtypes = [ctypes.c_int, ctypes.c_int]
    mallopt.restype = ctypes.c_int
    return bool(mallopt(param, n))
