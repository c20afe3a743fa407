"""Small dense linear algebra as plain array code, put in place of XLA's Cholesky and triangular
solves inside a traced function such as `mjx.step` (config key ``linalg = "unrolled"``).

`mjx.step` of a dense-matrix arm factorises the mass matrix (and, with ``implicitfast``, the
mass matrix plus the damping term) and solves with the factors at every physics step. XLA
lowers those to library calls (cuSOLVER's batched ``potrf`` and ``trsm`` on a GPU), which for
a batch of many 12 × 12 matrices cost a large share of a step (`mjcomm bench --profile`). Here
each factorisation and solve is written out as n steps of ordinary array operations, which XLA
fuses with the rest of the step. The values are those of the library calls up to float
rounding (tested against them in float64).

`unrolled` is a function transform: it traces a function to a jaxpr and evaluates that jaxpr
with ``cholesky`` and ``triangular_solve`` equations replaced by `cholesky_lower` and
`triangular_solve`, entering only the nested ``jit`` calls that contain them. The result is an
ordinary traceable function, so ``jax.grad``, ``jax.vmap``, ``lax.scan`` and
``jax.checkpoint`` apply to it as to the original. No global state is changed.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import jax
import jax.numpy as jnp
from jax.extend import core
from jax.extend.core import primitives

LINALG_KINDS = ("xla", "unrolled")


def cholesky_lower(a: jax.Array) -> jax.Array:
    """Lower Cholesky factor L of a symmetric positive-definite ``a`` (..., n, n), a = L Lᵀ.

    Reads the lower triangle of ``a``, like LAPACK's ``potrf``; n column steps (n static).
    """
    n = a.shape[-1]
    rows = jnp.arange(n)
    factor = jnp.zeros_like(a)
    for j in range(n):
        # column j of a minus sum_k L[:, k] L[j, k] over the columns k < j already filled
        v = a[..., :, j] - jnp.einsum("...ik,...k->...i", factor, factor[..., j, :])
        pivot = jnp.sqrt(v[..., j : j + 1])
        factor = factor.at[..., :, j].set(jnp.where(rows >= j, v / pivot, 0.0))
    return factor


def triangular_solve(
    a: jax.Array,
    b: jax.Array,
    *,
    left_side: bool,
    lower: bool,
    transpose_a: bool,
    conjugate_a: bool,
    unit_diagonal: bool,
) -> jax.Array:
    """X with op(a) X = b, a (..., n, n) triangular, b (..., n, m): `lax.linalg.triangular_solve`
    for ``left_side=True``, by n steps of substitution. Only the triangle ``lower`` names is
    read."""
    if not left_side:
        raise NotImplementedError("triangular_solve: only left_side=True is written out")
    a = jnp.tril(a) if lower else jnp.triu(a)
    t = jnp.swapaxes(a, -1, -2) if transpose_a else a
    if conjugate_a:
        t = jnp.conj(t)
    forward = lower != transpose_a  # t is lower triangular: solve from the first row
    n = t.shape[-1]
    x = jnp.zeros(b.shape, jnp.result_type(t, b))
    for i in range(n) if forward else reversed(range(n)):
        s = b[..., i, :] - jnp.einsum("...k,...km->...m", t[..., i, :], x)
        if not unit_diagonal:
            s = s / t[..., i, i, None]
        x = x.at[..., i, :].set(s)
    return x


_TARGETS = (primitives.cholesky_p, primitives.triangular_solve_p)


def _contains_target(jaxpr: core.Jaxpr) -> bool:
    """Whether ``jaxpr`` or a ``jit`` nested in it has a Cholesky or triangular solve."""
    for eqn in jaxpr.eqns:
        if eqn.primitive in _TARGETS:
            return True
        if eqn.primitive is primitives.jit_p and _contains_target(eqn.params["jaxpr"].jaxpr):
            return True
    return False


def _evaluate(jaxpr: core.Jaxpr, consts: list, args: list) -> list:
    env: dict[Any, Any] = {}

    def read(v):
        return v.val if isinstance(v, core.Literal) else env[v]

    env.update(zip(jaxpr.constvars, consts, strict=True))
    env.update(zip(jaxpr.invars, args, strict=True))
    for eqn in jaxpr.eqns:
        invals = [read(v) for v in eqn.invars]
        prim = eqn.primitive
        if prim is primitives.cholesky_p:
            outs = [cholesky_lower(*invals)]
        elif prim is primitives.triangular_solve_p:
            outs = [triangular_solve(*invals, **eqn.params)]
        elif prim is primitives.jit_p and _contains_target(eqn.params["jaxpr"].jaxpr):
            inner = eqn.params["jaxpr"]
            outs = _evaluate(inner.jaxpr, list(inner.consts), invals)
        else:
            params = prim.get_bind_params(eqn.params)
            subfuns = ()
            if isinstance(params, tuple):  # older JAX: (subfuns, params)
                subfuns, params = params
            with eqn.ctx.manager:
                outs = prim.bind(*subfuns, *invals, **params)
            if not prim.multiple_results:
                outs = [outs]
        env.update(zip(eqn.outvars, outs, strict=True))
    return [read(v) for v in jaxpr.outvars]


def unrolled(fn: Callable) -> Callable:
    """``fn`` with every Cholesky factorisation and triangular solve written out (see the module
    docstring). ``fn`` takes and returns pytrees of arrays."""

    def wrapped(*args):
        closed, out_shape = jax.make_jaxpr(fn, return_shape=True)(*args)
        flat = jax.tree_util.tree_leaves(args)
        outs = _evaluate(closed.jaxpr, list(closed.consts), flat)
        return jax.tree_util.tree_unflatten(jax.tree_util.tree_structure(out_shape), outs)

    return wrapped


def with_linalg(fn: Callable, kind: str) -> Callable:
    """``fn`` as it is (``"xla"``) or `unrolled` (``"unrolled"``)."""
    if kind == "xla":
        return fn
    if kind == "unrolled":
        return unrolled(fn)
    raise ValueError(f"unknown linalg {kind!r}: use one of {', '.join(LINALG_KINDS)}")
