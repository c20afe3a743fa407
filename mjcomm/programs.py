"""Compile several jitted programs side by side, then run each.

XLA compiles outside Python's GIL, so programs lowered one after another on the calling thread
(tracing holds the GIL) can be compiled at the same time on worker threads, each beside the
tracing of the next. An evaluation that runs several different rollout programs once each then
waits for about its slowest compile instead of the sum of all of them. Values are unchanged:
each program is the one `jax.jit` would have compiled for the same arguments, and it goes
through JAX's persistent compilation cache the same way.

Compiles that run beside work someone waits for (the training's first chunk, the training
itself) run at a lower CPU priority (`background_pool`), so on a machine of few cores they take
the cycles that work leaves idle instead of slowing it down.
"""

from __future__ import annotations

import os
import threading
import time
from collections.abc import Callable
from concurrent.futures import Future, ThreadPoolExecutor
from typing import Any

import jax
import numpy as np


def compile_threads() -> int | None:
    """``MJCOMM_COMPILE_THREADS`` as a number of compile threads (None when unset).

    Raises:
        ConfigError: a value that is not a whole number >= 1.
    """
    from mjcomm.config import ConfigError

    env = os.environ.get("MJCOMM_COMPILE_THREADS", "").strip()
    if not env:
        return None
    if not env.isdigit() or int(env) < 1:
        raise ConfigError(f"MJCOMM_COMPILE_THREADS={env!r}: set a whole number >= 1 (or unset it)")
    return int(env)


BACKGROUND_NICENESS = 10
"""The nice value of background compile threads (`background_pool`): on Linux each thread has
its own, so a busy foreground thread gets about ten times their CPU share."""


def lower_thread_priority(niceness: int = BACKGROUND_NICENESS) -> None:
    """Lowers the calling thread's CPU priority to ``niceness`` (never raises it).

    Linux schedules each thread with its own nice value (``setpriority`` on the thread's id);
    elsewhere, or where the call is refused, this does nothing.
    """
    try:
        tid = threading.get_native_id()
        current = os.getpriority(os.PRIO_PROCESS, tid)
        if current < niceness:
            os.setpriority(os.PRIO_PROCESS, tid, niceness)
    except (AttributeError, OSError):
        pass


def background_pool(workers: int, name: str) -> ThreadPoolExecutor:
    """A thread pool whose threads run at `BACKGROUND_NICENESS` (see `lower_thread_priority`)."""
    return ThreadPoolExecutor(
        max_workers=workers, thread_name_prefix=name, initializer=lower_thread_priority
    )


def abstract(tree: Any) -> Any:
    """``tree`` with every leaf replaced by its `jax.ShapeDtypeStruct` (shape and dtype only)."""
    return jax.tree_util.tree_map(lambda x: jax.ShapeDtypeStruct(np.shape(x), x.dtype), tree)


class Programs:
    """A batch of jitted programs, each compiled on a worker thread as soon as it is lowered.

    Usage::

        with Programs() as programs:
            a = programs.add(jax.jit(f), x)
            b = programs.add(jax.jit(g), y, z)
            fx, gyz = programs.run(a), programs.run(b)   # host values

    The compiles run in the background (`background_pool`). A program may be lowered for
    `jax.ShapeDtypeStruct` placeholders of some leading arguments
    (values that do not exist yet, e.g. parameters still training) and run later on the real
    ones: ``programs.add(jax.jit(f), x_like, y)`` then ``programs.run(handle, x)``.

    Attributes:
        seconds: {handle: {"compile_wait_s", "run_s"}} for every program run so far: seconds
            `run` waited for its compile (0 when it was done), then ran it (outputs fetched).

    Args:
        workers: compile threads (default: ``MJCOMM_COMPILE_THREADS`` if set, else the
            machine's CPU count, at least 2; 1 compiles one program at a time).
    """

    def __init__(self, workers: int | None = None):
        workers = workers or compile_threads() or max(2, os.cpu_count() or 2)
        self._pool = background_pool(workers, "compile")
        self._compiled: list[Future] = []
        self._args: list[tuple | None] = []
        self.seconds: dict[int, dict[str, float]] = {}

    def add(self, fn: Callable, *args: Any) -> int:
        """Traces and lowers ``fn`` (a `jax.jit` function) for ``args`` here, queues its compile.

        Returns:
            A handle for `run`.
        """
        lowered = fn.lower(*args)
        self._compiled.append(self._pool.submit(lowered.compile))
        self._args.append(args)
        return len(self._args) - 1

    def done(self, handle: int | None = None) -> bool:
        """Whether the program's compile (every program's, when None) has finished."""
        if handle is None:
            return all(f.done() for f in self._compiled)
        return self._compiled[handle].done()

    def run(self, handle: int, *leading: Any) -> Any:
        """Waits for the program's compile, runs it once and returns the outputs on the host
        (numpy). Its arguments are ``leading`` in place of the first ones given to `add`, then
        the rest of those; they are released afterwards.

        Raises:
            ValueError: the program has already run.
            TypeError: ``leading`` of other shapes or dtypes than the placeholders at `add`.
        """
        args = self._args[handle]
        if args is None:
            raise ValueError(f"program {handle} has already run: add it again to rerun it")
        t0 = time.perf_counter()
        compiled = self._compiled[handle].result()
        t1 = time.perf_counter()
        out = jax.device_get(compiled(*leading, *args[len(leading) :]))
        self.seconds[handle] = {"compile_wait_s": t1 - t0, "run_s": time.perf_counter() - t1}
        self._args[handle] = None
        return out

    def close(self) -> None:
        """Waits for queued compiles and stops the worker threads."""
        self._pool.shutdown(wait=True)

    def __enter__(self) -> Programs:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


class AheadOfTime:
    """A `jax.jit` function whose compile can start on a worker thread before its first call.

    `start` traces and lowers it for example arguments here and compiles it on a thread, so it
    compiles beside whatever runs next (e.g. the first training chunk's compile). Calls with
    arguments of the same shapes, dtypes and placement run that compiled program; any other
    call falls back to the plain `jax.jit` function. Values are the same either way.

    Args:
        fn: the function (jitted here unless it is a `jax.jit` function already).
        background: compile at a lower CPU priority (`background_pool`), for a program that
            compiles beside work that is waited for first (False: the work waited for).
    """

    def __init__(self, fn: Callable, background: bool = False):
        self.jitted = fn if hasattr(fn, "lower") else jax.jit(fn)  # a jitted one stays as it is
        self.background = background
        self._pool: ThreadPoolExecutor | None = None
        self._compiled: Future | None = None

    @property
    def started(self) -> bool:
        """Whether calls run the program compiled by `start` (False before it or after a
        call with other arguments fell back to the plain jit function)."""
        return self._compiled is not None

    def lower(self, *args: Any):
        return self.jitted.lower(*args)

    def start(self, *args: Any) -> None:
        """Lowers for ``args`` and starts compiling on a worker thread (once)."""
        if self._compiled is None:
            lowered = self.jitted.lower(*args)
            self._pool = (
                background_pool(1, "compile")
                if self.background
                else ThreadPoolExecutor(max_workers=1, thread_name_prefix="compile")
            )
            self._compiled = self._pool.submit(lowered.compile)

    def __call__(self, *args: Any) -> Any:
        if self._compiled is not None:
            compiled = self._compiled.result()
            if self._pool is not None:
                self._pool.shutdown(wait=False)
                self._pool = None
            try:
                return compiled(*args)
            except (TypeError, ValueError):  # other shapes, dtypes or shardings than at start
                self._compiled = None
        return self.jitted(*args)
