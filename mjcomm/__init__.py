"""mjcomm: zero-shot emergent communication grounded in physics (MuJoCo MJX).

With jaxlib 0.10, importing mjcomm adds ``--xla_cpu_use_fusion_emitters=false`` to
``XLA_FLAGS`` (unless the user set that flag). XLA:CPU's newer fusion emitters run MJX's many
tiny fused kernels about three thousand times slower once a batch axis is vmapped in (measured:
12 ms instead of 4 us per arm per kinematics call); the flag restores the classic emitters. It
only affects the CPU backend, and it must be set before JAX initialises a backend, so import
mjcomm before running JAX code.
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

__version__ = "0.1.0"
