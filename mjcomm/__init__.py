"""mjcomm: zero-shot emergent communication grounded in physics (MuJoCo MJX).

With jaxlib 0.10, importing mjcomm adds two flags to ``XLA_FLAGS`` (each unless the user set
it). Both only affect the CPU backend, and they must be set before JAX initialises a backend,
so import mjcomm before running JAX code.

- ``--xla_cpu_use_fusion_emitters=false``: XLA:CPU's newer fusion emitters run MJX's many tiny
  fused kernels about three thousand times slower once a batch axis is vmapped in (measured:
  12 ms instead of 4 us per arm per kinematics call); the flag restores the classic emitters.
- ``--xla_cpu_enable_concurrency_optimized_scheduler=false``: with it on, XLA:CPU runs
  independent batched triangular solves (LAPACK, MJX's ``linalg = "xla"``) at once on the
  intra-op threads, each solve splits its batch over those same threads and waits for them,
  and when every thread waits the process stalls for good at 0% CPU (jaxlib 0.10.2, 2 cores:
  a grid of 24 pairs at batch 64 stalled in its first chunk; ``tests/test_programs.py`` holds
  the 15-line reproduction). The flag schedules the program for memory instead, which runs
  those solves one after another; values are unchanged.

Rendering is headless: on Linux without a display, when ``MUJOCO_GL`` is unset, importing
mjcomm sets it to ``egl`` if libEGL is present, else to ``osmesa`` if libOSMesa is (MuJoCo reads
the variable when it is first imported, so this too must come first).
"""

import os as _os
from importlib import metadata as _metadata


def _jaxlib_version() -> str:
    try:
        return _metadata.version("jaxlib")
    except _metadata.PackageNotFoundError:
        return ""


_FLAGS = ("--xla_cpu_use_fusion_emitters", "--xla_cpu_enable_concurrency_optimized_scheduler")
# The flags exist (and are needed) in jaxlib 0.10; jaxlib 0.11's XLA rejects the first as
# unknown and aborts, so they are only set where they were tested.
if _jaxlib_version().startswith("0.10."):
    for _flag in _FLAGS:
        _set = _os.environ.get("XLA_FLAGS", "")
        if _flag not in _set:
            _os.environ["XLA_FLAGS"] = f"{_set} {_flag}=false".strip()


def _headless_gl() -> str | None:
    import ctypes.util
    import sys

    if sys.platform != "linux" or "MUJOCO_GL" in _os.environ or _os.environ.get("DISPLAY"):
        return None
    for backend, lib in (("egl", "EGL"), ("osmesa", "OSMesa")):
        if ctypes.util.find_library(lib):
            return backend
    return None


_GL = _headless_gl()
if _GL is not None:
    _os.environ["MUJOCO_GL"] = _GL
    if _GL == "osmesa":
        _os.environ.setdefault("PYOPENGL_PLATFORM", "osmesa")

__version__ = "0.1.0"
