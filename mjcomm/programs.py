"""Compile several jitted programs side by side, then run each.

XLA compiles outside Python's GIL, so programs lowered one after another on the calling thread
(tracing holds the GIL) can be compiled at the same time on worker threads, each beside the
tracing of the next. An evaluation that runs several different rollout programs once each then
waits for about its slowest compile instead of the sum of all of them. Values are unchanged:
each program is the one `jax.jit` would have compiled for the same arguments, and it goes
through JAX's persistent compilation cache the same way.
"""

from __future__ import annotations

import os
from collections.abc import Callable
from concurrent.futures import Future, ThreadPoolExecutor
from typing import Any

import jax


class Programs:
    """A batch of jitted programs, each compiled on a worker thread as soon as it is lowered.

    Usage::

        with Programs() as programs:
            a = programs.add(jax.jit(f), x)
            b = programs.add(jax.jit(g), y, z)
            fx, gyz = programs.run(a), programs.run(b)   # host values

    Args:
        workers: compile threads (default: the machine's CPU count, at least 2).
    """

    def __init__(self, workers: int | None = None):
        self._pool = ThreadPoolExecutor(max_workers=workers or max(2, os.cpu_count() or 2))
        self._compiled: list[Future] = []
        self._args: list[tuple | None] = []

    def add(self, fn: Callable, *args: Any) -> int:
        """Traces and lowers ``fn`` (a `jax.jit` function) for ``args`` here, queues its compile.

        Returns:
            A handle for `run`.
        """
        lowered = fn.lower(*args)
        self._compiled.append(self._pool.submit(lowered.compile))
        self._args.append(args)
        return len(self._args) - 1

    def run(self, handle: int) -> Any:
        """Waits for the program's compile, runs it on its arguments once and returns the
        outputs on the host (numpy). The arguments are released afterwards."""
        args = self._args[handle]
        if args is None:
            raise ValueError(f"program {handle} has already run: add it again to rerun it")
        compiled = self._compiled[handle].result()
        out = jax.device_get(compiled(*args))
        self._args[handle] = None
        return out

    def close(self) -> None:
        """Waits for queued compiles and stops the worker threads."""
        self._pool.shutdown(wait=True)

    def __enter__(self) -> Programs:
        return self

    def __exit__(self, *exc) -> None:
        self.close()
