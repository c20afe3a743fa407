"""Shared test setup: XLA flags (via mjcomm) and JAX's persistent compilation cache."""

import os
from pathlib import Path

import jax
import pytest

import mjcomm  # noqa: F401  (sets XLA flags before JAX starts)

CACHE = os.environ.get("MJCOMM_JAX_CACHE") or str(Path.home() / ".cache" / "mjcomm" / "jax")
os.environ["MJCOMM_JAX_CACHE"] = CACHE  # subprocesses (CLI tests) share it
jax.config.update("jax_compilation_cache_dir", CACHE)
jax.config.update("jax_persistent_cache_min_compile_time_secs", 1.0)
jax.config.update("jax_persistent_cache_min_entry_size_bytes", 0)

REPO = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="session")
def arm():
    from mjcomm.arm import load_arm

    return load_arm("arm4")
