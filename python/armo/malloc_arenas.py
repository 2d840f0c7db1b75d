"""Fewer glibc malloc arenas for long fits: :func:`limit_malloc_arenas`.

glibc gives each thread that allocates concurrently its own heap ("arena"), up to 8 per core.
A fit allocates from many threads (the core's rayon workers, the batch runner's threads) and
frees in others, and the arenas' free space fragments: measured on the session path
(bench/RESULTS.md), the resident set rose by about 200 MB in the first batches and then crept
up by 1–4 kB per frame for the rest of the session; with two arenas the level fell by about
200 MB but the creep stayed; with one arena it stayed flat from the first batches on, and the
fit was no slower (the core allocates little inside its loops). ``armo-fit`` therefore limits the arenas when it starts (before any thread
exists), unless ``MALLOC_ARENA_MAX`` is set, which glibc itself reads and which wins. Python
programs and notebooks can call this function first thing, or set the variable.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import os
import sys

__all__ = ["limit_malloc_arenas", "DEFAULT_ARENAS"]

#: Arenas allowed by ``armo-fit``.
DEFAULT_ARENAS = 1

# mallopt's parameter number for the arena limit (malloc.h: #define M_ARENA_MAX -8).
_M_ARENA_MAX = -8


def limit_malloc_arenas(arenas: int = DEFAULT_ARENAS) -> bool:
    """Asks glibc to create at most ``arenas`` malloc arenas from now on (threads created
    later share them). Does nothing where ``MALLOC_ARENA_MAX`` is set or the C library is not
    glibc (macOS, Windows, musl).

    Returns:
        whether the limit was set.
    """
    if arenas < 1:
        raise ValueError(f"arenas must be at least 1, got {arenas}")
    if os.environ.get("MALLOC_ARENA_MAX") or not sys.platform.startswith("linux"):
        return False
    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6")
        mallopt = libc.mallopt
    except (OSError, AttributeError):
        return False  # not glibc
    mallopt.argtypes = [ctypes.c_int, ctypes.c_int]
    mallopt.restype = ctypes.c_int
    return bool(mallopt(_M_ARENA_MAX, int(arenas)))
