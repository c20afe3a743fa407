"""``zs-test``: a one-task zero-shot suite on the one-link test arm, for tests of the benchmark's
machinery (pools, the CLI, resume, refusals) where the physics is not under test. Its programs
compile in a fraction of ``zs-smoke``'s (arm4) time; the rules are ``zs-smoke``'s otherwise.

In the test process, `registered` adds it to `mjcomm.zs.benchmark.SUITES` for a block;
`PYTHON` runs ``mjcomm`` in a new process with it registered."""

import contextlib
import sys
from collections.abc import Iterator
from pathlib import Path

from mjcomm.zs import benchmark as B

NAME = "zs-test"
SMOKE = B.SUITES["zs-smoke"]
SPEC = {
    **SMOKE,
    "rules": {
        **SMOKE["rules"],
        "arm": str(Path(__file__).parent / "assets" / "arm1.xml"),
        "horizon": 3,
        "substeps": 4,
    },
}
"""``zs-smoke`` with the test arm and 3 policy steps of 4 substeps."""


def register() -> None:
    """Adds ``zs-test`` to the suites of this process."""
    B.SUITES[NAME] = SPEC


@contextlib.contextmanager
def registered(spec: dict | None = None) -> Iterator[str]:
    """``zs-test`` (``spec``, default `SPEC`) among the suites for the block; yields its name."""
    before = B.SUITES.get(NAME)
    B.SUITES[NAME] = spec or SPEC
    try:
        yield NAME
    finally:
        if before is None:
            B.SUITES.pop(NAME)
        else:
            B.SUITES[NAME] = before


PYTHON = [
    sys.executable,
    "-c",
    "import sys; from tests import small_suite; small_suite.register(); "
    "from mjcomm.cli import main; main(sys.argv[1:])",
]
"""What runs ``mjcomm ARGS`` in a new process with ``zs-test`` registered (from the repository
root): `conftest.mjcomm_cli`'s ``python``."""
