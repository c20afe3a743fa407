"""A function of one example evaluated on a whole batch with the batch as the *last* axis of
every intermediate array (config key ``linalg = "fused_batch_last"``).

`jax.vmap` puts the batch axis first. A physics step of a small arm then works on arrays such
as (batch, 12, 12) whose minor axes hold one example's tiny matrices: every split of a matrix
into its entries, every concatenation of entries back into a matrix and every sum over a
12-long axis reads or writes memory with a stride, which on a GPU wastes most of each memory
transaction (the written-out `mjx.step` of ``linalg = "fused"`` does thousands of these per
step). With the batch last, the same operations move whole contiguous batch vectors.

`batch_last(fn)` returns a function with ``fn``'s meaning for one example. Under `jax.vmap` it
traces ``fn`` for one example and evaluates that jaxpr once for the whole batch, with the batch
axis appended at the end of every value: elementwise operations broadcast, and the few
operations whose parameters name shapes or axes (`broadcast_in_dim`, `reshape`, `transpose`,
`slice`, `pad`, `tile`) get the batch axis appended to them. Any other operation runs under
`jax.vmap` with ``in_axes=-1, out_axes=-1`` (the same values, with transposes around it). The
inputs and outputs are moved between the leading and the last axis once.

Reverse mode recomputes ``fn`` in the backward pass, as `jax.checkpoint` would: the residuals
are the inputs, and the backward pass is the vector-Jacobian product of the same batch-last
evaluation.
"""

from __future__ import annotations

from collections.abc import Callable

import jax
import jax.numpy as jnp
from jax.extend import core

from mjcomm.physics.jaxprs import bind

_ELEMENTWISE = frozenset(
    """abs acos acosh add and asin asinh atan atan2 atanh cbrt ceil convert_element_type cos
    cosh div eq erf erf_inv exp exp2 expm1 floor ge gt integer_pow is_finite le log log1p
    logistic lt max min mul ne neg nextafter not or pow rem round rsqrt select_n sign sin sinh
    sqrt square stop_gradient sub tan tanh xor copy reduce_precision""".split()
)
"""Primitives whose output has the shape of their (equal-shaped or scalar) operands."""

_SAME_AXES = frozenset("squeeze split concatenate stack reduce_sum reduce_max reduce_min".split())
"""Primitives whose axis parameters (non-negative, of one example's shape) still hold with a
trailing batch axis, once every operand carries it."""


class _Batched:
    """A value of the whole batch: ``value`` has one example's shape plus a trailing batch axis."""

    __slots__ = ("value",)

    def __init__(self, value: jax.Array):
        self.value = value


def _with_batch(x, shape: tuple, size: int) -> jax.Array:
    """``x`` (a `_Batched` or one example's value of a shape broadcastable to ``shape``) as an
    array of ``shape`` plus the trailing batch axis."""
    if isinstance(x, _Batched):
        v = x.value
        if v.shape[:-1] == tuple(shape):
            return v
        dims = tuple(range(len(shape) - (v.ndim - 1), len(shape) + 1))
        return jax.lax.broadcast_in_dim(v, (*shape, size), dims)
    x = jnp.asarray(x)
    dims = tuple(range(len(shape) - x.ndim, len(shape)))
    return jax.lax.broadcast_in_dim(x, (*shape, size), dims)


