"""Spreading the population axis over devices (and hosts) with JAX's own sharding.

Every per-pair array has a leading (P,) axis, and pairs share nothing, so the population is
sharded along that axis over a 1-D `jax.sharding.Mesh` named ``"pairs"``: each device trains
P / D pairs and the training step needs no communication between devices. Only the
cross-play evaluation, which shows every sender's episodes to every receiver, gathers the
receivers. jit follows the sharding of its inputs, so placing the keys (or a restored state)
with `shard` is all that training needs.

Multi-host: call `initialize` first in every process (one per host, e.g. under Slurm or with
``JAX_COORDINATOR_ADDRESS`` / ``JAX_NUM_PROCESSES`` / ``JAX_PROCESS_ID`` set); the mesh then
spans the devices of all hosts, every process runs the same program, and only process 0
writes files (`is_primary`).
"""

from __future__ import annotations

import os
from typing import Any

import jax
import numpy as np
from jax.sharding import Mesh, NamedSharding
from jax.sharding import PartitionSpec as PS

AXIS = "pairs"


class ShardingError(ValueError):
    """A device count that cannot hold the population; the message says what to change."""


def initialize() -> bool:
    """`jax.distributed.initialize()` when a multi-process launch is configured.

    Configured means ``JAX_COORDINATOR_ADDRESS`` is set (with ``JAX_NUM_PROCESSES`` and
    ``JAX_PROCESS_ID``), or a cluster JAX detects by itself (Slurm with more than one task,
    Open MPI, ...) when ``MJCOMM_DISTRIBUTED=1``. Returns whether it initialised.
    """
    if os.environ.get("JAX_COORDINATOR_ADDRESS"):
        jax.distributed.initialize(
            coordinator_address=os.environ["JAX_COORDINATOR_ADDRESS"],
            num_processes=int(os.environ["JAX_NUM_PROCESSES"]),
            process_id=int(os.environ["JAX_PROCESS_ID"]),
        )
        return True
    if os.environ.get("MJCOMM_DISTRIBUTED") == "1":
        jax.distributed.initialize()
        return True
    return False


def is_primary() -> bool:
    """Whether this process writes outputs (process 0)."""
    return jax.process_index() == 0


def barrier(name: str) -> None:
    """Waits until every process of a multi-process run reaches ``name`` (no-op alone)."""
    if jax.process_count() > 1:
        from jax.experimental import multihost_utils

        multihost_utils.sync_global_devices(name)


def device_count(requested: int, population_size: int) -> int:
    """How many devices to shard ``population_size`` pairs over.

    ``requested`` 0 takes every device (of every host) if that count divides P, else the
    largest count below it that does; a positive ``requested`` must divide P and exist.
    """
    available = jax.device_count()
    if requested < 0:
        raise ShardingError(f"devices={requested}: use 0 (all) or a positive count")
    if requested == 0:
        return max(d for d in range(1, available + 1) if population_size % d == 0)
    if requested > available:
        raise ShardingError(
            f"devices={requested}: only {available} device(s) are visible; use devices=0 (all) "
            f"or at most {available}"
        )
    if population_size % requested:
        raise ShardingError(
            f"devices={requested} does not divide population_size={population_size}: choose a "
            "device count that divides it (or devices=0)"
        )
    return requested


def population_mesh(n_devices: int) -> Mesh:
    """A 1-D mesh named ``"pairs"`` over the first ``n_devices`` devices (all hosts)."""
    return Mesh(np.asarray(jax.devices()[:n_devices]), (AXIS,))


def training_mesh(n_devices: int) -> Mesh | None:
    """The mesh a population trains on over ``n_devices`` devices: `population_mesh`, or none
    on one device, so that a one-device run compiles the programs of `population.train` called
    without a mesh (the same numbers; JAX's compilation cache serves both)."""
    return population_mesh(n_devices) if n_devices > 1 else None


def shard(tree: Any, mesh: Mesh) -> Any:
    """Places every leaf (leading (P,) axis) sharded along ``"pairs"`` over ``mesh``.

    Leaves may be host arrays (the same full value in every process) or JAX arrays.
    """
    sharding = NamedSharding(mesh, PS(AXIS))

    def place(x):
        x = np.asarray(x)
        return jax.make_array_from_callback(x.shape, sharding, lambda index: x[index])

    return jax.tree_util.tree_map(place, tree)


def reshard(tree: Any, mesh: Mesh) -> Any:
    """JAX arrays (possibly laid out otherwise) moved to the ``"pairs"`` sharding of ``mesh``."""
    return jax.device_put(tree, NamedSharding(mesh, PS(AXIS)))


def to_host(tree: Any) -> Any:
    """Full numpy copies of (possibly sharded, possibly multi-host) arrays, in every process."""
    if jax.process_count() == 1:
        return jax.device_get(tree)
    from jax.experimental import multihost_utils

    return jax.tree_util.tree_map(
        lambda x: np.asarray(multihost_utils.process_allgather(x, tiled=True)), tree
    )
