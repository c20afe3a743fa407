"""Compile jitted programs ahead, on worker threads, before their first call.

XLA compiles outside Python's GIL, so programs lowered one after another on the calling thread
(tracing holds the GIL) can be compiled at the same time on worker threads, each beside the
tracing of the next and beside the work that runs meanwhile (`AheadOfTime`). Values are
unchanged: each program is the one `jax.jit` would have compiled for the same arguments, and
it goes through JAX's persistent compilation cache the same way.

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
from pathlib import Path
from typing import Any

import jax
import numpy as np

CACHE_ENV = "MJCOMM_JAX_CACHE"
"""The environment variable naming the persistent compilation cache's folder (default
``~/.cache/mjcomm/jax``)."""


def enable_compilation_cache() -> str:
    """Turns on JAX's persistent compilation cache in ``$MJCOMM_JAX_CACHE`` (default
    ``~/.cache/mjcomm/jax``) for every compile over a second, as every ``mjcomm`` command and
    recipe has it: a second process that compiles the same program (a resumed run, the next
    method of a benchmark at the same shapes) loads it instead. Returns the folder."""
    cache = os.environ.get(CACHE_ENV) or str(Path.home() / ".cache" / "mjcomm" / "jax")
    jax.config.update("jax_compilation_cache_dir", cache)
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 1.0)
    jax.config.update("jax_persistent_cache_min_entry_size_bytes", 0)
    return cache


def compile_threads() -> int | None:
    """``MJCOMM_COMPILE_THREADS`` as a number of compile threads (None when unset).

    Raises:
        ConfigError: a value that is not a whole number >= 1.
    """
    from mjcomm.core.config import ConfigError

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


_SHARED: list[ThreadPoolExecutor] = []
_SHARED_LOCK = threading.Lock()


def background_compiles() -> ThreadPoolExecutor:
    """The process's pool of background compile threads (`background_pool`): as many as
    ``MJCOMM_COMPILE_THREADS`` says, else the machine's CPU count (at least 2). Every
    `AheadOfTime` with ``background=True`` compiles on it."""
    with _SHARED_LOCK:
        if not _SHARED:
            workers = compile_threads() or max(2, os.cpu_count() or 2)
            _SHARED.append(background_pool(workers, "compile"))
        return _SHARED[0]


class AheadOfTime:
    """A `jax.jit` function whose compile can start on a worker thread before its first call.

    `start` traces and lowers it for example arguments here and compiles it on a thread, so it
    compiles beside whatever runs next (e.g. the first training chunk's compile). Calls with
    arguments of the same shapes, dtypes and placement run that compiled program; any other
    call runs the plain `jax.jit` function (the compiled program stays for later calls).
    Values are the same either way, and an error the work raises propagates, never retried.

    Args:
        fn: the function (jitted here unless it is a `jax.jit` function already).
        background: compile on the shared pool of lower-priority threads
            (`background_compiles`), for a program that compiles beside work that is waited for
            first (False: on a thread of its own at the caller's priority, the work waited for).
    """

    def __init__(self, fn: Callable, background: bool = False):
        self.jitted = fn if hasattr(fn, "lower") else jax.jit(fn)  # a jitted one stays as it is
        self.background = background
        self._pool: ThreadPoolExecutor | None = None
        self._compiled: Future | None = None
        self._lock = threading.Lock()
        self._call_lock = threading.Lock()
        self._signature: tuple | None = None
        self.fallbacks = 0
        """Calls that ran the plain jit function: their arguments differed from `start`'s."""

    @property
    def started(self) -> bool:
        """Whether `start` compiled a program (calls with its arguments' shapes, dtypes and
        placement run it; others run the plain jit function and count in `fallbacks`)."""
        return self._compiled is not None

    def lower(self, *args: Any):
        return self.jitted.lower(*args)

    def start(self, *args: Any) -> Any:
        """Traces and lowers for ``args`` and starts compiling on a worker thread (the first
        time; later calls only trace, which JAX caches).

        Returns:
            The output's shapes and dtypes for ``args`` (`jax.ShapeDtypeStruct` leaves).
        """
        traced = self.jitted.trace(*args)
        with self._lock:
            if self._compiled is None:
                self._signature = signature(args)
                lowered = traced.lower()
                if self.background:
                    self._compiled = background_compiles().submit(lowered.compile)
                else:
                    self._pool = ThreadPoolExecutor(max_workers=1, thread_name_prefix="compile")
                    self._compiled = self._pool.submit(lowered.compile)
        return traced.out_info

    def ready(self) -> bool:
        """Whether no compile is pending (done, or never started)."""
        return self._compiled is None or self._compiled.done()

    def wait(self) -> float:
        """Waits for the compile `start` began (if any); returns the seconds waited."""
        t0 = time.perf_counter()
        if self._compiled is not None:
            self._compiled.result()
        return time.perf_counter() - t0

    def __call__(self, *args: Any) -> Any:
        if self._compiled is not None:
            compiled = self._compiled.result()
            if self._pool is not None:
                self._pool.shutdown(wait=False)
                self._pool = None
            if signature(args) == self._signature and _placed_as(args, compiled):
                # one call at a time, to its end: a program is shared (e.g. the game's
                # rollouts, `mjcomm.game.episodes`), and two threads running one XLA:CPU
                # executable at once stalled for good (jaxlib 0.10, measured). An error it
                # raises is the work's own, and propagates.
                with self._call_lock:
                    return jax.block_until_ready(compiled(*args))
            self.fallbacks += 1  # other shapes, dtypes or placement than at `start`
        return self.jitted(*args)


def signature(args: Any) -> tuple:
    """The tree structure of ``args`` and every leaf's shape and dtype (Python scalars: their
    JAX dtype), which a compiled program must be called with."""
    leaves, tree = jax.tree_util.tree_flatten(args)
    return tree, tuple(
        (tuple(np.shape(x)), np.dtype(x.dtype) if hasattr(x, "dtype") else type(x)) for x in leaves
    )


def _placed_as(args: Any, compiled: Any) -> bool:
    """Whether every `jax.Array` among ``args`` lies as ``compiled`` expects its input (other
    leaves are placed by the call)."""
    expected, _ = compiled.input_shardings
    leaves = jax.tree_util.tree_leaves(args)
    wanted = jax.tree_util.tree_leaves(expected)
    if len(leaves) != len(wanted):
        return False
    return all(
        not isinstance(x, jax.Array) or x.sharding.is_equivalent_to(w, x.ndim)
        for x, w in zip(leaves, wanted, strict=True)
    )
