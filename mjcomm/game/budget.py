"""The rules count the sender episodes a method rolls out: the benchmark's enforced budget.

``with count_episodes() as count: method.train(task, keys)`` counts every episode the physics
plays while the block runs, through every path of the rules: `mjcomm.game.rules.play` (and so
``generate``, the training loss, the evaluation's episodes) counts each episode it rolls out,
and `mjcomm.game.envs.GestureEnv.step` each episode at its first step. The count is taken on
the host by a callback that the programs traced inside the block carry (`tally`): one per
batch of episodes, however the batch is vmapped, scanned or differentiated. Programs traced
outside a block carry none, so their numbers, speed and compilation cache are unchanged (an
executable with a host callback is never written to JAX's persistent compilation cache). The
block clears JAX's caches and mjcomm's compiled programs (`forget_on_entry`) on entry, so that
no program traced before it runs uncounted inside it. The callback adds an exact zero, so
numbers inside and outside agree up to float rounding (XLA fuses the operations around a
callback differently: in a test, the last bit of a loss after a few gradient steps). A
program traced inside a block and run after it counts nothing more (the block's count is
closed).

A method that builds its physics from other code than mjcomm's (its own `mjx.step` loop)
escapes the count; the benchmark's protocol (`docs/benchmark.md`) forbids that.
"""

from __future__ import annotations

import contextlib
import functools
import threading
from collections.abc import Callable, Iterator

import jax
import jax.numpy as jnp
import numpy as np


class EpisodeCount:
    """Sender episodes counted so far in one `count_episodes` block (read ``episodes``)."""

    def __init__(self) -> None:
        self.episodes = 0
        self.closed = False
        self._lock = threading.Lock()

    def add(self, n: int) -> None:
        """Adds ``n`` episodes unless the block has ended (called from the host callback,
        possibly on XLA's threads)."""
        with self._lock:
            if not self.closed:
                self.episodes += int(n)

    def close(self) -> None:
        """Ends the count: later episodes (of programs traced in the block) are not added."""
        with self._lock:
            self.closed = True


_ACTIVE: EpisodeCount | None = None


def counting() -> bool:
    """Whether a `count_episodes` block is open: programs traced now carry the count."""
    return _ACTIVE is not None


_FORGET: list[Callable[[], None]] = []
"""What `count_episodes` calls on entry besides `jax.clear_caches`: the caches of compiled
programs that modules keep themselves (`forget_on_entry`)."""


def forget_on_entry(forget: Callable[[], None]) -> None:
    """Registers ``forget`` (it drops a module's own compiled programs) for `count_episodes` to
    call on entry, so that none of them runs uncounted inside the block."""
    _FORGET.append(forget)


def _forget_programs() -> None:
    """Clears JAX's caches and the registered program caches, so that what runs next is traced
    anew (with the count when a block is open)."""
    jax.clear_caches()
    for forget in _FORGET:
        forget()


@contextlib.contextmanager
def count_episodes() -> Iterator[EpisodeCount]:
    """Counts the sender episodes rolled out while the block runs (see the module's docstring).

    Block on the results of the work inside the block (`jax.block_until_ready`) before it
    ends: what has not run by then is not counted. ``count.episodes`` is final after the block.

    Raises:
        RuntimeError: a block opened inside another.
    """
    global _ACTIVE
    if _ACTIVE is not None:
        raise RuntimeError("count_episodes blocks cannot nest")
    count = EpisodeCount()
    _forget_programs()
    _ACTIVE = count
    try:
        yield count
    finally:
        _ACTIVE = None
        count.close()


def _host_tally(
    count: EpisodeCount, values: np.ndarray, started: np.ndarray | None = None
) -> np.ndarray:
    count.add(np.size(values) if started is None else np.count_nonzero(started))
    return np.zeros(np.shape(values), np.asarray(values).dtype)


def tally(values: jax.Array, started: jax.Array | None = None) -> jax.Array:
    """Zeros like ``values`` that count episodes into the open block's count when computed.

    Call it only while `counting` (it raises otherwise) and add the result to every output of
    the episodes (`add_zeros`): XLA drops a callback whose result nothing reads, so the count
    must reach whatever the caller keeps. ``values`` is a batch's per-episode output, so that
    the count follows the episodes and runs once per batch. Each element of ``values`` is one
    episode, or with ``started`` (the shape of ``values``, true where an episode starts) each
    true element. Under `jax.vmap` the callback sees the whole batch at once; it carries no
    gradient (its inputs are held by `jax.lax.stop_gradient`).

    Raises:
        RuntimeError: no `count_episodes` block is open.
    """
    if _ACTIVE is None:
        raise RuntimeError("tally outside a count_episodes block: check counting() first")
    host = functools.partial(_host_tally, _ACTIVE)
    args = [jax.lax.stop_gradient(values)]
    if started is not None:
        args.append(jax.lax.stop_gradient(started))
    shape = jax.ShapeDtypeStruct(jnp.shape(values), jnp.result_type(values))
    return jax.pure_callback(host, shape, *args, vmap_method="broadcast_all")


def add_zeros(tree, zeros: jax.Array):
    """``tree`` with ``zeros`` (the shape of each leaf's leading axes, e.g. (B,)) added to every
    leaf, broadcast over its trailing axes: the same values, each now depending on the count."""

    def add(x):
        z = jnp.reshape(zeros, jnp.shape(zeros) + (1,) * (jnp.ndim(x) - jnp.ndim(zeros)))
        return x + z.astype(jnp.result_type(x))

    return jax.tree_util.tree_map(add, tree)
