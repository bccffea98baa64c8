"""The process heap: giving glibc's freed pages back to the OS."""

import ctypes


def release_freed_memory() -> None:
    """Give the heap's freed pages back to the OS (glibc keeps large freed temporaries otherwise).

    Building a renderer makes ~100 MB of full-frame temporaries; glibc's raised mmap threshold
    leaves them in the heap, so RSS would stay ~90 MB above what the renderer holds. No-op elsewhere.
    """
    try:
        ctypes.CDLL("libc.so.6").malloc_trim(0)
    except (OSError, AttributeError):
        pass
