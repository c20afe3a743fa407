"""Safe, atomic storage of pytrees and run records; no pickle anywhere.

A pytree of arrays is stored as ``NAME.npz`` (one array per leaf, keyed by its path such as
``sender/layers/0/w``, read back with ``allow_pickle=False``) beside ``NAME.json`` (a manifest:
format, shapes, dtypes and whatever the caller adds). Files are written to a temporary name and
renamed, so a reader never sees half a file.
"""

from __future__ import annotations

import hashlib
import io
import json
import os
import platform
import secrets
import subprocess
from importlib import metadata
from pathlib import Path
from typing import Any

import jax
import numpy as np

FORMAT = "mjcomm-pytree-v1"


def temporary_beside(path: Path, suffix: str = ".tmp") -> Path:
    """Creates an empty, new file in ``path``'s directory and returns its name: ``.NAME.RANDOM``
    + ``suffix``, with the mode a plain ``open`` gives (0o666 less the umask, which the kernel
    applies; the process umask is never changed, so other threads' files are unaffected)."""
    path = Path(path)
    while True:
        tmp = path.parent / f".{path.name}.{secrets.token_hex(6)}{suffix}"
        try:
            os.close(os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o666))
            return tmp
        except FileExistsError:  # pragma: no cover - 48 random bits
            continue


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
    tmp = temporary_beside(path)
    try:
        with open(tmp, "wb") as fh:
            fh.write(data)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def atomic_write_json(path: Path, obj: Any) -> None:
    atomic_write_bytes(path, (json.dumps(obj, indent=2, sort_keys=True) + "\n").encode())


def _write_npz(path: Path, arrays: dict[str, np.ndarray]) -> None:
    """Writes an .npz atomically (`atomic_write_bytes`)."""
    buffer = io.BytesIO()
    np.savez(buffer, **arrays)
    atomic_write_bytes(path, buffer.getvalue())


def _array_info(arrays: dict[str, np.ndarray]) -> dict:
    return {k: {"shape": list(v.shape), "dtype": str(v.dtype)} for k, v in arrays.items()}


def _read_npz(npz: Path) -> dict[str, np.ndarray]:
    try:
        with np.load(npz, allow_pickle=False) as data:
            return {k: data[k] for k in data.files}
    except (OSError, ValueError, EOFError) as e:
        raise CheckpointError(
            f"{str(npz)!r} is corrupted ({type(e).__name__}): delete it and re-run"
        ) from None


def _restore(stored: dict[str, np.ndarray], like: Any, where: str) -> Any:
    """``stored`` arrays in the structure of ``like``, every leaf's shape checked. A concrete
    array of ``like`` (not a `jax.ShapeDtypeStruct`) is the value of a leaf ``stored`` lacks."""
    leaves_with_path, treedef = jax.tree_util.tree_flatten_with_path(like)
    out = []
    for path, leaf in leaves_with_path:
        key = _path_str(path)
        expected = np.shape(leaf)
        if key not in stored and not isinstance(leaf, jax.ShapeDtypeStruct):
            out.append(np.asarray(leaf))
            continue
        if key not in stored:
            raise CheckpointError(f"{where} lacks array {key!r}: it belongs to another config")
        value = stored[key]
        if value.shape != tuple(expected):
            raise CheckpointError(
                f"{where}: {key!r} has shape {value.shape}, the config expects {tuple(expected)}"
            )
        out.append(value.astype(np.dtype(leaf.dtype)))
    return jax.tree_util.tree_unflatten(treedef, out)


def save_pytree(directory: Path, name: str, tree: Any, manifest: dict | None = None) -> None:
    """Writes ``directory/name.npz`` and ``directory/name.json`` atomically."""
    directory = Path(directory)
    arrays = flatten(tree)
    _write_npz(directory / f"{name}.npz", arrays)
    info = {"format": FORMAT, "arrays": _array_info(arrays)}
    info.update(manifest or {})
    atomic_write_json(directory / f"{name}.json", info)


def load_pytree(directory: Path, name: str, like: Any) -> tuple[Any, dict]:
    """Reads ``name.npz`` into the structure of ``like``; checks every leaf's shape.

    ``like`` may hold arrays or `jax.ShapeDtypeStruct`s. Returns (tree, manifest).
    """
    directory = Path(directory)
    npz, js = directory / f"{name}.npz", directory / f"{name}.json"
    if not npz.is_file() or not js.is_file():
        raise CheckpointError(f"{str(directory)!r} has no {name}.npz/{name}.json: not a run dir")
    try:
        manifest = json.loads(js.read_text())
    except ValueError as e:
        raise CheckpointError(f"{str(js)!r} is corrupted ({e}): delete it and re-run") from None
    if manifest.get("format") != FORMAT:
        raise CheckpointError(f"{str(js)!r} is not an mjcomm {FORMAT} manifest")
    return _restore(_read_npz(npz), like, repr(str(npz))), manifest


