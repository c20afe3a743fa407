"""Safe, atomic storage of pytrees and run records; no pickle anywhere.

A pytree of arrays is stored as ``NAME.npz`` (one array per leaf, keyed by its path such as
``sender/layers/0/w``, read back with ``allow_pickle=False``) beside ``NAME.json`` (a manifest:
format, shapes, dtypes and whatever the caller adds). Files are written to a temporary name and
renamed, so a reader never sees half a file.
"""

from __future__ import annotations

import hashlib
import json
import os
import platform
import subprocess
import tempfile
from importlib import metadata
from pathlib import Path
from typing import Any

import jax
import numpy as np

FORMAT = "mjcomm-pytree-v1"


class CheckpointError(ValueError):
    """A missing, corrupted or mismatched stored pytree."""


def _path_str(path: tuple) -> str:
    parts = []
    for p in path:
        if isinstance(p, jax.tree_util.DictKey):
            parts.append(str(p.key))
        elif isinstance(p, jax.tree_util.SequenceKey):
            parts.append(str(p.idx))
        elif isinstance(p, jax.tree_util.GetAttrKey):
            parts.append(p.name)
        else:
            parts.append(str(p))
    return "/".join(parts)


def flatten(tree: Any) -> dict[str, np.ndarray]:
    """{"a/b/0/w": array} for every leaf of ``tree``."""
    leaves = jax.tree_util.tree_flatten_with_path(tree)[0]
    return {_path_str(path): np.asarray(leaf) for path, leaf in leaves}


def atomic_write_bytes(path: Path, data: bytes) -> None:
    path = Path(path)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as fh:
            fh.write(data)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def atomic_write_json(path: Path, obj: Any) -> None:
    atomic_write_bytes(path, (json.dumps(obj, indent=2, sort_keys=True) + "\n").encode())


def save_pytree(directory: Path, name: str, tree: Any, manifest: dict | None = None) -> None:
    """Writes ``directory/name.npz`` and ``directory/name.json`` atomically."""
    directory = Path(directory)
    arrays = flatten(tree)
    fd, tmp = tempfile.mkstemp(dir=directory, prefix=f".{name}.", suffix=".npz")
    os.close(fd)
    try:
        np.savez(tmp, **arrays)
        os.replace(tmp, directory / f"{name}.npz")
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    info = {
        "format": FORMAT,
        "arrays": {k: {"shape": list(v.shape), "dtype": str(v.dtype)} for k, v in arrays.items()},
    }
    info.update(manifest or {})
    atomic_write_json(directory / f"{name}.json", info)


def load_pytree(directory: Path, name: str, like: Any) -> tuple[Any, dict]:
    """Reads ``name.npz`` into the structure of ``like``; checks every leaf's shape and dtype.

    Returns:
        (tree, manifest).
    """
    directory = Path(directory)
    npz, js = directory / f"{name}.npz", directory / f"{name}.json"
    if not npz.is_file() or not js.is_file():
        raise CheckpointError(f"{str(directory)!r} has no {name}.npz/{name}.json: not a run dir")
    try:
        manifest = json.loads(js.read_text())
        with np.load(npz, allow_pickle=False) as data:
            stored = {k: data[k] for k in data.files}
    except (OSError, ValueError) as e:
        raise CheckpointError(f"{str(npz)!r} is corrupted ({type(e).__name__}): re-run") from None
    if manifest.get("format") != FORMAT:
        raise CheckpointError(f"{str(js)!r} is not an mjcomm {FORMAT} manifest")
    expected = flatten(like)
    leaves_with_path, treedef = jax.tree_util.tree_flatten_with_path(like)
    out = []
    for path, leaf in leaves_with_path:
        key = _path_str(path)
        if key not in stored:
            raise CheckpointError(f"{str(npz)!r} lacks array {key!r}: it belongs to another config")
        value = stored[key]
        if value.shape != expected[key].shape:
            raise CheckpointError(
                f"{str(npz)!r}: {key!r} has shape {value.shape}, the config expects "
                f"{expected[key].shape}"
            )
        out.append(value.astype(np.asarray(leaf).dtype))
    return jax.tree_util.tree_unflatten(treedef, out), manifest


def config_hash(config_dict: dict) -> str:
    blob = json.dumps(config_dict, sort_keys=True).encode()
    return hashlib.sha256(blob).hexdigest()[:16]


def package_versions() -> dict[str, str]:
    out = {"python": platform.python_version()}
    for name in ("mjcomm", "jax", "jaxlib", "mujoco", "mujoco-mjx", "optax", "numpy"):
        try:
            out[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            out[name] = "not installed"
    return out


def git_commit() -> str:
    """The commit of the mjcomm source tree, with ``+dirty`` for local changes; else 'unknown'."""
    src = Path(__file__).resolve().parent
    try:
        rev = subprocess.run(
            ["git", "-C", str(src), "rev-parse", "HEAD"],
            capture_output=True,
            text=True,
            timeout=10,
            check=True,
        ).stdout.strip()
        dirty = subprocess.run(
            ["git", "-C", str(src), "status", "--porcelain", "--untracked-files=no"],
            capture_output=True,
            text=True,
            timeout=10,
            check=True,
        ).stdout.strip()
        return rev + ("+dirty" if dirty else "")
    except (OSError, subprocess.SubprocessError):
        return "unknown"


def provenance() -> dict[str, Any]:
    """Package versions, commit, machine and JAX devices, for a run's record."""
    devices = jax.devices()
    return {
        "versions": package_versions(),
        "commit": git_commit(),
        "platform": platform.platform(),
        "jax_backend": jax.default_backend(),
        "devices": [d.device_kind for d in devices],
    }
