"""Small dense linear algebra and indexing as plain array code, put in place of XLA's library
calls and scatters inside a traced function such as `mjx.step` (config key ``linalg``).

`mjx.step` of a dense-matrix arm factorises the mass matrix (and, with ``implicitfast``, the
mass matrix plus the damping term) and solves with the factors at every physics step. XLA
lowers those to library calls (cuSOLVER's batched ``potrf`` and ``trsm`` on a GPU), which for
a batch of many 12 × 12 matrices cost a large share of a step (`mjcomm bench --profile`).

- ``"unrolled"``: each factorisation and solve is written out as n steps of ordinary array
  operations, which XLA fuses with the rest of the step. Entries are taken apart by one
  `lax.split` per matrix, whose transpose is one concatenation (entry-by-entry indexing would
  transpose to one pad of the whole matrix per entry, all summed: on one H100 that one fusion
  took 42% of a training step).
- ``"fused"``: that, and also every matrix product (`dot_general`, else a cuBLAS call per tiny
  product) as a broadcast product and a sum; every gather with constant indices as pieces of
  one split (reverse mode then concatenates instead of running an atomic scatter-add); every
  small scatter with constant indices as a product with a one-hot matrix; every array that
  several slices read as pieces of splits (reverse mode again concatenates instead of summing
  one pad of the whole array per slice). Index arithmetic that depends on constants alone is
  folded first, so that the indices are known when the function is traced.
- ``"fused_batch_last"``: the ``fused`` function run, once vmapped, with the batch as the last
  axis of every intermediate (`mjcomm.physics.batchlast`), so that taking small matrices apart and
  putting them back together moves contiguous batch vectors instead of strided entries.

The values are those of the library calls up to float rounding (tested against them in
float64).

`unrolled` is a function transform: it traces a function to a jaxpr and evaluates that jaxpr
with those equations replaced, entering only the nested ``jit`` calls that contain them. The
result is an ordinary traceable function, so ``jax.grad``, ``jax.vmap``, ``lax.scan`` and
``jax.checkpoint`` apply to it as to the original. No global state is changed.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from jax.extend import core
from jax.extend.core import primitives

from mjcomm.physics.batchlast import batch_last
from mjcomm.physics.jaxprs import bind, bind_params

LINALG_KINDS = ("xla", "unrolled", "fused", "fused_batch_last")


def _parts(x: jax.Array, axis: int) -> list[jax.Array]:
    """The slices of ``x`` along ``axis``, that axis dropped, by one `lax.split`.

    Reverse mode turns a split into one concatenation; indexing the same entries one by one
    would turn into one pad of the whole of ``x`` per entry, all summed (quadratic work).
    """
    axis = axis % x.ndim
    return [jnp.squeeze(p, axis) for p in jax.lax.split(x, [1] * x.shape[axis], axis=axis)]


def cholesky_lower(a: jax.Array) -> jax.Array:
    """Lower Cholesky factor L of a symmetric positive-definite ``a`` (..., n, n), a = L Lᵀ.

    Reads the lower triangle of ``a``, like LAPACK's ``potrf``; n column steps (n static).
    """
    n = a.shape[-1]
    rows = jnp.arange(n)
    a_columns = _parts(a, -1)  # column j of a, each (..., n)
    columns: list[jax.Array] = []  # columns of L, each (..., n); stacked at the end
    entries: list[list[jax.Array]] = []  # entries[k][j] = L[j, k], each (..., 1)
    for j in range(n):
        # column j of a minus sum_k L[:, k] L[j, k] over the columns k < j already filled
        v = a_columns[j]
        for column, entry in zip(columns, entries, strict=True):
            v = v - column * entry[j]
        pivot = jnp.sqrt(_parts(v, -1)[j])[..., None]
        column = jnp.where(rows >= j, v / pivot, 0.0)
        columns.append(column)
        entries.append([e[..., None] for e in _parts(column, -1)])
    return jnp.stack(columns, axis=-1)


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
    t_entries = [_parts(row, -1) for row in _parts(t, -2)]  # t_entries[i][k] = t[..., i, k]
    b_rows = _parts(b, -2)
    solved: dict[int, jax.Array] = {}  # row i of X, each (..., m)
    for i in range(n) if forward else reversed(range(n)):
        s = b_rows[i]
        for k, row in solved.items():
            s = s - t_entries[i][k][..., None] * row
        if not unit_diagonal:
            s = s / t_entries[i][i][..., None]
        solved[i] = s.astype(jnp.result_type(t, b))
    return jnp.stack([solved[i] for i in range(n)], axis=-2)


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


_MAX_ONE_HOT = 4096
"""Most entries a scatter's one-hot matrix may have for it to be written out."""

