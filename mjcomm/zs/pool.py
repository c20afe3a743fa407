"""Partner pools: frozen agents as code-free artifacts (`jax.export` plus `.npz`, no pickle).

A pool folder holds, per task of a suite, groups of agents that share their functions:

    manifest.json                  version, suite, the rules of each task, groups, SHA-256 of files
    <task>/<group>.sender.jaxexp   a serialized `jax.export.Exported`:
                                   (leaves, obs (b, D_s)) -> (b, nu)
    <task>/<group>.receiver.jaxexp (leaves, view (b, D_r)) -> (b, N)
    <task>/<group>.params.npz      sender_000.., receiver_000..: parameter leaves, leading (M,) axis

The functions are exported for CPU and CUDA with a symbolic batch size, so a pool written on a
GPU loads on a CPU and the reverse, and nothing of the code that trained it is needed to run it.
A loaded group is `mjcomm.methods.Agents` again; `jax.custom_batching.custom_vmap` folds vmapped
calls into the exported batch axis, so the rules roll it out like any method's agents.
"""

from __future__ import annotations

import hashlib
import json
from pathlib import Path
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax import export
from jax._src.config import traceback_in_locations_limit  # a thread-local State; no public form
from jax.custom_batching import custom_vmap

from mjcomm.core.config import as_recorded
from mjcomm.methods import Agents, Task, rules_of

POOL_VERSION = 1
PLATFORMS = ("cpu", "cuda")


class PoolError(ValueError):
    """A pool folder that is missing, corrupted or made for other rules (one-line message)."""


class PoolGroup(NamedTuple):
    """Agents of one pool group of a task.

    Attributes:
        name: the group's name (unique within its task).
        members: one dict per agent: how it was made (method, rule-free settings, seed).
        agents: `mjcomm.methods.Agents` with a leading (M,) axis.
    """

    name: str
    members: list[dict]
    agents: Agents


class Pool(NamedTuple):
    """A loaded pool: its folder, hash (`pool_hash`) and {task: [PoolGroup]}."""

    path: Path
    hash: str
    suite: str
    tasks: dict[str, list[PoolGroup]]


def sha256(path: Path) -> str:
    """SHA-256 hex digest of a file."""
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


def _export(fn, params_one: Any, size: int, platforms=PLATFORMS) -> bytes:
    leaves, tree = jax.tree_util.tree_flatten(params_one)

    def batched(leaf_list, x):
        params = jax.tree_util.tree_unflatten(tree, leaf_list)
        return jax.vmap(fn, in_axes=(None, 0))(params, x)

    (b,) = export.symbolic_shape("b")
    specs = [jax.ShapeDtypeStruct(np.shape(x), np.asarray(x).dtype) for x in leaves]
    # no Python source locations in the artifact: they would name this machine's paths and
    # make the same function serialize differently from another checkout. The limit is set
    # for this thread alone (JAX's thread-local config state), so compiles running on other
    # threads meanwhile keep their locations and their cache keys.
    with traceback_in_locations_limit(0):
        exp = export.export(jax.jit(batched), platforms=platforms)(
            specs, jax.ShapeDtypeStruct((b, size), jnp.float32)
        )
    return bytes(exp.serialize())


def export_group(folder: Path, task: Task, name: str, agents: Agents) -> list[Path]:
    """Writes one group's three files for ``task`` under ``folder/task.name``; returns them."""
    where = Path(folder) / task.name
    where.mkdir(parents=True, exist_ok=True)
    first = lambda tree: jax.tree_util.tree_map(lambda x: np.asarray(x)[0], tree)  # noqa: E731
    files = {
        "sender.jaxexp": _export(
            agents.sender, first(agents.sender_params), task.sender_observation_size
        ),
        "receiver.jaxexp": _export(agents.receiver, first(agents.receiver_params), task.view_size),
    }
    arrays = {}
    for role, tree in (("sender", agents.sender_params), ("receiver", agents.receiver_params)):
        for i, leaf in enumerate(jax.tree_util.tree_leaves(tree)):
            arrays[f"{role}_{i:03d}"] = np.asarray(leaf)
    paths = []
    for suffix, data in files.items():
        path = where / f"{name}.{suffix}"
        path.write_bytes(data)
        paths.append(path)
    path = where / f"{name}.params.npz"
    np.savez(path, **arrays)
    paths.append(path)
    return paths


def save_pool(
    folder: Path,
    suite: str,
    tasks: list[Task],
    groups: dict[str, list[tuple]],
    built: dict | None = None,
) -> str:
    """Writes a pool: ``groups[task.name]`` lists (name, members, agents); ``built`` (how it was
    made: command, machine) goes into the manifest. Returns the pool's hash."""
    folder = Path(folder)
    manifest = {"version": POOL_VERSION, "suite": suite, "built": built or {}, "tasks": {}}
    for task in tasks:
        entries = []
        for name, members, agents in groups[task.name]:
            paths = export_group(folder, task, name, agents)
            files = {p.name: sha256(p) for p in paths}
            entries.append({"name": name, "members": members, "files": files})
        manifest["tasks"][task.name] = {"rules": rules_of(task.config), "groups": entries}
    path = folder / "manifest.json"
    path.write_text(json.dumps(manifest, indent=1, sort_keys=True) + "\n")
    return pool_hash(manifest)


