"""Programs compiled ahead on worker threads give what `jax.jit` gives."""

import os
import threading

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mjcomm.core.programs import AheadOfTime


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
    assert ahead.fallbacks == 0
    np.testing.assert_array_equal(
        np.asarray(ahead(x[:2], y)["dot"]), np.asarray(g(x[:2], y)["dot"])
    )
    assert ahead.fallbacks == 1  # other shapes: the plain jit function
    ahead(x, y)
    assert ahead.started and ahead.fallbacks == 1  # the compiled program stays for its shapes


def test_an_error_raised_while_the_program_runs_propagates_and_is_not_run_again():
    """A TypeError or ValueError raised by the compiled program's call (arguments as at
    `start`) is the work's: it propagates, the plain jit function does not run the work a
    second time, and the compiled program is kept."""
    from concurrent.futures import Future

    runs = []

    def host(x):
        runs.append(1)
        return x

    def g(x):
        return jax.pure_callback(host, jax.ShapeDtypeStruct(x.shape, x.dtype), x)

    ahead = AheadOfTime(g)
    x = jnp.ones(3)
    ahead.start(x)
    ahead.wait()
    real = ahead._compiled.result()

    class Broken:
        input_shardings = real.input_shardings

        def __call__(self, *args):
            raise ValueError("the work's own error")

    broken = Future()
    broken.set_result(Broken())
    ahead._compiled = broken
    with pytest.raises(ValueError, match="the work's own error"):
        ahead(x)
    assert runs == [] and ahead.started and ahead.fallbacks == 0


def test_compile_threads_from_the_environment(monkeypatch):
    from mjcomm.core.config import ConfigError
    from mjcomm.core.programs import compile_threads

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
    from mjcomm.core import programs as P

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


STALL = r"""
import mjcomm  # first: its XLA flags
import jax, jax.numpy as jnp
key = jax.random.PRNGKey(0)
a = jnp.tril(jax.random.normal(key, (16384, 8, 8))) + 8 * jnp.eye(8)
b = jax.random.normal(key, (16384, 8, 1))
big = jax.random.normal(key, (1024, 1024))

@jax.jit
def f(a, b, big):  # four independent batched LAPACK solves, each after a parallel kernel
    outs = [
        jax.scipy.linalg.solve_triangular(a * jnp.sin(big * (i + 1)).sum(), b, lower=True)
        for i in range(4)
    ]
    return sum(o.sum() for o in outs)

for _ in range(50):
    f(a, b, big).block_until_ready()
print("done")
"""


def test_independent_batched_solves_do_not_stall_xla_cpu():
    """Without ``--xla_cpu_enable_concurrency_optimized_scheduler=false`` (set by `import
    mjcomm` on jaxlib 0.10) this program stalls for good at 0% CPU on 2 cores: XLA:CPU runs
    the solves at once on its intra-op threads, each splits its batch over those threads and
    waits, and no thread is left to do the work (measured: every run of 20 calls stalled)."""
    import subprocess
    import sys

    env = {k: v for k, v in os.environ.items() if k != "XLA_FLAGS"}
    proc = subprocess.run(
        [sys.executable, "-c", STALL], env=env, capture_output=True, text=True, timeout=60
    )
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert proc.stdout.strip().endswith("done")


def test_the_compilation_cache_is_the_environments_folder_in_every_recipe(tmp_path):
    """`enable_compilation_cache` points JAX's persistent cache at ``$MJCOMM_JAX_CACHE``, and a
    program that compiles for over a second is loaded from it by the next process (a cache hit,
    as a resumed GPU call or a benchmark's next method finds it)."""
    import math
    import os
    import subprocess
    import sys

    code = (  # the hits counted from JAX's compiler log, whoever else listens to it
        "import logging, mjcomm, jax, jax.numpy as jnp\n"
        "from mjcomm.core.programs import enable_compilation_cache\n"
        "hits = []\n"
        "class Hits(logging.Handler):\n"
        "    def emit(self, r): hits.append('cache hit' in r.getMessage())\n"
        "log = logging.getLogger('jax._src.compiler')\n"
        "log.addHandler(Hits()); log.setLevel(logging.DEBUG)\n"
        "print(enable_compilation_cache() == jax.config.jax_compilation_cache_dir)\n"
        "jax.config.update('jax_persistent_cache_min_compile_time_secs', 0.0)\n"
        "print(float(jax.jit(lambda x: jnp.sin(x) * 3)(jnp.ones(4)).sum()), any(hits))\n"
    )
    env = dict(os.environ, MJCOMM_JAX_CACHE=str(tmp_path / "cache"))
    runs = [
        subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True)
        for _ in range(2)
    ]
    for run in runs:
        assert run.returncode == 0, run.stderr[-2000:]
        assert run.stdout.split()[0] == "True"
    assert any((tmp_path / "cache").iterdir())
    (_, value, hit), (_, value_again, hit_again) = (r.stdout.split() for r in runs)
    assert value == value_again and abs(float(value) - 12 * math.sin(1.0)) < 1e-5
    assert hit == "False" and hit_again == "True"  # compiled, then loaded