_MAX_SEGMENTS = 64
"""Most contiguous runs a gather's index map may have for it to be written out as pieces."""


def _on_host():
    """Where trace-time evaluation runs: the host CPU (compiling tiny programs for it is cheap)."""
    return jax.default_device(jax.devices("cpu")[0])


def _is_traced(x: Any) -> bool:
    return isinstance(x, jax.core.Tracer)


def _gather_as_pieces(operand: jax.Array, indices: Any, params: dict) -> jax.Array | None:
    """A gather with concrete ``indices`` as a concatenation of contiguous runs of the
    flattened operand (pieces of one split, see `_SliceGrid`), or None where that does not
    apply (fill values, too many runs).

    Reverse mode turns a gather into a scatter-add, which a GPU runs as its own kernel with
    atomic adds; the transpose of this one is a concatenation, which XLA fuses like any
    elementwise op."""
    size = int(np.prod(operand.shape))
    if size == 0 or size >= 2**30:
        return None
    with jax.ensure_compile_time_eval(), _on_host():
        source = jnp.arange(size, dtype=jnp.int32).reshape(operand.shape)
        taken = np.asarray(primitives.gather_p.bind(source, indices, **params))
        shifted = np.asarray(primitives.gather_p.bind(source + size, indices, **params))
    if taken.size == 0 or not (shifted - taken == size).all():
        return None  # some output is a fill value, not an operand element
    flat_taken = taken.ravel()
    breaks = np.flatnonzero(np.diff(flat_taken) != 1) + 1
    starts = [0, *breaks.tolist()]
    ends = [*breaks.tolist(), flat_taken.size]
    if len(starts) > _MAX_SEGMENTS:
        return None
    # each run as a [first, last) range of the flattened operand
    runs = [
        ((int(flat_taken[a]),), (int(flat_taken[a]) + b - a,))
        for a, b in zip(starts, ends, strict=True)
    ]
    grid, flat = _SliceGrid((size,), runs), operand.reshape(-1)
    pieces = [grid.slice(flat, first, last) for first, last in runs]
    out = pieces[0] if len(pieces) == 1 else jax.lax.concatenate(pieces, 0)
    return out.reshape(taken.shape)


def _one_hot(fn: Callable, n: int, dtype) -> np.ndarray:
    """The (out, n) matrix of a linear ``fn`` of a flat (n,) vector, from the basis vectors."""
    with jax.ensure_compile_time_eval(), _on_host():
        columns = jax.vmap(fn)(jnp.eye(n, dtype=dtype))
    return np.asarray(columns).reshape(n, -1).T


def _matvec(matrix: np.ndarray, x: jax.Array) -> jax.Array:
    """``matrix @ x`` for a concrete (out, n) matrix, as a broadcast product and a sum."""
    return jnp.sum(jnp.asarray(matrix, x.dtype) * x[None, :], axis=-1)