def _rule(eqn, invals: list, size: int) -> list:
    """The outputs of ``eqn`` for the whole batch (each a `_Batched`), given its inputs."""
    name = eqn.primitive.name
    params = dict(eqn.params)
    out_shape = tuple(eqn.outvars[0].aval.shape)
    if name in _ELEMENTWISE:
        ops = [_with_batch(x, out_shape, size) for x in invals]
        return [_Batched(eqn.primitive.bind(*ops, **params))]
    if name in _SAME_AXES:
        shapes = [tuple(v.aval.shape) for v in eqn.invars]
        ops = [_with_batch(x, s, size) for x, s in zip(invals, shapes, strict=True)]
        outs = eqn.primitive.bind(*ops, **params)
        return [_Batched(o) for o in (outs if eqn.primitive.multiple_results else [outs])]
    x = _with_batch(invals[0], tuple(eqn.invars[0].aval.shape), size)
    if name == "broadcast_in_dim" and len(invals) == 1:
        params["shape"] = (*params["shape"], size)
        params["broadcast_dimensions"] = (*params["broadcast_dimensions"], len(out_shape))
        params["sharding"] = None
    elif name == "reshape" and len(invals) == 1 and params.get("dimensions") is None:
        params["new_sizes"] = (*params["new_sizes"], size)
        params["sharding"] = None
    elif name == "transpose":
        params["permutation"] = (*params["permutation"], len(out_shape))
    elif name == "slice":
        params["start_indices"] = (*params["start_indices"], 0)
        params["limit_indices"] = (*params["limit_indices"], size)
        if params.get("strides") is not None:
            params["strides"] = (*params["strides"], 1)
    elif name == "pad":
        pad_value = invals[1]
        if isinstance(pad_value, _Batched):
            return _fallback(eqn, invals, size)
        params["padding_config"] = (*params["padding_config"], (0, 0, 0))
        return [_Batched(eqn.primitive.bind(x, pad_value, **params))]
    elif name == "tile":
        params["reps"] = (*params["reps"], 1)
    else:
        return _fallback(eqn, invals, size)
    return [_Batched(eqn.primitive.bind(x, **params))]


def _fallback(eqn, invals: list, size: int) -> list:
    """``eqn`` under `jax.vmap` over the trailing batch axis of its batched inputs."""
    batched = [isinstance(x, _Batched) for x in invals]
    values = [x.value if b else x for x, b in zip(invals, batched, strict=True)]

    def one(*args):
        return bind(eqn, list(args))

    outs = jax.vmap(one, in_axes=[-1 if b else None for b in batched], out_axes=-1)(*values)
    return [_Batched(o) for o in outs]


def _evaluate(jaxpr: core.Jaxpr, consts: list, args: list, size: int) -> list:
    """``jaxpr`` for the whole batch; ``args`` and the results are `_Batched` or unbatched."""
    env: dict = {}

    def read(v):
        return v.val if isinstance(v, core.Literal) else env[v]

    for v, x in zip(jaxpr.constvars, consts, strict=True):
        env[v] = x
    for v, x in zip(jaxpr.invars, args, strict=True):
        env[v] = x
    for eqn in jaxpr.eqns:
        invals = [read(v) for v in eqn.invars]
        if not any(isinstance(x, _Batched) for x in invals):
            outs = bind(eqn, invals)
        elif eqn.primitive.name in ("jit", "pjit"):
            inner = eqn.params["jaxpr"]
            outs = _evaluate(inner.jaxpr, list(inner.consts), invals, size)
        else:
            outs = _rule(eqn, invals, size)
        for v, x in zip(eqn.outvars, outs, strict=True):
            env[v] = x
    return [read(v) for v in jaxpr.outvars]


def _on_batch(closed: core.ClosedJaxpr, args: list, batched: list, size: int) -> list:
    """One example's ``closed`` jaxpr evaluated for a batch: the batched ``args`` (flat) carry
    the batch last, the others are one example's; every flat output carries it."""
    values = [_Batched(a) if b else a for a, b in zip(args, batched, strict=True)]
    outs = _evaluate(closed.jaxpr, list(closed.consts), values, size)
    shapes = [tuple(v.aval.shape) for v in closed.jaxpr.outvars]
    return [_with_batch(o, s, size) for o, s in zip(outs, shapes, strict=True)]


