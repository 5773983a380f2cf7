"""Run a benchmark on one simulator backend: every Simulator built inside `backend(name)`
(in this process and in worker processes started inside it) uses that backend."""

from __future__ import annotations

import os
from collections.abc import Iterator
from contextlib import contextmanager

from sim import compiled


@contextmanager
def backend(name: str, threads: int | None = None) -> Iterator[None]:
    """Use backend `name` ("compiled" or "numpy"), the compiled one on `threads` threads
    (default: every core), restoring the previous settings afterwards."""
    old = os.environ.get("TRUSS_SIM_BACKEND")
    os.environ["TRUSS_SIM_BACKEND"] = name
    compiled.set_threads(threads or os.cpu_count() or 1)
    try:
        yield
    finally:
        if old is None:
            os.environ.pop("TRUSS_SIM_BACKEND", None)
        else:
            os.environ["TRUSS_SIM_BACKEND"] = old
        compiled.set_threads(os.cpu_count() or 1)


def plural(n: int, word: str) -> str:
    """ "1 thread", "2 threads"."""
    return f"{n} {word}{'s' if n != 1 else ''}"