def _scatter_as_one_hot(
    prim, operand: jax.Array, indices: np.ndarray, updates: jax.Array, params: dict
) -> jax.Array | None:
    """A scatter or scatter-add with concrete ``indices`` as a product with a one-hot matrix,
    or None where that does not apply (large, or a scatter that writes one place twice)."""
    n, u = int(np.prod(operand.shape)), int(np.prod(updates.shape))
    if n * u > _MAX_ONE_HOT or n == 0 or u == 0:
        return None
    dtype = jnp.result_type(operand, updates)
    if not jnp.issubdtype(dtype, jnp.inexact):
        return None

    def spread(flat_updates):
        zeros = jnp.zeros(operand.shape, dtype)
        return prim.bind(zeros, indices, flat_updates.reshape(updates.shape), **params).ravel()

    spreads = _one_hot(spread, u, dtype)  # (n, u)
    added = _matvec(spreads, updates.reshape(-1).astype(dtype))
    if prim is primitives.scatter_add_p:
        return operand + added.reshape(operand.shape)
    hits = spreads.sum(axis=1)
    if (hits > 1).any():
        return None  # which update lands is unspecified
    with jax.ensure_compile_time_eval(), _on_host():
        kept = primitives.scatter_p.bind(
            jnp.ones(operand.shape, dtype), indices, jnp.zeros(updates.shape, dtype), **params
        )
    kept = np.asarray(kept)
    return operand * jnp.asarray(kept, dtype) + added.reshape(operand.shape)


def _broadcast_in_dim(x, *, shape, broadcast_dimensions, **_):
    placed = [1] * len(shape)
    for axis, size in zip(broadcast_dimensions, np.shape(x), strict=True):
        placed[axis] = size
    return np.broadcast_to(np.reshape(x, placed), shape)


def _iota(*, dtype, shape, dimension, **_):
    along = np.arange(shape[dimension], dtype=dtype)
    return np.broadcast_to(
        along.reshape([-1 if i == dimension else 1 for i in range(len(shape))]), shape
    )


def _reshape(x, *, new_sizes, dimensions=None, **_):
    if dimensions is not None:
        raise ValueError("a reshape that also transposes is left to JAX")
    return np.reshape(x, new_sizes)


def _select_n(which, *cases):
    if np.asarray(which).dtype == bool:
        return np.where(which, cases[1], cases[0])
    return np.choose(np.asarray(which, dtype=np.int64), cases)


_NUMPY_RULES: dict[Any, Callable] = {
    primitives.broadcast_in_dim_p: _broadcast_in_dim,
    primitives.iota_p: _iota,
    primitives.select_n_p: _select_n,
    primitives.add_p: np.add,
    primitives.sub_p: np.subtract,
    primitives.mul_p: np.multiply,
    primitives.neg_p: np.negative,
    primitives.lt_p: np.less,
    primitives.le_p: np.less_equal,
    primitives.gt_p: np.greater,
    primitives.ge_p: np.greater_equal,
    primitives.eq_p: np.equal,
    primitives.ne_p: np.not_equal,
    primitives.squeeze_p: lambda x, *, dimensions: np.squeeze(x, axis=tuple(dimensions)),
    primitives.convert_element_type_p: lambda x, *, new_dtype, **_: np.asarray(x).astype(new_dtype),
    primitives.reshape_p: _reshape,
    primitives.concatenate_p: lambda *xs, dimension: np.concatenate(xs, axis=dimension),
    primitives.transpose_p: lambda x, *, permutation: np.transpose(x, permutation),
    primitives.copy_p: lambda x: np.array(x),
    primitives.slice_p: lambda x, *, start_indices, limit_indices, strides=None: np.asarray(x)[
        tuple(
            slice(a, b, c)
            for a, b, c in zip(
                start_indices, limit_indices, strides or [1] * len(start_indices), strict=True
            )
        )
    ],
}
"""NumPy versions of the primitives that index arithmetic on constants uses, for folding it at
trace time without compiling each operation for the device."""


