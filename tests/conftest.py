"""Shared test setup: XLA flags (via mjcomm) and JAX's persistent compilation cache."""

import os
import shutil
import subprocess
from pathlib import Path

import jax
import pytest

import mjcomm  # noqa: F401  (sets XLA flags before JAX starts)
from mjcomm.core.programs import CACHE_ENV, enable_compilation_cache

CACHE = enable_compilation_cache()  # as every mjcomm command has it
os.environ[CACHE_ENV] = CACHE  # subprocesses (CLI tests) share it

CHECK_COMPILE = {"xla_backend_optimization_level": 0, "xla_llvm_disable_expensive_passes": True}
"""XLA options for a test's own one-shot programs (`check_jit`): a reference or a check that
runs a few times on small inputs. Without LLVM's optimisation they compile in about two thirds
of the time (arm4's float64 rollout gradient: 89 s against 59 s alone on 2 cores) and give the same
values up to float rounding; the library's own programs (what a user runs) compile as usual."""


def check_jit(fun, **kwargs):
    """``jax.jit(fun)`` compiled with `CHECK_COMPILE`, for a program the test builds itself."""
    return jax.jit(fun, compiler_options=CHECK_COMPILE, **kwargs)


REPO = Path(__file__).resolve().parents[1]
ARM1 = REPO / "tests" / "assets" / "arm1.xml"


@pytest.fixture(scope="session")
def arm():
    """The bundled arm4, for tests of the physics itself (C MuJoCo, gradients, energy, price).
    Loaded in float32 whichever test asks first: a module's x64 fixture stays on for its later
    tests, and an arm made there would be float64 for every test after it."""
    from mjcomm.physics.arm import load_arm

    with jax.enable_x64(False):
        return load_arm("arm4")


@pytest.fixture(scope="session")
def test_arm():
    """The one-link test arm (tests/assets/arm1.xml), for tests of what the game composes around
    the physics (draws, masks, noise, weights): its programs compile in a fraction of arm4's
    time."""
    from mjcomm.physics.arm import load_arm

    return load_arm(ARM1)


def chromium() -> str:
    path = shutil.which("chromium") or shutil.which("chromium-browser")
    if path is None:
        pytest.fail("headless Chromium is needed: apt-get install chromium (as .ci/run does)")
    return path


def headless(profile: Path, *args: str, budget_ms: int = 5000) -> subprocess.CompletedProcess:
    """Headless Chromium as the machine's notes start it (no network, a fresh profile), given
    ``budget_ms`` of virtual time to settle."""
    return subprocess.run(
        [
            chromium(),
            "--headless",
            "--no-sandbox",
            "--disable-gpu",
            "--disable-quic",
            "--no-first-run",
            "--disable-background-networking",
            "--disable-component-update",
            "--disable-sync",
            f"--user-data-dir={profile}",
            "--autoplay-policy=no-user-gesture-required",
            f"--virtual-time-budget={budget_ms}",
            *args,
        ],
        capture_output=True,
        text=True,
        timeout=180,
        env=dict(os.environ),
    )


TINY = REPO / "tests" / "tiny.toml"


def mjcomm_cli(*args, check=True, timeout=900, python=None, cwd=None):
    """Runs ``python -m mjcomm ARGS`` as a user would; returns the CompletedProcess.
    ``python``: the command before ARGS instead (a list), e.g. one that registers a test suite
    first (`tests.small_suite`); ``cwd``: the directory it runs in (this one's when None)."""
    import sys

    proc = subprocess.run(
        [*(python or [sys.executable, "-m", "mjcomm"]), *map(str, args)],
        capture_output=True,
        text=True,
        env=dict(os.environ),
        timeout=timeout,
        cwd=cwd,
    )
    if check and proc.returncode != 0:
        raise AssertionError(f"mjcomm {args} failed ({proc.returncode}):\n{proc.stderr[-3000:]}")
    return proc


def shared_dir(tmp_path_factory, name: str, build) -> Path:
    """A session fixture's directory built once for all pytest-xdist workers (the pattern of
    xdist's docs): the first worker to ask runs ``build(path)`` under a lock in the temporary
    root the workers share; the others wait for it and read the same directory. Its users
    must only read it."""
    import fcntl

    root = tmp_path_factory.getbasetemp()
    if os.environ.get("PYTEST_XDIST_WORKER"):
        root = root.parent  # gw0, gw1, ... sit in one session root
    out, done = root / name, root / f"{name}.done"
    with open(root / f"{name}.lock", "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)  # released when the file closes
        if not done.is_file():
            shutil.rmtree(out, ignore_errors=True)  # a build cut short by a failed worker
            build(out)
            done.write_text("")
    return out


@pytest.fixture(scope="session")
def tiny_run(tmp_path_factory):
    """An uninterrupted CLI run of tests/tiny.toml (150 iterations, checkpoints every 25),
    trained once for the whole session (`shared_dir`): tests only read it."""
    return shared_dir(
        tmp_path_factory,
        "tiny",
        lambda out: mjcomm_cli("train", "--config", TINY, "--out", out, "--quiet"),
    )


@pytest.fixture(scope="session")
def tiny_evaluated(tiny_run, tmp_path_factory):
    """A copy of ``tiny_run`` after ``mjcomm eval`` with a small observer, made once for the
    session (`shared_dir`); (run dir, what eval printed). A copy, so that ``tiny_run`` never
    changes while other tests read it."""

    def build(out):
        shutil.copytree(tiny_run, out)
        proc = mjcomm_cli(
            "eval",
            out,
            "--set",
            "observer_iterations=20",
            "--set",
            "observer_batch_size=32",
            "--set",
            "eval_batch_size=128",
        )
        (out.parent / "tiny_evaluated.stdout").write_text(proc.stdout)

    out = shared_dir(tmp_path_factory, "tiny_evaluated", build)
    return out, (out.parent / "tiny_evaluated.stdout").read_text()


@pytest.fixture(scope="session")
def tiny_setup():
    """(config, game, trainer) of tests/tiny.toml (on its test arm), compiled once per session."""
    from mjcomm.core import config as C
    from mjcomm.game import rules as G
    from mjcomm.physics.arm import load_arm
    from mjcomm.training import population as Pop

    cfg = C.load_config(TINY)
    game = G.make_game(load_arm(cfg.arm), cfg)
    return cfg, game, Pop.make_trainer(game)
