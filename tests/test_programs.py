"""Programs compiled side by side give what `jax.jit` gives, once each."""

import os
import threading

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mjcomm.programs import Programs


def test_programs_match_jit_and_run_once():
    def f(x):
        return jnp.cumsum(jnp.sin(x) * 3.0)

    def g(x, y):
        return {"dot": x @ y, "max": jnp.max(y, axis=0)}

    x = jnp.linspace(0.0, 1.0, 7)
    y = jnp.arange(21.0).reshape(7, 3)
    with Programs(workers=2) as programs:
        a = programs.add(jax.jit(f), x)
        b = programs.add(jax.jit(g), x, y)
        out_b, out_a = programs.run(b), programs.run(a)  # in any order
        with pytest.raises(ValueError, match="already run"):
            programs.run(a)
    assert isinstance(out_a, np.ndarray)
    np.testing.assert_array_equal(out_a, np.asarray(jax.jit(f)(x)))
    expected = jax.jit(g)(x, y)
    for key in ("dot", "max"):
        np.testing.assert_array_equal(out_b[key], np.asarray(expected[key]))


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


def test_a_program_lowered_for_placeholders_runs_on_the_real_arguments():
    def f(x, y):
        return jnp.tanh(x) @ y

    x = jnp.linspace(-1.0, 1.0, 12).reshape(3, 4)
    y = jnp.arange(8.0).reshape(4, 2)
    with Programs(workers=1) as programs:
        a = programs.add(jax.jit(f), jax.ShapeDtypeStruct(x.shape, x.dtype), y)
        b = programs.add(jax.jit(f), jax.ShapeDtypeStruct(x.shape, x.dtype), y)
        np.testing.assert_array_equal(programs.run(a, x), np.asarray(jax.jit(f)(x, y)))
        assert set(programs.seconds[a]) == {"compile_wait_s", "run_s"} and programs.done(a)
        with pytest.raises(TypeError):
            programs.run(b, x[:2])  # not the placeholder's shape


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
    ahead.start(jnp.zeros(3))
    assert ahead._pool.submit(own_niceness).result() == max(before, P.BACKGROUND_NICENESS)
    np.testing.assert_array_equal(ahead(jnp.zeros(3)), np.ones(3))
    assert own_niceness() == before