def _fold(eqn, invals: list) -> list:
    """The outputs of an equation whose inputs are all concrete, computed at trace time: in
    NumPy where a rule exists and gives the expected shape and dtype, else by JAX."""
    rule = _NUMPY_RULES.get(eqn.primitive)
    if rule is not None and not eqn.primitive.multiple_results:
        try:
            out = np.asarray(rule(*[np.asarray(x) for x in invals], **eqn.params))
        except (TypeError, ValueError, IndexError):
            out = None
        aval = eqn.outvars[0].aval
        if out is not None and out.shape == aval.shape and out.dtype == aval.dtype:
            return [out]
    with jax.ensure_compile_time_eval(), _on_host():
        return bind(eqn, invals)


_TARGETS = (primitives.cholesky_p, primitives.triangular_solve_p)
_INDEXING = (primitives.gather_p, primitives.scatter_p, primitives.scatter_add_p)
_FUSED_TARGETS = (*_TARGETS, primitives.dot_general_p, *_INDEXING)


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


_MAX_CELLS = 1024
"""Most pieces an array that several slices read may be split into (see `_SliceGrid`)."""


class _SliceGrid:
    """The pieces of one array that several slices read, cut by splits.

    Along every axis that some slice cuts, the array is split at every slice's start and limit
    (once, at the first slice); a slice is then its pieces, concatenated. Reverse mode turns
    the splits into concatenations of the pieces' cotangents, where slices of the same array
    would each pad to the whole array and all be summed.

    Args:
        shape: the array's shape.
        ranges: (start, limit) index tuples of every slice that will be taken.
    """

    def __init__(self, shape: tuple, ranges: list[tuple[tuple, tuple]]) -> None:
        self.cuts: dict[int, list[int]] = {}  # axis -> sorted cut points, 0 and size included
        for axis, size in enumerate(shape):
            points = {0, size}
            for start, limit in ranges:
                points |= {start[axis], limit[axis]}
            if points != {0, size}:
                self.cuts[axis] = sorted(points)
        self.n_cells = int(np.prod([len(p) - 1 for p in self.cuts.values()]))
        self.cells: dict[tuple, jax.Array] | None = None  # piece index per cut axis -> piece

    def slice(self, x: jax.Array, start: tuple, limit: tuple) -> jax.Array:
        """``x[start:limit]`` from the pieces (``x`` is the array the grid was made for)."""
        if self.cells is None:
            cells = {(): x}
            for axis, points in self.cuts.items():
                sizes = np.diff(points).tolist()
                cells = {
                    key + (i,): part
                    for key, cell in cells.items()
                    for i, part in enumerate(jax.lax.split(cell, sizes, axis=axis))
                }
            self.cells = cells
        axes = list(self.cuts)
        ranges = [range(self.cuts[a].index(start[a]), self.cuts[a].index(limit[a])) for a in axes]

        def assemble(key: tuple, depth: int) -> jax.Array:
            if depth == len(axes):
                return self.cells[key]
            parts = [assemble(key + (i,), depth + 1) for i in ranges[depth]]
            return parts[0] if len(parts) == 1 else jax.lax.concatenate(parts, axes[depth])

        return assemble((), 0)


def _slice_grids(jaxpr: core.Jaxpr) -> dict:
    """{variable: its `_SliceGrid`} for every variable of ``jaxpr`` that two or more
    unit-stride slices read."""
    readers: dict[Any, list] = {}
    for eqn in jaxpr.eqns:
        if eqn.primitive is not primitives.slice_p or not isinstance(eqn.invars[0], core.Var):
            continue
        strides = eqn.params.get("strides")
        if strides is None or all(s == 1 for s in strides):
            readers.setdefault(eqn.invars[0], []).append(eqn)
    grids = {
        v: _SliceGrid(
            v.aval.shape, [(e.params["start_indices"], e.params["limit_indices"]) for e in eqns]
        )
        for v, eqns in readers.items()
        if len(eqns) >= 2
    }
    return {v: g for v, g in grids.items() if g.n_cells <= _MAX_CELLS}