CHECKPOINT = "checkpoint.json"
"""The manifest of a run's latest good checkpoint; it names its array file."""


def _sha256(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def save_checkpoint(directory: Path, iteration: int, tree: Any, manifest: dict) -> Path:
    """Saves a training checkpoint so that a kill at any moment leaves a consistent one.

    The arrays go to a new ``checkpoint-ITERATION.npz``; then ``checkpoint.json`` (its
    manifest: iteration, the file's SHA-256, shapes, package versions and ``manifest``) replaces
    the previous one atomically; only then are older array files removed. ``checkpoint.json``
    therefore always names a complete array file.
    """
    directory = Path(directory)
    arrays = flatten(tree)
    npz = directory / f"checkpoint-{iteration:08d}.npz"
    _write_npz(npz, arrays)
    info = {
        "format": FORMAT,
        "iteration": int(iteration),
        "file": npz.name,
        "sha256": _sha256(npz),
        "arrays": _array_info(arrays),
        "versions": package_versions(),
    }
    info.update(manifest)
    atomic_write_json(directory / CHECKPOINT, info)
    for old in directory.glob("checkpoint-*.npz"):
        if old.name != npz.name:
            old.unlink(missing_ok=True)
    return npz


def load_checkpoint(directory: Path, like: Any) -> tuple[Any, dict] | None:
    """The latest checkpoint in ``directory`` in the structure of ``like``; None if there is none.

    Raises:
        CheckpointError: the manifest or its array file is corrupted, missing or of another
            shape than ``like``.
    """
    directory = Path(directory)
    js = directory / CHECKPOINT
    if not js.is_file():
        return None
    fix = f"delete {str(js)!r} to restart from iteration 0, or retrain with --force"
    try:
        manifest = json.loads(js.read_text())
        npz = directory / manifest["file"]
        sha = manifest["sha256"]
    except (ValueError, KeyError, TypeError) as e:
        raise CheckpointError(f"{str(js)!r} is corrupted ({type(e).__name__}): {fix}") from None
    if manifest.get("format") != FORMAT:
        raise CheckpointError(f"{str(js)!r} is not an mjcomm {FORMAT} manifest: {fix}")
    if not npz.is_file():
        raise CheckpointError(f"checkpoint file {str(npz)!r} is missing: {fix}")
    if _sha256(npz) != sha:
        raise CheckpointError(f"checkpoint file {str(npz)!r} is corrupted (SHA-256 differs): {fix}")
    return _restore(_read_npz(npz), like, repr(str(npz))), manifest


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


RESULTS_DIR = "eval/results"
"""Where the repository keeps committed results: changes there are outputs, not code, so
`git_commit` leaves them out of its ``+dirty`` check (a recipe that rewrites a committed
leaderboard after each method would otherwise record its own output as local changes)."""


def git_commit(src: Path | None = None) -> str:
    """The commit of the mjcomm source tree (the git checkout holding ``src``, default this
    package), with ``+dirty`` for local changes to tracked files outside `RESULTS_DIR`; else
    'unknown'.

    ``MJCOMM_COMMIT``, when set, is recorded instead: for a copy of the tree whose git
    metadata is missing or stale (e.g. files synced to a remote machine).
    """
    if os.environ.get("MJCOMM_COMMIT"):
        return os.environ["MJCOMM_COMMIT"]
    src = Path(src) if src is not None else Path(__file__).resolve().parent
    try:
        rev = subprocess.run(
            ["git", "-C", str(src), "rev-parse", "HEAD"],
            capture_output=True,
            text=True,
            timeout=10,
            check=True,
        ).stdout.strip()
        # tracked files only, and none under RESULTS_DIR
        status = ["status", "--porcelain", "--untracked-files=no", "--"]
        dirty = subprocess.run(
            ["git", "-C", str(src), *status, f":(top,exclude){RESULTS_DIR}"],
            capture_output=True,
            text=True,
            timeout=10,
            check=True,
        ).stdout.strip()
        return rev + ("+dirty" if dirty else "")
    except (OSError, subprocess.SubprocessError):
        return "unknown"


def cpu_model() -> str:
    """The CPU's model name (from /proc/cpuinfo where there is one), e.g. 'AMD EPYC'."""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "unknown"


def provenance() -> dict[str, Any]:
    """Package versions, commit, machine and JAX devices, for a run's record."""
    devices = jax.devices()
    return {
        "versions": package_versions(),
        "commit": git_commit(),
        "platform": platform.platform(),
        "cpu": cpu_model(),
        "jax_backend": jax.default_backend(),
        "devices": [d.device_kind for d in devices],
    }


def read_manifest(directory: Path) -> dict | None:
    """The manifest of the latest checkpoint in ``directory`` (None if there is none or it is
    unreadable), without loading its arrays."""
    try:
        return json.loads((Path(directory) / CHECKPOINT).read_text())
    except (OSError, ValueError):
        return None
