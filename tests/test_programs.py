"""Programs compiled ahead on worker threads give what `jax.jit` gives."""

import os
import threading

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mjcomm.programs import AheadOfTime


def test_ahead_of_time_matches_jit_and_gives_its_output_shapes():
    """`AheadOfTime.start` returns the output's shapes for placeholders; the call then runs the
    program compiled ahead on the real arguments and gives what `jax.jit` gives."""

    def g(x, y):
        return {"dot": jnp.tanh(x) @ y, "max": jnp.max(y, axis=0)}

    x = jnp.linspace(-1.0, 1.0, 12).reshape(3, 4)
    y = jnp.arange(8.0).reshape(4, 2)
    ahead = AheadOfTime(g, background=True)
    shapes = ahead.start(jax.ShapeDtypeStruct(x.shape, x.dtype), y)
    assert shapes["dot"].shape == (3, 2) and shapes["max"].shape == (2,)
    assert ahead.wait() >= 0.0 and ahead.ready()
    got, want = ahead(x, y), jax.jit(g)(x, y)
    assert ahead.started  # no fall back to the plain jit function
    for key in ("dot", "max"):
        np.testing.assert_array_equal(np.asarray(got[key]), np.asarray(want[key]))
    np.testing.assert_array_equal(
        np.asarray(ahead(x[:2], y)["dot"]), np.asarray(g(x[:2], y)["dot"])
    )
    assert not ahead.started  # other shapes: the plain jit function


def test_compile_threads_from_the_environment(monkeypatch):
    from mjcomm.config import ConfigError
    from mjcomm.programs import compile_threads

    monkeypatch.delenv("MJCOMM_COMPILE_THREADS", raising=False)
    assert compile_threads() is None
    monkeypatch.setenv("MJCOMM_COMPILE_THREADS", "3")
    assert compile_threads() == 3
    for bad in ("0", "two", "-1"):
        monkeypatch.setenv("MJCOMM_COMPILE_THREADS", bad)
        with pytest.raises(ConfigError, match="MJCOMM_COMPILE_THREADS"):
            compile_threads()


@pytest.mark.skipif(not hasattr(os, "setpriority"), reason="per-thread nice values: Linux")
def test_background_compiles_run_at_a_lower_priority_than_the_caller():
    """`background_pool` threads take the nice value `BACKGROUND_NICENESS`; the calling thread
    keeps its own (Linux gives each thread its own nice value)."""
    from mjcomm import programs as P

    def own_niceness():
        return os.getpriority(os.PRIO_PROCESS, threading.get_native_id())

    before = own_niceness()
    with P.background_pool(1, "test") as pool:
        assert pool.submit(own_niceness).result() == max(before, P.BACKGROUND_NICENESS)
    ahead = P.AheadOfTime(lambda x: x + 1, background=True)
    ahead.start(jnp.zeros(3))  # compiles on the shared background pool
    pool = P.background_compiles()
    assert pool.submit(own_niceness).result() == max(before, P.BACKGROUND_NICENESS)
    np.testing.assert_array_equal(ahead(jnp.zeros(3)), np.ones(3))
    assert own_niceness() == before
