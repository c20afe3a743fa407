"""Every PRNG key a run uses, derived from its seed in one place.

A run's root key is ``PRNGKey(seed)``. Pair i trains from ``fold_in(root, i)`` (i < P). The
other streams (the evaluation during training, ``mjcomm eval``, rendering) hang off a branch
of the root that no pair index reaches, ``fold_in(root, STREAM_BRANCH)``, each under its own
tag: ``fold_in(branch, STREAMS.index(name))``. So no stream of one run repeats a key of
another run or of its own pairs, as ``PRNGKey(seed + 1)`` would (the root of the run with
seed + 1).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

STREAM_BRANCH = 2**32 - 1
"""The root's fold-in index under which the named streams hang (pair indices stay below it)."""

STREAMS = ("training_eval", "evaluation", "render")
"""The named key streams of a run:

- ``training_eval``: fresh episodes of the SP/CP curves during training and of summary.json;
- ``evaluation``: ``mjcomm eval`` (the accuracy matrix, the external observer, energies);
- ``render``: the action noise of ``mjcomm render``'s and the report's clips.
"""


def pair_keys(seed: int, population_size: int) -> jax.Array:
    """(P, 2) uint32 keys: pair i gets ``fold_in(PRNGKey(seed), i)``."""
    if not 0 < population_size < STREAM_BRANCH:
        raise ValueError(f"population_size={population_size}: must be in 1 .. {STREAM_BRANCH - 1}")
    root = jax.random.PRNGKey(seed)
    return jax.vmap(lambda i: jax.random.fold_in(root, i))(jnp.arange(population_size))


def stream_key(seed: int, name: str) -> jax.Array:
    """(2,) uint32 key of the run's stream ``name`` (one of `STREAMS`)."""
    if name not in STREAMS:
        raise ValueError(f"unknown key stream {name!r}: use one of {STREAMS}")
    branch = jax.random.fold_in(jax.random.PRNGKey(seed), STREAM_BRANCH)
    return jax.random.fold_in(branch, STREAMS.index(name))
