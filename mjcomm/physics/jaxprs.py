"""Evaluating a jaxpr's equations one by one: what `mjcomm.physics.linalg` (which rewrites some of
them) and `mjcomm.physics.batchlast` (which runs them batch-last) share."""

from __future__ import annotations


def bind_params(eqn) -> dict:
    """The parameters ``eqn``'s primitive is bound with."""
    return eqn.primitive.get_bind_params(eqn.params)


def bind(eqn, invals: list) -> list:
    """The equation's primitive applied to ``invals``, as a list of outputs."""
    params = eqn.primitive.get_bind_params(eqn.params)
    with eqn.ctx.manager:
        outs = eqn.primitive.bind(*invals, **params)
    return outs if eqn.primitive.multiple_results else [outs]
