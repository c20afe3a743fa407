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

LINALG_KINDS = ("xla", "unrolled", "fused")


def cholesky_lower(a: jax.Array) -> jax.Array:
    """Lower Cholesky factor L of a symmetric positive-definite ``a`` (..., n, n), a = L Lᵀ.

    Reads the lower triangle of ``a``, like LAPACK's ``potrf``; n column steps (n static).
    """
    n = a.shape[-1]
    rows = jnp.arange(n)
    factor = jnp.zeros_like(a)
    for j in range(n):
        # column j of a minus sum_k L[:, k] L[j, k] over the columns k < j already filled
        v = a[..., :, j] - jnp.sum(factor * factor[..., j, None, :], axis=-1)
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
        s = b[..., i, :] - jnp.sum(t[..., i, :, None] * x, axis=-2)
        if not unit_diagonal:
            s = s / t[..., i, i, None]
        x = x.at[..., i, :].set(s)
    return x


def dot_general(
    lhs: jax.Array,
    rhs: jax.Array,
    *,
    dimension_numbers,
    precision=None,
    preferred_element_type=None,
    **_: Any,
) -> jax.Array:
    """`lax.dot_general` as a broadcast product and a sum over the contracted axes.

    The result has dot_general's layout (batch axes, then the free axes of ``lhs``, then those
    of ``rhs``). XLA fuses the product and the sum with their neighbours instead of calling a
    matrix-multiply library routine, which pays off for the many tiny products of a physics
    step; every sum is taken in the inputs' (promoted) float type, at full precision.
    """
    (lc, rc), (lb, rb) = dimension_numbers
    lf = [i for i in range(lhs.ndim) if i not in lc and i not in lb]
    rf = [i for i in range(rhs.ndim) if i not in rc and i not in rb]
    dtype = preferred_element_type or jnp.result_type(lhs, rhs)
    lhs = jax.lax.transpose(lhs.astype(dtype), (*lb, *lf, *lc))
    rhs = jax.lax.transpose(rhs.astype(dtype), (*rb, *rf, *rc))
    nb, nlf, nrf, nc = len(lb), len(lf), len(rf), len(lc)
    lhs = jax.lax.expand_dims(lhs, tuple(range(nb + nlf, nb + nlf + nrf)))
    rhs = jax.lax.expand_dims(rhs, tuple(range(nb, nb + nlf)))
    axes = tuple(range(nb + nlf + nrf, nb + nlf + nrf + nc))
    return jnp.sum(lhs * rhs, axis=axes) if axes else lhs * rhs


_TARGETS = (primitives.cholesky_p, primitives.triangular_solve_p)
_FUSED_TARGETS = (*_TARGETS, primitives.dot_general_p)


def _contains_target(jaxpr: core.Jaxpr, targets: tuple) -> bool:
    """Whether ``jaxpr`` or a ``jit`` nested in it has an equation of a primitive in
    ``targets``."""
    for eqn in jaxpr.eqns:
        if eqn.primitive in targets:
            return True
        if eqn.primitive is primitives.jit_p and _contains_target(
            eqn.params["jaxpr"].jaxpr, targets
        ):
            return True
    return False


def _evaluate(jaxpr: core.Jaxpr, consts: list, args: list, targets: tuple) -> list:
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
        elif prim is primitives.dot_general_p and prim in targets:
            outs = [dot_general(*invals, **eqn.params)]
        elif prim is primitives.jit_p and _contains_target(eqn.params["jaxpr"].jaxpr, targets):
            inner = eqn.params["jaxpr"]
            outs = _evaluate(inner.jaxpr, list(inner.consts), invals, targets)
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


def unrolled(fn: Callable, dots: bool = False) -> Callable:
    """``fn`` with every Cholesky factorisation and triangular solve written out (see the module
    docstring), and with ``dots`` every matrix product too (`dot_general`). ``fn`` takes and
    returns pytrees of arrays."""
    targets = _FUSED_TARGETS if dots else _TARGETS

    def wrapped(*args):
        closed, out_shape = jax.make_jaxpr(fn, return_shape=True)(*args)
        flat = jax.tree_util.tree_leaves(args)
        outs = _evaluate(closed.jaxpr, list(closed.consts), flat, targets)
        return jax.tree_util.tree_unflatten(jax.tree_util.tree_structure(out_shape), outs)

    return wrapped


def with_linalg(fn: Callable, kind: str) -> Callable:
    """``fn`` as it is (``"xla"``), `unrolled` (``"unrolled"``), or `unrolled` with its matrix
    products written out too (``"fused"``)."""
    if kind == "xla":
        return fn
    if kind in ("unrolled", "fused"):
        return unrolled(fn, dots=kind == "fused")
    raise ValueError(f"unknown linalg {kind!r}: use one of {', '.join(LINALG_KINDS)}")