def _evaluate(jaxpr: core.Jaxpr, consts: list, args: list, targets: tuple) -> list:
    env: dict[Any, Any] = {}
    indexing = primitives.gather_p in targets  # fused: also fold constants, write out indexing

    def read(v):
        return v.val if isinstance(v, core.Literal) else env[v]

    env.update(zip(jaxpr.constvars, consts, strict=True))
    env.update(zip(jaxpr.invars, args, strict=True))
    grids = _slice_grids(jaxpr) if indexing else {}
    for eqn in jaxpr.eqns:
        invals = [read(v) for v in eqn.invars]
        prim = eqn.primitive
        foldable = indexing and not any(map(_is_traced, invals))
        written = None  # the equation's result written out, where it is
        if prim is primitives.slice_p and eqn.invars[0] in grids and _is_traced(invals[0]):
            p = eqn.params
            written = grids[eqn.invars[0]].slice(invals[0], p["start_indices"], p["limit_indices"])
        if indexing and prim in _INDEXING and not _is_traced(invals[1]):
            if prim is primitives.gather_p:
                written = _gather_as_pieces(invals[0], invals[1], bind_params(eqn))
            else:
                written = _scatter_as_one_hot(prim, *invals, bind_params(eqn))
        if written is not None:
            outs = [written]
        elif prim is primitives.cholesky_p:
            outs = [cholesky_lower(*invals)]
        elif prim is primitives.triangular_solve_p:
            outs = [triangular_solve(*invals, **eqn.params)]
        elif prim is primitives.dot_general_p and prim in targets:
            outs = [dot_general(*invals, **eqn.params)]
        elif prim is primitives.jit_p and (
            foldable or _contains_target(eqn.params["jaxpr"].jaxpr, targets)
        ):
            inner = eqn.params["jaxpr"]
            outs = _evaluate(inner.jaxpr, list(inner.consts), invals, targets)
        elif foldable and not eqn.effects:
            # with ``indexing``, fold what depends on constants alone (index arithmetic), so
            # that gathers and scatters see concrete indices
            outs = _fold(eqn, invals)
        else:
            outs = bind(eqn, invals)
        env.update(zip(eqn.outvars, outs, strict=True))
    return [read(v) for v in jaxpr.outvars]


def unrolled(fn: Callable, fused: bool = False) -> Callable:
    """``fn`` with every Cholesky factorisation and triangular solve written out, and with
    ``fused`` its matrix products, gathers and scatters too (see the module docstring). ``fn``
    takes and returns pytrees of arrays."""
    targets = _FUSED_TARGETS if fused else _TARGETS

    def wrapped(*args):
        closed, out_shape = jax.make_jaxpr(fn, return_shape=True)(*args)
        flat = jax.tree_util.tree_leaves(args)
        outs = _evaluate(closed.jaxpr, list(closed.consts), flat, targets)
        return jax.tree_util.tree_unflatten(jax.tree_util.tree_structure(out_shape), outs)

    return wrapped


def with_linalg(fn: Callable, kind: str) -> Callable:
    """``fn`` as it is (``"xla"``), `unrolled` (``"unrolled"``), ``unrolled(fn, fused=True)``
    (``"fused"``) or that evaluated with the batch as every intermediate's last axis under
    `jax.vmap` (``"fused_batch_last"``, `mjcomm.physics.batchlast.batch_last`; its reverse mode
    recomputes ``fn``, as `jax.checkpoint` would)."""
    if kind == "xla":
        return fn
    if kind in ("unrolled", "fused"):
        return unrolled(fn, fused=kind == "fused")
    if kind == "fused_batch_last":
        return batch_last(unrolled(fn, fused=True))
    raise ValueError(f"unknown linalg {kind!r}: use one of {', '.join(LINALG_KINDS)}")
