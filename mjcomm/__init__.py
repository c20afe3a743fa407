"""mjcomm: zero-shot emergent communication grounded in physics (MuJoCo MJX).

With jaxlib 0.10, importing mjcomm adds ``--xla_cpu_use_fusion_emitters=false`` to
``XLA_FLAGS`` (unless the user set that flag). XLA:CPU's newer fusion emitters run MJX's many
tiny fused kernels about three thousand times slower once a batch axis is vmapped in (measured:
12 ms instead of 4 us per arm per kinematics call); the flag restores the classic emitters. It
only affects the CPU backend, and it must be set before JAX initialises a backend, so import
mjcomm before running JAX code.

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


_FLAG = "--xla_cpu_use_fusion_emitters"
# The flag exists (and is needed) in jaxlib 0.10; jaxlib 0.11's XLA rejects it as unknown and
# aborts, so it is only set where it was tested.
if _jaxlib_version().startswith("0.10.") and _FLAG not in _os.environ.get("XLA_FLAGS", ""):
    _os.environ["XLA_FLAGS"] = (_os.environ.get("XLA_FLAGS", "") + f" {_FLAG}=false").strip()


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
