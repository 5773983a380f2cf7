"""The compiled backend's entry points: the numba kernel of `sim.kernel` when numba can be
imported, its thread count, and one line on stderr when it cannot (the numpy step runs then).

numba is imported on first use, not when `sim` is imported, so a process that only reads
truss files never pays for it.
"""

from __future__ import annotations

import sys
from types import ModuleType

MAX_DEGREE = 129  # beams per joint the kernel sums in numpy's order (its pairwise block + 1)
_kernel: ModuleType | None = None
_failure: str | None = None


def _load() -> ModuleType | None:
    global _kernel, _failure
    if _kernel is None and _failure is None:
        try:
            from sim import kernel

            _kernel = kernel
        except ImportError as e:  # numba missing, or built for another numpy
            _failure = str(e)
            print(
                f"truss sim: numba cannot be imported ({_failure}); using the numpy step",
                file=sys.stderr,
            )
    return _kernel


def available() -> bool:
    """Whether the compiled kernel can run in this process."""
    return _load() is not None


def kernels() -> ModuleType:
    """The kernel module (`advance_serial`, `advance_parallel`); requires `available()`."""
    k = _load()
    if k is None:
        raise RuntimeError(f"the compiled simulator is unavailable: {_failure}")
    return k


def threads() -> int:
    """Threads the compiled kernel spreads designs over in this thread of this process."""
    if not available():
        return 1
    import numba

    return int(numba.get_num_threads())


def set_threads(n: int) -> None:
    """Use at most n threads (at least 1, at most numba's NUMBA_NUM_THREADS) from now on,
    in the calling thread. A process pool's workers call this with cores // workers so that
    workers x threads <= cores. (NUMBA_NUM_THREADS itself must not change once numba's
    threads run: numba refuses to compile then.)"""
    if available():
        import numba

        numba.set_num_threads(max(1, min(int(n), numba.config.NUMBA_NUM_THREADS)))