def pool_hash(manifest: dict) -> str:
    """The pool's identity: SHA-256 of its version, suite and tasks (rules, groups, members and
    every file's SHA-256) as canonical JSON; how it was built (``built``) is not part of it, so
    the same agents rebuilt elsewhere hash the same."""
    core = {k: manifest[k] for k in ("version", "suite", "tasks")}
    return hashlib.sha256(json.dumps(core, sort_keys=True).encode()).hexdigest()


def _callable(exp: export.Exported):
    """``fn(params, x (D,)) -> (out,)`` calling ``exp`` (batched over its first axis); vmaps of it
    fold into that axis (unbatched parameters) or map over members (batched ones)."""

    @custom_vmap
    def call(leaves, x):
        return exp.call(leaves, x)

    @call.def_vmap
    def rule(axis_size, in_batched, leaves, x):
        leaves_batched, x_batched = in_batched
        if not x_batched:
            x = jnp.broadcast_to(x, (axis_size,) + x.shape)
        if not any(leaves_batched):
            out = call(leaves, x.reshape((-1, x.shape[-1])))
            return out.reshape(x.shape[:-1] + out.shape[-1:]), True
        leaves = [
            lf if b else jnp.broadcast_to(lf, (axis_size,) + lf.shape)
            for lf, b in zip(leaves, leaves_batched, strict=True)
        ]
        return jax.lax.map(lambda a: call(*a), (leaves, x)), True

    def one(leaves, x):
        return call(list(leaves), x[None])[0]

    return one


def load_group(where: Path, entry: dict) -> PoolGroup:
    """One group of a pool folder's task ``where``, its files checked against their hashes."""
    name = entry["name"]
    for fname, digest in entry["files"].items():
        path = where / fname
        if not path.is_file():
            raise PoolError(f"pool file {path} is missing: rebuild the pool or restore it")
        if sha256(path) != digest:
            raise PoolError(
                f"pool file {path} does not match its SHA-256 in manifest.json: it is corrupted"
                " or was edited; rebuild the pool or restore it"
            )
    try:
        sender = export.deserialize(bytearray((where / f"{name}.sender.jaxexp").read_bytes()))
        receiver = export.deserialize(bytearray((where / f"{name}.receiver.jaxexp").read_bytes()))
        with np.load(where / f"{name}.params.npz", allow_pickle=False) as z:
            arrays = {k: jnp.asarray(z[k]) for k in sorted(z.files)}
    except Exception as e:  # noqa: BLE001  (a foreign file: one line)
        raise PoolError(f"pool group {where / name} cannot be read: {e}") from e
    s_leaves = [v for k, v in arrays.items() if k.startswith("sender_")]
    r_leaves = [v for k, v in arrays.items() if k.startswith("receiver_")]
    agents = Agents(s_leaves, r_leaves, _callable(sender), _callable(receiver))
    return PoolGroup(name, entry["members"], agents)


def load_pool(folder: Path, tasks: list[Task] | None = None) -> Pool:
    """Loads a pool folder; with ``tasks``, checks it holds each of them under the same rules.

    Raises:
        PoolError: no such folder or manifest, a file missing or not matching its hash, or a
            task missing or recorded under other rules.
    """
    folder = Path(folder)
    path = folder / "manifest.json"
    if not path.is_file():
        raise PoolError(f"pool {folder}: no manifest.json there; give a folder a pool was built in")
    try:
        manifest = json.loads(path.read_text())
        version, suite, entries = manifest["version"], manifest["suite"], manifest["tasks"]
    except (ValueError, KeyError, TypeError) as e:
        raise PoolError(f"pool {folder}: manifest.json is not a pool manifest ({e})") from e
    if version != POOL_VERSION:
        raise PoolError(f"pool {folder}: version {version!r}, this mjcomm reads {POOL_VERSION}")
    loaded = {}
    for task in tasks or []:
        if task.name not in entries:
            raise PoolError(f"pool {folder} has no task {task.name!r} (it has {sorted(entries)})")
        recorded = entries[task.name]["rules"]
        # a rule key added since the pool was built, at the value its absence means, matches
        rules = as_recorded(rules_of(task.config), recorded)
        if recorded != json.loads(json.dumps(rules)):
            diff = sorted(k for k, v in rules.items() if recorded.get(k) != v)
            raise PoolError(f"pool {folder}, task {task.name}: built under other rules ({diff})")
    names = [t.name for t in tasks] if tasks else sorted(entries)
    for name in names:
        loaded[name] = [load_group(folder / name, g) for g in entries[name]["groups"]]
    return Pool(folder, pool_hash(manifest), suite, loaded)
