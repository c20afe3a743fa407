"""`mjcomm.physics.batchlast`: a function evaluated with the batch as every intermediate's last axis
gives the values and gradients of plain `jax.vmap`."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from numpy.testing import assert_allclose

from mjcomm.physics import batchlast as BL


@pytest.fixture(scope="module")
def x64():
    with jax.enable_x64(True):
        yield


def example(x, y, s):
    """One example: x (3, 4), y (4,), s () exercise every rule and the fallback."""

    @jax.jit
    def inner(a):  # a nested jit is evaluated batch-last too
        return jnp.sin(a) * 2.0

    w = jnp.asarray(np.arange(12.0).reshape(3, 4))  # an unbatched operand
    a = x * w + y  # elementwise, broadcast_in_dim
    b = a.T @ jnp.cos(a)  # transpose, dot_general (the fallback)
    c = jnp.reshape(b, (2, 8))[:, 1:7:2]  # reshape, strided slice
    d = jnp.pad(c, ((1, 0), (0, 2)), constant_values=0.5)  # pad
    e = jnp.tile(d, (2, 1))  # tile
    parts = jnp.split(a, [1, 3], axis=0)  # split
    f = jnp.concatenate([parts[2], parts[0]], axis=0) + jnp.stack([y, y], axis=0)  # stack
    g = jnp.where(s > 0.0, f, -f)  # select_n with a scalar predicate
    h = jnp.cumsum(inner(g), axis=1)  # nested jit; cumsum (the fallback)
    return jnp.sum(e, axis=0), jnp.max(h, axis=1) + jnp.sqrt(jnp.abs(s) + 1.0), s * 3.0


def inputs(rng, *batch):
    return (
        jnp.asarray(rng.normal(size=(*batch, 3, 4))),
        jnp.asarray(rng.normal(size=(*batch, 4))),
        jnp.asarray(rng.normal(size=batch)),
    )


def test_values_and_gradients_equal_vmap(x64):
    rng = np.random.default_rng(0)
    args = inputs(rng, 5)
    fn = BL.batch_last(example)
    for want, got in zip(jax.vmap(example)(*args), jax.jit(jax.vmap(fn))(*args), strict=True):
        assert_allclose(got, want, rtol=1e-12, atol=1e-12)

    def loss(f, *a):
        return sum(jnp.sum(jnp.sin(o * (i + 1))) for i, o in enumerate(jax.vmap(f)(*a)))

    want = jax.grad(lambda *a: loss(example, *a), argnums=(0, 1, 2))(*args)
    got = jax.jit(jax.grad(lambda *a: loss(fn, *a), argnums=(0, 1, 2)))(*args)
    for w, g in zip(want, got, strict=True):
        assert_allclose(g, w, rtol=1e-10, atol=1e-12)


def test_nested_vmap_unbatched_argument_and_one_example(x64):
    rng = np.random.default_rng(1)
    x, y, s = inputs(rng, 2, 3)  # a population of 2, a batch of 3
    fn = BL.batch_last(example)
    y0 = y[0, 0]  # the same for every example: unbatched under both vmaps

    def both(f):
        return jax.vmap(jax.vmap(f, in_axes=(0, None, 0)), in_axes=(0, None, 0))(x, y0, s)

    for want, got in zip(both(example), jax.jit(lambda: both(fn))(), strict=True):
        assert_allclose(got, want, rtol=1e-12, atol=1e-12)
    for want, got in zip(example(x[0, 0], y0, s[0, 0]), fn(x[0, 0], y0, s[0, 0]), strict=True):
        assert_allclose(got, want, rtol=1e-12, atol=1e-12)


def test_closing_over_a_traced_value_is_refused():
    @jax.jit
    def outer(x, shift):
        return jax.vmap(BL.batch_last(lambda v: v + shift))(x)

    with pytest.raises(ValueError, match="closes over traced values"):
        outer(jnp.ones((3, 2)), 1.0)