def batch_last(fn: Callable) -> Callable:
    """``fn`` (a pytree of arrays in, a pytree of arrays out; closing over no traced value)
    that, under `jax.vmap`, runs for the whole batch with the batch as every intermediate's
    last axis; its reverse mode recomputes ``fn``."""
    # long: the closures of one custom_vmap rule (trace once, move the batch last, recompute in
    # reverse) share its cache of traced jaxprs
    traces: dict = {}

    def trace(flat_example: list, treedef) -> tuple:
        """One example's jaxpr of ``fn`` (flat in, flat out) and its output structure."""
        key = (treedef, tuple((tuple(a.shape), jnp.dtype(a.dtype)) for a in flat_example))
        if key not in traces:
            avals = [jax.ShapeDtypeStruct(a.shape, a.dtype) for a in flat_example]

            def flat_fn(*flat):
                return fn(*jax.tree_util.tree_unflatten(treedef, flat))

            closed, out_shape = jax.make_jaxpr(flat_fn, return_shape=True)(*avals)
            if any(isinstance(c, jax.core.Tracer) for c in closed.consts):
                raise ValueError(
                    "batch_last: the function closes over traced values; pass them as "
                    "arguments or compute them outside traced code (jax.ensure_compile_time_eval)"
                )
            traces[key] = (closed, jax.tree_util.tree_structure(out_shape))
        return traces[key]

    def example_of(flat: list, flags: list) -> list:
        return [
            jax.ShapeDtypeStruct(a.shape[1:] if b else a.shape, a.dtype)
            for a, b in zip(flat, flags, strict=True)
        ]

    def last(flat: list, flags: list, size: int, broadcast: bool) -> list:
        """The batched arrays with their batch axis moved last; with ``broadcast`` the
        unbatched ones too, broadcast along a new last axis."""
        return [
            jnp.moveaxis(a, 0, -1)
            if b
            else (jnp.broadcast_to(a[..., None], (*a.shape, size)) if broadcast else a)
            for a, b in zip(flat, flags, strict=True)
        ]

    def batched_true(tree):
        return jax.tree_util.tree_map(lambda _: True, tree)

    def traced_fn(*args):
        """``fn`` as its cached jaxpr: the same values, without tracing ``fn`` again (for
        `mjcomm.physics.linalg.unrolled` functions a trace rewrites thousands of equations)."""
        flat, treedef = jax.tree_util.tree_flatten(args)
        closed, out_tree = trace(flat, treedef)
        outs = core.jaxpr_as_fun(closed)(*flat)
        return jax.tree_util.tree_unflatten(out_tree, outs)

    @jax.custom_batching.custom_vmap
    def forward(*args):
        return traced_fn(*args)

    @forward.def_vmap
    def forward_rule(size, in_batched, *args):
        flat, treedef = jax.tree_util.tree_flatten(args)
        flags = jax.tree_util.tree_leaves(in_batched)
        closed, out_tree = trace(example_of(flat, flags), treedef)
        moved = last(flat, flags, size, broadcast=False)
        outs = [jnp.moveaxis(o, -1, 0) for o in _on_batch(closed, moved, flags, size)]
        result = jax.tree_util.tree_unflatten(out_tree, outs)
        return result, batched_true(result)

    @jax.custom_batching.custom_vmap
    def backward(args, cotangents):
        return jax.vjp(traced_fn, *args)[1](cotangents)

    @backward.def_vmap
    def backward_rule(size, in_batched, args, cotangents):
        # every argument batched here, so each example gets its own cotangent (XLA drops the
        # work for those nobody reads)
        flat, treedef = jax.tree_util.tree_flatten(args)
        arg_flags, ct_flags = in_batched
        flags = jax.tree_util.tree_leaves(arg_flags)
        closed, _ = trace(example_of(flat, flags), treedef)
        moved = last(flat, flags, size, broadcast=True)
        moved_ct = last(
            jax.tree_util.tree_leaves(cotangents),
            jax.tree_util.tree_leaves(ct_flags),
            size,
            broadcast=True,
        )
        every = [True] * len(moved)
        _, vjp = jax.vjp(lambda *a: _on_batch(closed, list(a), every, size), *moved)
        grads = [jnp.moveaxis(g, -1, 0) for g in vjp(moved_ct)]
        result = tuple(jax.tree_util.tree_unflatten(treedef, grads))
        return result, batched_true(result)

    def checked_forward(*args):
        flat, treedef = jax.tree_util.tree_flatten(args)
        trace(flat, treedef)  # refuses a function that closes over traced values
        return forward(*args)

    @jax.custom_vjp
    def wrapped(*args):
        return checked_forward(*args)

    def wrapped_fwd(*args):
        return checked_forward(*args), args

    def wrapped_bwd(args, cotangents):
        return backward(args, cotangents)

    wrapped.defvjp(wrapped_fwd, wrapped_bwd)
    return wrapped
